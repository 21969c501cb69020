"""A minimal player of the sim for the hand tests: the real cell model, stepped here.

It does what the sim does for a hand -- position references and effort limits
in, joints and taxels out -- and holds the arms still at their home pose with
their position servos and gravity feed-forward, so the hand tests do not
depend on the sim service.  Kept deliberately small.
"""

from __future__ import annotations

import mujoco

from common.cell import arm_device, hand_device
from common.messages import HandHwCommand, HandHwState

PERIOD_NS = 2_000_000  # 500 Hz control period, as the sim's default


class HandSim:
    """Steps ``model`` with both arms held at home and the hands driven by HandHwCommands.

    Args:
        model: the cell (with whatever objects a test added).
        period_ns: control period; physics steps per tick = period / timestep.
    """

    def __init__(self, model: mujoco.MjModel, period_ns: int = PERIOD_NS):
        self.model, self.data = model, mujoco.MjData(model)
        self.period_ns = period_ns
        self.steps = max(1, round(period_ns * 1e-9 / model.opt.timestep))
        self.tick = 0
        self.arms = {s: arm_device(model, s) for s in ("right", "left")}
        self.hands = {s: hand_device(model, s) for s in ("right", "left")}
        self._arm_dofs = [d for arm in self.arms.values() for d in arm.dof_adr]
        for arm in self.arms.values():
            self.data.qpos[list(arm.qpos_adr)] = arm.home_q
            self.data.ctrl[list(arm.actuator_ids)] = arm.home_q
        self._default_range = model.actuator_forcerange.copy()
        self._default_limited = model.actuator_forcelimited.copy()
        mujoco.mj_forward(model, self.data)
        for hand in self.hands.values():
            for aid, joint in zip(hand.actuator_ids, hand.actuator_joints, strict=True):
                self.data.ctrl[aid] = self.data.qpos[hand.qpos_adr[hand.joint_names.index(joint)]]

    @property
    def stamp_ns(self) -> int:
        return self.tick * self.period_ns

    def hw_state(self, side: str) -> HandHwState:
        h, d = self.hands[side], self.data
        return HandHwState(
            stamp_ns=self.stamp_ns, tick=self.tick, side=side, joint_names=h.joint_names,
            q=tuple(d.qpos[list(h.qpos_adr)].tolist()), qd=tuple(d.qvel[list(h.dof_adr)].tolist()),
            effort=tuple(d.qfrc_actuator[list(h.dof_adr)].tolist()),
            pad_names=tuple(p.name for p in h.pads), pad_shapes=tuple(p.shape for p in h.pads),
            taxels=tuple(tuple(d.sensordata[list(p.sensor_adr)].tolist()) for p in h.pads))

    def apply(self, cmd: HandHwCommand) -> None:
        h, m = self.hands[cmd.side], self.model
        efforts = cmd.effort_limit or (0.0,) * len(h.actuator_ids)
        for aid, q, e in zip(h.actuator_ids, cmd.q_ref, efforts, strict=True):
            self.data.ctrl[aid] = q
            if e > 0:
                m.actuator_forcelimited[aid] = 1
                m.actuator_forcerange[aid] = (-e, e)
            else:
                m.actuator_forcelimited[aid] = self._default_limited[aid]
                m.actuator_forcerange[aid] = self._default_range[aid]

    def step_tick(self) -> None:
        """One control period: physics steps with the arms' gravity fed forward."""
        for _ in range(self.steps):
            self.data.qfrc_applied[self._arm_dofs] = self.data.qfrc_bias[self._arm_dofs]
            mujoco.mj_step(self.model, self.data)
        self.tick += 1


def run(sim: HandSim, driver, ticks: int, until=None):
    """Play ``ticks`` control periods of one hand driver; stop early when ``until(state)`` is true.

    Returns:
        The last HandState.
    """
    state = None
    for _ in range(ticks):
        state = driver.on_hw_state(sim.hw_state(driver.side))
        sim.apply(driver.command(sim.tick))
        sim.step_tick()
        if until is not None and until(state):
            break
    return state
