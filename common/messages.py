"""Typed, frozen message types of the bus.

Conventions:
    * ``stamp_ns``: integer nanoseconds of *simulation* time (``tick * period``)
      for everything in the control loop; the sim's clock is the cell's clock.
    * ``tick``: control-period index; the lockstep barrier is keyed on it.
    * Poses are ``(x, y, z, qw, qx, qy, qz)`` in metres, in the robot base
      frame (= the MuJoCo world frame of the cell) unless a field says otherwise.
    * Wrenches are ``(fx, fy, fz, tx, ty, tz)`` in N and N m.
    * Variable-length float arrays are tuples; images are raw bytes.
"""

from __future__ import annotations

from common.codec import message

Pose = tuple[float, float, float, float, float, float, float]
Vec3 = tuple[float, float, float]
Wrench = tuple[float, float, float, float, float, float]
Floats = tuple[float, ...]


# ------------------------------------------------------------------ clock


@message("mp.ClockTick")
class ClockTick:
    """One control period of the cell's clock, published by sim before the states."""
    stamp_ns: int
    tick: int
    period_ns: int
    mode: str  # "realtime" | "lockstep"


@message("mp.TickAck")
class TickAck:
    """A lockstep member is done with ``tick``: it sent ``sent`` commands for that tick before this ack.

    Zenoh may deliver a member's command and its ack out of order, so the scope's owner
    waits until it has received ``sent`` commands of the tick from the member as well.
    """
    stamp_ns: int
    tick: int
    member: str
    sent: int = 0


# ------------------------------------------------------------------ hardware (sim <-> drivers)


@message("mp.ArmHwState")
class ArmHwState:
    """Device-level arm state: joints and the raw wrist force-torque reading.

    ``force``/``torque`` are the sensor's own frame readings, the force the hand
    (and whatever it touches) exerts on the sensor, hand weight included.
    """
    stamp_ns: int
    tick: int
    side: str
    q: Floats  # (7,) rad
    qd: Floats  # (7,) rad/s
    force: Vec3  # N, sensor frame
    torque: Vec3  # N m, sensor frame


@message("mp.ArmHwCommand")
class ArmHwCommand:
    """Device-level arm command: joint velocities, held until the next command."""
    stamp_ns: int
    tick: int
    side: str
    qd: Floats  # (7,) rad/s


@message("mp.HandHwState")
class HandHwState:
    """Device-level hand state: joints and the tactile arrays.

    ``taxels[p]`` is pad ``pad_names[p]``, row-major ``pad_shape[p]`` pressures.
    """
    stamp_ns: int
    tick: int
    side: str
    joint_names: tuple[str, ...]
    q: Floats  # (n,) rad
    qd: Floats  # (n,) rad/s
    effort: Floats  # (n,) N m, actuator force
    pad_names: tuple[str, ...]
    pad_shapes: tuple[tuple[int, int], ...]
    taxels: tuple[Floats, ...]  # per pad, N per taxel


@message("mp.HandHwCommand")
class HandHwCommand:
    """Device-level hand command: per-actuator position reference and effort limit."""
    stamp_ns: int
    tick: int
    side: str
    q_ref: Floats  # (n_act,) rad
    effort_limit: Floats  # (n_act,) N m, 0 = model default


# ------------------------------------------------------------------ sim services


@message("mp.CameraSnapshot")
class CameraSnapshot:
    """One RGB-D frame with pinhole intrinsics and the camera pose.

    ``rgb``: (height, width, 3) uint8 bytes; ``depth``: (height, width) float32
    metres along the optical axis, 0 = no return.  ``pose``: optical frame in
    the base frame (x right, y down, z forward, as OpenCV).
    """
    stamp_ns: int
    camera: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    pose: Pose
    rgb: bytes
    depth: bytes
    renderer: str  # "egl" | "osmesa" | "raycast"


@message("mp.CameraRequest")
class CameraRequest:
    """Parameters of a snapshot query (all optional)."""
    rgb: bool = True
    depth: bool = True


