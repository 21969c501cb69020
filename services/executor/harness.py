"""Run primitives against the real simulated cell inside one process (no bus).

The same World (``services.sim.world``) and the same drivers (``services.arm.driver``,
``services.hand.driver``) as the distributed cell, stepped tick by tick in one loop:
fast, deterministic tests of a primitive's control law.  The executor service runs
the same :class:`~services.executor.primitive.Primitive` objects over Zenoh.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from common.cell import build_cell, cell_sides
from common.messages import HandCommand, JointTrajectoryCommand, JointVelocityCommand, TwistCommand
from services.arm.driver import ArmDriver
from services.arm.kinematics import ArmKinematics
from services.executor.primitive import BaseEvent, Commands, Embodiment, Outcome, Primitive, Tick
from services.executor.queries import NoQueries
from services.hand.driver import HandDriver
from services.hand.hands import kind_for_side
from services.sim.world import World

SIDES = ("right", "left")
#: Wall seconds a run waits, at a tick, for the work its primitive started off the tick (a plan).
WORK_WAIT_S = 120.0


@dataclasses.dataclass
class Run:
    """The result of :meth:`InProcessCell.run`: the outcome and the per-tick trace."""
    outcome: Outcome
    ticks: list[Tick]
    commands: list[Commands]
    phases: list[str]


class InProcessCell:
    """World + every arm's and hand's drivers, stepped in one loop.

    Args:
        scenario: scenario name (``models/scenarios``), e.g. ``"grasp_cylinder"``.
        seed: scenario seed.
        period_ns: control period.
        cell: cell model (``torso``: sides right and left; ``panda``: side arm).
    """

    def __init__(self, scenario: str = "empty", seed: int = 0, period_ns: int = 2_000_000,
                 cell: str = "torso"):
        self.cell = cell
        self.sides = cell_sides(cell)
        self.world = World(cell=cell, scenario=scenario, seed=seed, control_period_ns=period_ns)
        model = build_cell(cell)  # drivers get the model for kinematics only, never the sim's data
        self.arms = {s: ArmDriver(ArmKinematics.from_cell(s, cell)) for s in self.sides}
        self.hands = {s: HandDriver(model, s) for s in self.sides}
        self.period_s = period_ns * 1e-9
        self._states = {}
        self.step()  # first states

    def embodiment(self, side: str) -> Embodiment:
        kind = kind_for_side(side, self.cell)
        return Embodiment(name=f"{self.cell}/{side}", cell="inprocess", side=side, hand_kind=kind.name,
                          fingers=kind.fingers, period_s=self.period_s, queries=NoQueries())

    def tick_of(self, side: str) -> Tick:
        arm, hand = self._states[side]
        return Tick(tick=arm.tick, stamp_ns=arm.stamp_ns, arm=arm, hand=hand)

    def apply(self, side: str, cmd: Commands, source: str = "harness") -> None:
        """Hand a primitive's commands to the drivers, as the executor does over the bus."""
        arm, tick = self.arms[side], self.world.tick
        stamp = self.world.stamp_ns
        if cmd.tare:
            arm.tare()
        if cmd.twist is not None:
            arm.set_twist(TwistCommand(stamp_ns=stamp, tick=tick, twist=tuple(cmd.twist),
                                       frame=cmd.twist_frame, source=source))
        if cmd.joint_velocity is not None:
            arm.set_joint_velocity(JointVelocityCommand(stamp_ns=stamp, tick=tick,
                                                        qd=tuple(cmd.joint_velocity), source=source))
        if cmd.trajectory is not None:
            waypoints = tuple(tuple(w) for w in cmd.trajectory)
            arm.set_trajectory(JointTrajectoryCommand(
                stamp_ns=stamp, tick=tick, waypoints=waypoints,
                max_velocity=tuple(cmd.trajectory_max_velocity),
                max_acceleration=tuple(cmd.trajectory_max_acceleration), source=source))
        if cmd.hand is not None:
            self.hands[side].set_command(dataclasses.replace(cmd.hand, stamp_ns=stamp, tick=tick))

    def hand_command(self, side: str, cmd: HandCommand) -> None:
        self.hands[side].set_command(cmd)

    def step(self) -> None:
        """One control tick: states from the world through the drivers, commands back, physics."""
        tick = self.world.tick
        for s in self.sides:
            arm_state = self.arms[s].on_hw_state(self.world.arm_hw_state(s))
            hand_state = self.hands[s].on_hw_state(self.world.hand_hw_state(s))
            self._states[s] = (arm_state, hand_state)
        for s in self.sides:
            self.world.apply_arm(self.arms[s].command(tick))
            self.world.apply_hand(self.hands[s].command(tick))
        self.world.step_tick()

    def run(self, side: str, primitive: Primitive, max_s: float | None = None,
            on_tick: Callable[[Tick], None] | None = None) -> Run:
        """Run a primitive to its outcome (or its timeout), tick by tick; the arm is left stopped."""
        limit_s = max_s if max_s is not None else primitive.common.timeout_s
        n_max = int(round(limit_s / self.period_s))
        ticks, commands, phases = [], [], []
        t = self.tick_of(side)
        # work the primitive starts off the tick (its planner, its queries) takes one tick, as a lockstep
        # executor makes it take: the run does not depend on wall time
        embodiment = getattr(primitive, "embodiment", None)
        wait_idle = embodiment.queries.wait_idle if embodiment is not None else (lambda timeout_s: True)
        cmd = primitive.initialise(t)
        wait_idle(WORK_WAIT_S)
        outcome = None
        for _ in range(n_max):
            self.apply(side, cmd)
            self.step()
            t = self.tick_of(side)
            if on_tick:
                on_tick(t)
            result = primitive.update(t)
            ticks.append(t)
            phases.append(primitive.phase)
            if isinstance(result, Outcome):
                outcome = result
                break
            cmd = result
            commands.append(cmd)
            wait_idle(WORK_WAIT_S)
        if outcome is None:
            outcome = Outcome(event=BaseEvent.TIMEOUT.value, message=f"no outcome within {limit_s} s")
        self.apply(side, primitive.terminate(t, outcome))
        self.step()
        return Run(outcome=outcome, ticks=ticks, commands=commands, phases=phases)

    def settle(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.period_s))):
            self.step()
