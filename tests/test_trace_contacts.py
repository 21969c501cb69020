"""``mp trace contacts``: the cell of a recorded file built again in MuJoCo, posed from the recorded joints
and truth, and the hand's contacts listed (a file written by the recorder's writer, the real scenario)."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

import services.sim  # noqa: F401  (MUJOCO_GL=egl before MuJoCo picks a backend)
from common import cli, codec, keys
from common.messages import ArmState, FingerState, HandState, ObjectTruth, PrimitiveResult, TruthState
from services.recorder.writer import McapRecorder
from services.sim.world import World

CELL = "tcell"
SCENARIO, SEED = "empty_box", 5
S = 1_000_000_000  # ns
#: The sponge is put this far into the fingertip (m); the rebuilt contact's depth matches within DEPTH_TOL_M.
OVERLAP_M = 0.002
DEPTH_TOL_M = 0.0005
SPONGE_HALF_HEIGHT_M = 0.015  # models/objects/sponge.xml: its box is 3 cm tall, its origin at its bottom
TIP = "right_f3_dist_geom"


@pytest.fixture(scope="module")
def touching():
    """The arm off its home pose, and where its F3 fingertip's lowest point is there: a sponge put with its
    top OVERLAP_M over that point touches the fingertip only if the rebuild takes the recorded joints."""
    w = World(scenario=SCENARIO, seed=SEED)
    m, d = w.model, w.data
    arm = w.arm_io("right")
    q = arm.home_q + np.array([0.3, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    d.qpos[arm.qpos_adr] = q
    mujoco.mj_forward(m, d)
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, TIP)
    rot = d.geom_xmat[g].reshape(3, 3)
    low = d.geom_xpos[g] - [0.0, 0.0, float(np.abs(rot[2]) @ m.geom_size[g])]  # a box's lowest point
    hand = w.hand_io("right")
    base = d.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "right_hand_base")]
    return {"q": q, "tip": low, "truth": w.truth(), "joint_names": hand.joint_names,
            "hand_q": d.qpos[hand.qpos_adr].copy(), "ee": (*base.tolist(), 1.0, 0.0, 0.0, 0.0)}


def _arm(t_ns: int, q, ee) -> ArmState:
    return ArmState(stamp_ns=t_ns, tick=t_ns // 2_000_000, side="right", q=tuple(q), qd=(0.0,) * 7,
                    ee_pose=ee, wrench=(0.0,) * 6, wrench_base=(0.0,) * 6,
                    mode="twist", limited=False)


def _hand(t_ns: int, names, q, touching: bool) -> HandState:
    fingers = tuple(FingerState(name=f, blocked=False, in_contact=touching and f == "f3", force_n=0.0,
                                centroid=(0.0, 0.0, 0.0), taxels=(0.0,), shape=(1, 1))
                    for f in ("f1", "f2", "f3"))
    return HandState(stamp_ns=t_ns, tick=t_ns // 2_000_000, side="right", kind="barrett", joint_names=names,
                     q=tuple(q), aperture=1.0, preshape="default", fingers=fingers, mode="position")


def _truth(t_ns: int, drawn: TruthState, sponge_at=None) -> TruthState:
    objects = tuple(ObjectTruth(name=o.name, pose=(*sponge_at, 1.0, 0.0, 0.0, 0.0))
                    if sponge_at is not None and o.name == "obj_sponge" else o for o in drawn.objects)
    return TruthState(stamp_ns=t_ns, objects=objects, caps=())


def _put(rec, key, msg, t_ns):
    rec.put_sample(key, str(codec.encoding(msg)), codec.encode(msg), t_ns)


def _record(path, touching, metadata=None) -> None:
    """Arm and hand states every 0.1 s from 0 to 3 s (a finger in contact from 2 s), the drawn truth at 0.5 s
    and the sponge on the fingertip from 1.5 s, and a grasp that ran from 0.5 to 2.5 s."""
    rec = McapRecorder(str(path), metadata if metadata is not None else
                       {"cell": CELL, "scenario": SCENARIO, "seed": str(SEED)})
    top = touching["tip"] + [0.0, 0.0, OVERLAP_M]
    sponge = (float(top[0]), float(top[1]), float(top[2] - 2 * SPONGE_HALF_HEIGHT_M))
    for k in range(31):
        t = k * S // 10
        _put(rec, keys.arm_state(CELL, "right"), _arm(t, touching["q"], touching["ee"]), t)
        _put(rec, keys.hand_state(CELL, "right"),
             _hand(t, touching["joint_names"], touching["hand_q"], t >= 2 * S), t)
    _put(rec, keys.truth(CELL, "state"), _truth(S // 2, touching["truth"]), S // 2)
    _put(rec, keys.truth(CELL, "state"), _truth(3 * S // 2, touching["truth"], sponge), 3 * S // 2)
    res = PrimitiveResult(stamp_ns=5 * S // 2, tick=1250, execution_id="e1", primitive="grasp",
                          embodiment="torso/right", event="failure", message="grasp: nothing held",
                          measurements={}, outputs_json="{}", duration_s=2.0, ticks=1000)
    _put(rec, keys.executor_result(CELL, "right"), res, 5 * S // 2)
    rec.close()
    assert rec.error is None


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = cli.main(["trace", "contacts", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def _sponge_contacts(line: str) -> list[dict]:
    return [c for c in json.loads(line)["contacts"] if c["other_body"] == "obj_sponge"]


def test_contacts_are_those_of_the_recorded_joints_and_truth_at_the_instant(capsys, tmp_path, touching):
    """Before the sponge's truth puts it on the fingertip, the hand does not touch it; after, F3 overlaps it
    by OVERLAP_M (the arm posed from the recorded joints, not its home)."""
    path = tmp_path / "t.mcap"
    _record(path, touching)
    code, out, err = _run(capsys, path, "--at", 1.0, "--at", 1.6, "--json")
    assert code == 0, err
    before, after = out.splitlines()
    assert json.loads(before)["t_s"] == pytest.approx(1.0) and _sponge_contacts(before) == []
    (c,) = _sponge_contacts(after)
    assert c["hand_geom"] == TIP and c["other_geom"] == "sponge/sponge"
    assert c["distance_m"] == pytest.approx(-OVERLAP_M, abs=DEPTH_TOL_M)
    assert np.asarray(c["position"]) == pytest.approx(touching["tip"], abs=0.01)
    assert json.loads(after)["nearest"] == "obj_sponge"


def test_each_run_of_a_primitive_is_shown_at_its_first_touch(capsys, tmp_path, touching):
    """The grasp ran from 0.5 to 2.5 s and a finger was first in contact at 2.0 s: that instant, in text
    too, with the result's event and message."""
    path = tmp_path / "t.mcap"
    _record(path, touching)
    code, out, err = _run(capsys, path, "--primitive", "grasp", "--json")
    assert code == 0, err
    (line,) = out.splitlines()
    got = json.loads(line)
    assert got["t_s"] == pytest.approx(2.0) and got["event"] == "failure" and got["primitive"] == "grasp"
    assert [c["hand_geom"] for c in _sponge_contacts(line)] == [TIP]
    code, out, _ = _run(capsys, path, "--primitive", "grasp")
    assert code == 0 and out.startswith("t=2.000 s  grasp #0 (failure: grasp: nothing held)")
    assert TIP in out and "sponge/sponge" in out


