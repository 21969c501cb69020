"""The one module of Zenoh key expressions.

Every key a service publishes, subscribes to or queries is built here; no other
module writes a key string inline.  The space is rooted at ``mp/<cell>`` so that
several cells share one router (``mp/cell0/...``, ``mp/cell1/...``).

Layout (``{c}`` = cell id, ``{s}`` = arm side ``right`` | ``left`` | ``arm``)::

    mp/{c}/alive/{service}                 liveliness token of every service
    mp/{c}/clock                           ClockTick, published by sim every control period
    mp/{c}/hw/arm/{s}/state                ArmHwState   (sim -> arm driver)
    mp/{c}/hw/arm/{s}/cmd                  ArmHwCommand (arm driver -> sim)
    mp/{c}/hw/hand/{s}/state               HandHwState  (sim -> hand driver)
    mp/{c}/hw/hand/{s}/cmd                 HandHwCommand (hand driver -> sim)
    mp/{c}/sim/camera/{cam}/snapshot       queryable -> CameraSnapshot
    mp/{c}/sim/camera/{cam}/stream         CameraSnapshot stream (optional)
    mp/{c}/sim/reset                       queryable ResetRequest -> ResetReply
    mp/{c}/sim/info                        queryable -> SimInfo
    mp/{c}/sim/event                       SimEvent (lockstep timeouts, resets)
    mp/{c}/truth/**                        ground truth, evaluation only
    mp/{c}/arm/{s}/state                   ArmState (arm driver)
    mp/{c}/arm/{s}/cmd/{kind}              TwistCommand | JointVelocityCommand | JointTrajectoryCommand
    mp/{c}/arm/{s}/tare                    queryable -> TareReply
    mp/{c}/arm/{s}/event                   DriverEvent
    mp/{c}/hand/{s}/state                  HandState (hand driver)
    mp/{c}/hand/{s}/cmd                    HandCommand
    mp/{c}/hand/{s}/event                  DriverEvent
    mp/{c}/lockstep/{scope}/member/{m}     liveliness: m takes part in scope's tick barrier
    mp/{c}/lockstep/{scope}/ack/{m}        TickAck from member m
"""

from __future__ import annotations

ROOT = "mp"
SIDES = ("right", "left")  # the torso's arms
#: every arm side a cell may have (``arm``: the one arm of a one-arm cell such as ``panda``)
ALL_SIDES = ("right", "left", "arm")
ARM_COMMAND_KINDS = ("twist", "joint_velocity", "trajectory")
#: Lockstep scope of the simulator itself: its members are the device drivers.
SIM_SCOPE = "sim"


def cell(c: str) -> str:
    """Prefix of one cell's key space."""
    return f"{ROOT}/{c}"


#: The first chunk after ``mp/{c}/`` of every key above and below: the groups of a cell's key space.
GROUPS = ("alive", "clock", "hw", "sim", "truth", "arm", "hand", "lockstep", "executor", "perception",
          "broker", "vocabulary")


def group(c: str, name: str) -> str:
    """Everything of one of a cell's :data:`GROUPS`, e.g. ``mp/cell0/arm/**`` (``clock/**`` is ``clock``
    too: ``**`` matches no chunk as well)."""
    if name not in GROUPS:
        raise ValueError(f"no key group {name!r} (the groups: {', '.join(GROUPS)})")
    return f"{cell(c)}/{name}/**"


def everything(c: str | None = None) -> str:
    """Everything of a cell, or of every cell when ``c`` is None."""
    return f"{ROOT}/{c}/**" if c else f"{ROOT}/**"


#: The services of one arm side, named ``{kind}-{side}`` (their liveliness tokens, lockstep member names and
#: the ``source`` of their commands).
SIDE_SERVICES = ("arm", "hand", "executor")


def service(kind: str, side: str) -> str:
    """The name of an arm side's service, e.g. ``arm-right``, ``hand-left``, ``executor-arm``."""
    if kind not in SIDE_SERVICES:
        raise ValueError(f"no side service {kind!r} (the side services: {', '.join(SIDE_SERVICES)})")
    return f"{kind}-{side}"


def alive(c: str, service: str) -> str:
    """Liveliness token of a service, e.g. ``mp/cell0/alive/arm-right``."""
    return f"{cell(c)}/alive/{service}"


def alive_all(c: str | None = None) -> str:
    return f"{ROOT}/{c or '*'}/alive/*"


def clock(c: str) -> str:
    return f"{cell(c)}/clock"


def hw_arm_state(c: str, side: str) -> str:
    return f"{cell(c)}/hw/arm/{side}/state"


def hw_arm_cmd(c: str, side: str) -> str:
    return f"{cell(c)}/hw/arm/{side}/cmd"


def hw_hand_state(c: str, side: str) -> str:
    return f"{cell(c)}/hw/hand/{side}/state"


def hw_hand_cmd(c: str, side: str) -> str:
    return f"{cell(c)}/hw/hand/{side}/cmd"


def camera_snapshot(c: str, cam: str) -> str:
    return f"{cell(c)}/sim/camera/{cam}/snapshot"


def camera_stream(c: str, cam: str) -> str:
    return f"{cell(c)}/sim/camera/{cam}/stream"


def sim_reset(c: str) -> str:
    return f"{cell(c)}/sim/reset"