@message("mp.ResetRequest")
class ResetRequest:
    """Reset the world to a scenario.  In lockstep, ``settle_s`` > 0 runs that much sim time after the
    reset and then holds the clock (the reply comes then) until a resume (``sim/resume``) or ``hold_s``
    wall seconds: a client sends its first command in the hold, and it starts at the same tick every run."""
    scenario: str
    seed: int = 0
    settle_s: float = 0.0  # s of sim time after the reset before the hold (lockstep only)
    hold_s: float = 0.0  # wall s the clock waits for a resume after the settle; 0: no hold


@message("mp.ResumeReply")
class ResumeReply:
    """The answer to ``sim/resume``: whether the clock was held (and now goes on), at which sim stamp."""
    ok: bool
    message: str
    stamp_ns: int


@message("mp.ResetReply")
class ResetReply:
    ok: bool
    error: str
    stamp_ns: int
    scenario: str
    seed: int


@message("mp.SimInfo")
class SimInfo:
    """Static facts about the running cell."""
    cell: str
    model: str
    mode: str
    physics_dt_ns: int
    period_ns: int
    arms: tuple[str, ...]
    hands: tuple[str, ...]
    cameras: tuple[str, ...]
    scenario: str
    seed: int


@message("mp.SimEvent")
class SimEvent:
    """Something the sim reports: ``lockstep_timeout``, ``reset``, ``cap_free``, ..."""
    stamp_ns: int
    kind: str
    message: str
    members: tuple[str, ...] = ()


@message("mp.ObjectTruth")
class ObjectTruth:
    name: str
    pose: Pose


@message("mp.CapTruth")
class CapTruth:
    name: str
    angle_rad: float  # turned so far
    turns_to_free: float
    free: bool
    rise_m: float


@message("mp.TruthState")
class TruthState:
    """Ground truth, for evaluation only (``mp/<cell>/truth/...``)."""
    stamp_ns: int
    objects: tuple[ObjectTruth, ...]
    caps: tuple[CapTruth, ...]


# ------------------------------------------------------------------ arm driver


@message("mp.ArmState")
class ArmState:
    """Arm driver state at the control rate.

    ``wrench``: wrist wrench in the *hand* frame, the hand's own weight removed
    and the tare subtracted: what the environment exerts on the hand.
    """
    stamp_ns: int
    tick: int
    side: str
    q: Floats  # (7,) rad
    qd: Floats  # (7,) rad/s
    ee_pose: Pose  # hand frame in base frame
    wrench: Wrench  # hand frame, N / N m
    wrench_base: Wrench  # the same, expressed in the base frame
    mode: str  # "idle" | "twist" | "joint_velocity" | "trajectory"
    limited: bool  # a joint position or velocity limit clipped the last command


@message("mp.TwistCommand")
class TwistCommand:
    """Cartesian velocity of the hand frame: (vx, vy, vz, wx, wy, wz), m/s and rad/s."""
    stamp_ns: int
    tick: int
    twist: Wrench
    frame: str = "base"  # "base" | "hand"
    source: str = ""
    #: N; > 0: the driver itself stops the twist at the first state whose wrist force norm (tared, base
    #: frame) reaches this, a reaction in the driver's own tick that does not wait on a round trip to the
    #: commander; further guarded twists are then dropped until an unguarded one (e.g. zero) comes
    stop_force_n: float = 0.0


@message("mp.JointVelocityCommand")
class JointVelocityCommand:
    stamp_ns: int
    tick: int
    qd: Floats  # (7,) rad/s
    source: str = ""


@message("mp.JointTrajectoryCommand")
class JointTrajectoryCommand:
    """Waypoints in joint space, timed by Ruckig under the given limits (0 = driver's)."""
    stamp_ns: int
    tick: int
    waypoints: tuple[Floats, ...]  # (k, 7) rad
    max_velocity: Floats = ()  # (7,) rad/s
    max_acceleration: Floats = ()  # (7,) rad/s^2
    max_jerk: Floats = ()  # (7,) rad/s^3
    source: str = ""


@message("mp.TareRequest")
class TareRequest:
    """Take the current wrench as the new zero (e.g. with an object held)."""
    reset: bool = False  # True: forget the tare, back to the bare-hand model


@message("mp.TareReply")
class TareReply:
    ok: bool
    offset: Wrench


@message("mp.DriverEvent")
class DriverEvent:
    """Something a driver reports: ``watchdog``, ``refused``, ``limit``, ``guard``, ``trajectory_done``,
    ``stale`` (a command older, by tick, than one its source sent before: dropped)."""
    stamp_ns: int
    source: str
    kind: str
    message: str