def test_bad_requests_are_named(capsys, tmp_path, touching):
    """No recorded primitive of that name, a file without the recorder's scenario, a side the file has no
    states of, an unknown cell model, a bad margin: a message naming what is wrong, no traceback."""
    path = tmp_path / "t.mcap"
    _record(path, touching)
    code, _, err = _run(capsys, path, "--primitive", "unscrew")
    assert code == 1 and "no 'unscrew' result" in err
    bare = tmp_path / "bare.mcap"
    _record(bare, touching, metadata={"cell": CELL})
    code, _, err = _run(capsys, bare, "--at", 1.0)
    assert code == 2 and "no recorder 'run' metadata with cell, scenario and seed" in err
    code, _, err = _run(capsys, path, "--at", 1.0, "--side", "left")
    assert code == 2 and f"no {keys.arm_state(CELL, 'left')} messages" in err
    code, _, err = _run(capsys, path, "--at", 1.0, "--model", "nosuch")
    assert code == 2 and "no cell model" in err and "nosuch" in err
    code, _, err = _run(capsys, path, "--at", 1.0, "--margin-mm", "nan")
    assert code == 2 and "--margin-mm nan" in err
    code, _, err = _run(capsys, tmp_path / "missing.mcap", "--at", 1.0)
    assert code == 2 and "cannot read" in err