def sim_info(c: str) -> str:
    return f"{cell(c)}/sim/info"


def sim_resume(c: str) -> str:
    """Queryable: let a clock held after a reset (``ResetRequest.hold_s``) go on."""
    return f"{cell(c)}/sim/resume"


def sim_event(c: str) -> str:
    return f"{cell(c)}/sim/event"


TRUTH_PART = "truth"


def truth(c: str, what: str = "**") -> str:
    """Ground truth (object poses, cap states).  Evaluation code only."""
    return f"{cell(c)}/{TRUTH_PART}/{what}"


def arm_state(c: str, side: str) -> str:
    return f"{cell(c)}/arm/{side}/state"


def arm_cmd(c: str, side: str, kind: str) -> str:
    if kind not in ARM_COMMAND_KINDS and kind != "*":
        raise ValueError(f"arm command kind {kind!r} is not one of {ARM_COMMAND_KINDS}")
    return f"{cell(c)}/arm/{side}/cmd/{kind}"


def arm_tare(c: str, side: str) -> str:
    return f"{cell(c)}/arm/{side}/tare"


def arm_event(c: str, side: str) -> str:
    return f"{cell(c)}/arm/{side}/event"


def hand_state(c: str, side: str) -> str:
    return f"{cell(c)}/hand/{side}/state"


def hand_cmd(c: str, side: str) -> str:
    return f"{cell(c)}/hand/{side}/cmd"


def hand_event(c: str, side: str) -> str:
    return f"{cell(c)}/hand/{side}/event"


def arm_scope(side: str) -> str:
    """Lockstep scope of an arm driver: its members are the arm's commanders."""
    return f"arm/{side}"


def hand_scope(side: str) -> str:
    return f"hand/{side}"


def lockstep_member(c: str, scope: str, member: str) -> str:
    return f"{cell(c)}/lockstep/{scope}/member/{member}"


def lockstep_ack(c: str, scope: str, member: str) -> str:
    return f"{cell(c)}/lockstep/{scope}/ack/{member}"


def last_chunk(key: str) -> str:
    """Last ``/``-separated chunk of a key, e.g. a member name."""
    return str(key).rsplit("/", 1)[-1]


# ------------------------------------------------------------------ executor (issue 3)
#
#    mp/{c}/executor/{s}/run                queryable RunRequest -> RunReply
#    mp/{c}/executor/{s}/cancel             queryable CancelRequest -> CancelReply
#    mp/{c}/executor/{s}/vocabulary         queryable -> Vocabulary
#    mp/{c}/executor/{s}/execution          queryable ExecutionQuery -> ExecutionStatus
#    mp/{c}/executor/{s}/feedback           PrimitiveFeedback stream
#    mp/{c}/executor/{s}/result             PrimitiveResult
#    mp/{c}/vocabulary/{s}                  liveliness: an executor offers the vocabulary of arm s


def executor_all(c: str, side: str = "*") -> str:
    """Everything of the executor of arm ``side`` (``*``: every executor), e.g. to record it."""
    return f"{cell(c)}/executor/{side}/*"


def executor_run(c: str, side: str) -> str:
    return f"{cell(c)}/executor/{side}/run"


def executor_cancel(c: str, side: str) -> str:
    return f"{cell(c)}/executor/{side}/cancel"


def executor_vocabulary(c: str, side: str) -> str:
    return f"{cell(c)}/executor/{side}/vocabulary"


def executor_execution(c: str, side: str) -> str:
    return f"{cell(c)}/executor/{side}/execution"


def executor_feedback(c: str, side: str) -> str:
    return f"{cell(c)}/executor/{side}/feedback"


def executor_result(c: str, side: str) -> str:
    return f"{cell(c)}/executor/{side}/result"


# ------------------------------------------------------------------ perception (issue 5)
#
#    mp/{c}/perception/detect               queryable DetectRequest -> DetectReply
#    mp/{c}/perception/cap                  queryable CapRequest -> CapReply
#    mp/{c}/perception/annotated            AnnotatedImage stream (one per answered query)


def perception_detect(c: str) -> str:
    return f"{cell(c)}/perception/detect"


def perception_cap(c: str) -> str:
    return f"{cell(c)}/perception/cap"


def perception_annotated(c: str) -> str:
    return f"{cell(c)}/perception/annotated"


# ------------------------------------------------------------------ plan broker (issue 4)
#
#    mp/{c}/broker/submit                   queryable PlanSubmit -> PlanSubmitReply
#    mp/{c}/broker/status                   queryable PlanQuery -> PlanStatusReply (one plan, or all)
#    mp/{c}/broker/cancel                   queryable PlanQuery -> PlanCancelReply
#    mp/{c}/broker/event                    PlanEventMsg stream (node entered, event, outcome)


def broker_submit(c: str) -> str:
    return f"{cell(c)}/broker/submit"


def broker_status(c: str) -> str:
    return f"{cell(c)}/broker/status"


def broker_cancel(c: str) -> str:
    return f"{cell(c)}/broker/cancel"


def broker_event(c: str) -> str:
    return f"{cell(c)}/broker/event"


def vocabulary_token(c: str, side: str) -> str:
    """Liveliness token of an executor's vocabulary; ``side`` may be ``*``."""
    return f"{cell(c)}/vocabulary/{side}"