# ------------------------------------------------------------------ hand driver


@message("mp.FingerState")
class FingerState:
    name: str
    blocked: bool  # the finger cannot close further (contact or limit)
    in_contact: bool
    force_n: float  # total normal force on the fingertip pad
    centroid: Vec3  # contact centroid in the hand frame (m); zeros if no contact
    taxels: Floats  # row-major pressures of the pad
    shape: tuple[int, int]


@message("mp.HandState")
class HandState:
    stamp_ns: int
    tick: int
    side: str
    kind: str  # "barrett" | "sdh2" | "parallel"
    joint_names: tuple[str, ...]
    q: Floats
    aperture: float  # 0 closed .. 1 open
    preshape: str
    fingers: tuple[FingerState, ...]
    mode: str


@message("mp.HandCommand")
class HandCommand:
    """One hand command.

    ``mode``:
        * ``preshape``: go to ``preshape`` (cylindrical, spherical, hook, pinch) at ``aperture``.
        * ``aperture``: keep the preshape, set the opening 0..1.
        * ``position``: ``targets`` finger closing positions 0..1, one per finger.
        * ``velocity``: ``targets`` finger closing velocities in 1/s.
        * ``close``: close every finger until it touches (``force_n`` per fingertip, N).
        * ``force``: keep closing until each fingertip presses ``force_n``.
        * ``stop``: hold where it is.
    """
    stamp_ns: int
    tick: int
    mode: str
    preshape: str = ""
    aperture: float = 1.0
    targets: Floats = ()
    force_n: float = 0.0
    source: str = ""


# ------------------------------------------------------------------ executor (issue 3)


@message("mp.RunRequest")
class RunRequest:
    """Run one primitive.  ``params_json``: a JSON object of parameter values (own and common)."""
    primitive: str
    params_json: str = "{}"
    execution_id: str = ""  # empty: the executor picks one


@message("mp.RunReply")
class RunReply:
    """Accepted (with the execution id) or refused (with the reason: unknown, bad parameter, busy)."""
    accepted: bool
    execution_id: str
    reason: str = ""
    stamp_ns: int = 0  # sim time of the executor's last state when it answered


@message("mp.PrimitiveFeedback")
class PrimitiveFeedback:
    """Progress of a running primitive, every few ticks."""
    stamp_ns: int
    tick: int
    execution_id: str
    primitive: str
    phase: str
    measurements: dict[str, float]


@message("mp.PrimitiveResult")
class PrimitiveResult:
    """How a primitive ended.  ``outputs_json``: JSON object of its outputs (poses, sensor names)."""
    stamp_ns: int
    tick: int
    execution_id: str
    primitive: str
    embodiment: str
    event: str  # success | failure | timeout | preempted | primitive-specific
    message: str
    measurements: dict[str, float]
    outputs_json: str
    duration_s: float  # sim seconds from the first tick to the outcome
    ticks: int


@message("mp.CancelRequest")
class CancelRequest:
    execution_id: str = ""  # empty: whatever runs


@message("mp.CancelReply")
class CancelReply:
    ok: bool
    execution_id: str
    message: str
    stamp_ns: int = 0  # sim time of the executor's last state when the cancel arrived


@message("mp.ExecutionQuery")
class ExecutionQuery:
    """Ask an executor about one execution (e.g. a restarted broker about the primitive it had started)."""
    execution_id: str


@message("mp.ExecutionStatus")
class ExecutionStatus:
    """What an executor knows of an execution: ``pending`` | ``running`` | ``done`` (with its result) |
    ``unknown`` (never seen, or forgotten: the executor restarted, or keeps only its latest results)."""
    execution_id: str
    state: str
    primitive: str = ""
    result: PrimitiveResult | None = None
    stamp_ns: int = 0  # sim time of the executor's last state when it answered


@message("mp.Vocabulary")
class Vocabulary:
    """The primitives of one embodiment; ``document_json``: one entry per primitive (see vocabulary.py)."""
    embodiment: str
    hand_kind: str
    modules: tuple[str, ...]  # primitive modules registered
    skipped: tuple[str, ...]  # "module: reason" of the modules that did not import
    document_json: str


# ------------------------------------------------------------------ plan broker


@message("mp.PlanSubmit")
class PlanSubmit:
    """A plan: its task document (JSON of the task file), the embodiment to run it on, its inputs (JSON)."""
    task_json: str
    embodiment: str
    inputs_json: str = "{}"


@message("mp.PlanSubmitReply")
class PlanSubmitReply:
    """Accepted with the plan id, or refused with every problem found (file, node, field, what)."""
    accepted: bool
    plan_id: str
    errors: tuple[str, ...] = ()


@message("mp.PlanQuery")
class PlanQuery:
    """One plan by id; empty: every plan."""
    plan_id: str = ""


@message("mp.PlanStatusReply")
class PlanStatusReply:
    """``plans_json``: a JSON list of plans (id, task, embodiment, status, outcome, message, at, events)."""
    plans_json: str
    error: str = ""


@message("mp.PlanCancelReply")
class PlanCancelReply:
    ok: bool
    reason: str = ""


@message("mp.PlanEventMsg")
class PlanEventMsg:
    """A step of a plan: ``kind`` is entered (a node), event (a node's) or outcome (a task's)."""
    stamp_ns: int  # the cell's clock (sim time), ns; the wall clock when the broker has heard no tick
    plan_id: str
    kind: str
    path: str
    name: str
    detail: str = ""
    wall_ns: int = 0  # wall clock, ns


# ------------------------------------------------------------------ perception (issue 5)


@message("mp.DetectRequest")
class DetectRequest:
    """Find the objects inside a known region from one head-camera snapshot (never from truth).

    ``bounds_min`` / ``bounds_max``: (3,) m, base frame: the pass-through filter (e.g. the box's inside,
    or the table top up to some height).  ``seed``: for any random choice the service makes.
    """
    bounds_min: Floats
    bounds_max: Floats
    camera: str = "head_rgbd"
    seed: int = 0


@message("mp.ObjectCluster")
class ObjectCluster:
    """One cluster of points above the support plane.

    ``centroid`` (3,) m; ``axes`` (9,) the 3x3 principal axes, row-major, *columns* the eigenvectors
    (major first), right-handed; ``extent`` (3,) m, the cluster's size along each axis; ``top_z`` m,
    its highest point.  ``approaches``: approach vectors from the simple grasp generator, as poses
    (7,) (x y z qw qx qy qz): the position is the point of the object the hand approaches (for a top
    approach, the top centre), the rotation the hand frame there (z along the approach direction,
    into the object; x across the object's narrow side, the fingers' closing axis).  An executor puts
    its own hand frame back along -z by its finger length.
    """
    centroid: Floats
    axes: Floats
    extent: Floats
    top_z: float
    n_points: int
    approaches: tuple[Pose, ...] = ()


@message("mp.DetectReply")
class DetectReply:
    """The clusters found (empty: none left), or the error that kept perception from looking."""
    stamp_ns: int  # the snapshot's sim time
    clusters: tuple[ObjectCluster, ...] = ()
    plane: Floats = ()  # (4,) a b c d of the support plane removed, base frame
    n_points: int = 0  # points inside the bounds before the plane was removed
    error: str = ""


@message("mp.CapRequest")
class CapRequest:
    """Find the cap of a (held) bottle whose top is near ``near`` (3,) m, base frame, within ``radius_m``."""
    near: Floats
    radius_m: float = 0.12
    camera: str = "head_rgbd"


@message("mp.CapReply")
class CapReply:
    """The cap's centre (3,) m, a top approach vector (a pose as in :class:`ObjectCluster`) and the cap's
    footprint diameter, m (0: not measured)."""
    stamp_ns: int
    found: bool
    centre: Floats = ()
    approach: Pose | None = None
    error: str = ""
    diameter_m: float = 0.0


@message("mp.AnnotatedImage")
class AnnotatedImage:
    """What perception saw, for people: the RGB image with clusters and approaches drawn in.

    ``data``: (height, width, 3) uint8 RGB bytes when ``encoding`` is ``rgb8``, or a JPEG/PNG file's bytes.
    """
    stamp_ns: int
    camera: str
    width: int
    height: int
    encoding: str  # rgb8 | jpeg | png
    data: bytes
    caption: str = ""
