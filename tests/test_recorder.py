"""The recorder as a process over a real Zenoh router: round trip, SIGTERM, kill -9.

The file is read back with ``mcap.reader.make_reader`` and plain ``json``, and every
message is validated against its channel's JSON Schema with ``jsonschema``.
"""

from __future__ import annotations

import base64
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from common import cli, codec, keys
from common.messages import ArmState, CameraSnapshot, ClockTick, HandCommand, ResetRequest, SimEvent
from services.recorder import foxglove
from services.recorder.reading import MAGIC, Trace

REPO = Path(__file__).resolve().parents[1]
CELL = "reccell"
REVISION = "test-revision-0123"
START_TIMEOUT_S = 20.0  # generous bounds for process start/stop on a loaded machine; not timing targets
STOP_TIMEOUT_S = 20.0
POLL_S = 0.05
CHUNK_PERIOD_S = 0.2  # short time bound so that the kill -9 test stays short
CAM_W, CAM_H = 16, 12


class Recorder:
    """``python -m services.recorder`` as a subprocess."""

    def __init__(self, router: str, out_dir: Path, *extra: str):
        env = {**os.environ, "MP_REVISION": REVISION, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.recorder", "--cell", CELL, "--connect", router,
             "--output-dir", str(out_dir), "--scenario", "bottle_cap", "--seed", "7", *extra],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        assert line.startswith("recording to "), f"unexpected first line {line!r}; stderr: {self._stderr()}"
        self.path = Path(line.removeprefix("recording to ").strip())

    def _stderr(self) -> str:
        if self.proc.poll() is None:
            return "(running)"
        return self.proc.stderr.read()

    def wait_alive(self, session: zenoh.Session) -> None:
        """Until the recorder's liveliness token is seen (it subscribes before declaring it)."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"recorder exited: {self._stderr()}"
            if list(session.liveliness().get(keys.alive(CELL, "recorder"), timeout=1.0)):
                return
            time.sleep(POLL_S)
        raise AssertionError("recorder never became alive")

    def stop(self, sig=signal.SIGINT) -> tuple[int, str]:
        self.proc.send_signal(sig)
        try:
            _, err = self.proc.communicate(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
            raise AssertionError(f"recorder did not stop on {sig!r}: {err}") from None
        return self.proc.returncode, err

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


@pytest.fixture
def start_recorder(router_endpoint, tmp_path):
    started: list[Recorder] = []

    def start(*extra: str) -> Recorder:
        rec = Recorder(router_endpoint, tmp_path / "runs", *extra)
        started.append(rec)
        return rec

    yield start
    for rec in started:  # never leave a process behind, even when a test fails
        rec.kill()


def publisher(session: zenoh.Session, key: str, cls, encoding: zenoh.Encoding | None = None
              ) -> zenoh.Publisher:
    """A publisher that has seen the recorder's subscription (so no sample is put into the void)."""
    pub = session.declare_publisher(key, encoding=encoding or codec.encoding(cls))
    deadline = time.monotonic() + START_TIMEOUT_S
    while not pub.matching_status.matching:
        assert time.monotonic() < deadline, f"no subscriber ever matched {key}"
        time.sleep(POLL_S)
    return pub


def arm_state(i: int) -> ArmState:
    return ArmState(stamp_ns=2_000_000 * i, tick=i, side="right", q=tuple(0.01 * i * j for j in range(7)),
                    qd=(0.1,) * 7, ee_pose=(0.5, -0.2, 0.3, 1.0, 0.0, 0.0, 0.0),
                    wrench=(0.0, 0.0, -0.25 * i, 0.0, 0.0, 0.0),
                    wrench_base=(0.0, 0.0, -0.25 * i, 0.0, 0.0, 0.0), mode="twist", limited=i % 2 == 0)


def snapshot(i: int) -> CameraSnapshot:
    rgb = (np.arange(CAM_W * CAM_H * 3) * (i + 1) % 256).astype(np.uint8).tobytes()
    depth = np.full(CAM_W * CAM_H, 0.8 + 0.1 * i, dtype=np.float32).tobytes()
    return CameraSnapshot(stamp_ns=100_000_000 * i, camera="head", width=CAM_W, height=CAM_H, fx=20.0,
                          fy=20.0, cx=7.5, cy=5.5, pose=(0.0, 0.0, 1.3, 0.5, -0.5, 0.5, -0.5), rgb=rgb,
                          depth=depth, renderer="raycast")


def read_finished(path: Path):
    """(summary, [(schema, channel, message)], metadata) through the summary-based reader."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        return reader.get_summary(), list(reader.iter_messages()), list(reader.iter_metadata())


def by_topic(msgs) -> dict[str, list]:
    out: dict[str, list] = {}
    for s, c, m in msgs:
        out.setdefault(c.topic, []).append((s, c, m))
    return out


def test_round_trip_over_a_real_router(session, start_recorder):
    t_before = time.time_ns()
    rec = start_recorder()
    rec.wait_alive(session)

    sent: dict[str, list] = {
        keys.arm_state(CELL, "right"): [arm_state(i) for i in range(30)],
        keys.clock(CELL): [ClockTick(stamp_ns=2_000_000 * i, tick=i, period_ns=2_000_000, mode="lockstep")
                           for i in range(10)],
        keys.hand_cmd(CELL, "left"): [HandCommand(stamp_ns=5, tick=1, mode="preshape", preshape="pinch")],
        keys.sim_event(CELL): [SimEvent(stamp_ns=9, kind="reset", message="scenario bottle_cap")],
        keys.truth(CELL, "reset_request"): [ResetRequest(scenario="bottle_cap", seed=7)],  # no stamp_ns
        keys.camera_stream(CELL, "head"): [snapshot(i) for i in range(3)],
    }
    pubs = {key: publisher(session, key, type(msgs[0])) for key, msgs in sent.items()}
    for key, msgs in sent.items():
        for m in msgs:
            pubs[key].put(codec.encode(m))
    # bad input the recorder must keep raw, and survive
    bad_key = keys.arm_state(CELL, "left")
    bad_pub = publisher(session, bad_key, ArmState)
    bad_payloads = [b"{not json", codec.encode(arm_state(1)).replace(b'"tick":1', b'"tick":"one"')]
    for p in bad_payloads:
        bad_pub.put(p)
    untyped_key = keys.hand_event(CELL, "left")
    publisher(session, untyped_key, None, zenoh.Encoding.TEXT_PLAIN).put(b"plain text")
    token = session.liveliness().declare_token(keys.alive(CELL, "test-publisher"))
    _wait_recorded(rec.path, keys.alive_all(CELL), lambda m: m["service"] == "test-publisher")
    token.undeclare()  # only once its appearance is on file: else the two may cancel out on the way
    last = publisher(session, keys.arm_state(CELL, "right"), ArmState)  # still recording after all that
    sent[keys.arm_state(CELL, "right")].append(arm_state(99))
    last.put(codec.encode(arm_state(99)))
    n_typed = sum(len(v) for v in sent.values())
    n_derived = 3 * len(sent[keys.camera_stream(CELL, "head")])  # rgb, depth, calibration
    n_liveliness = 3  # the recorder's own token, the test token's appearance and disappearance
    _wait_written(rec.path, n_typed + n_derived + len(bad_payloads) + 1 + n_liveliness)
    t_after = time.time_ns()

    code, err = rec.stop(signal.SIGINT)
    assert code == 0, err

    summary, msgs, meta = read_finished(rec.path)
    assert summary is not None and summary.statistics.message_count == len(msgs)
    assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
    run = next(m.metadata for m in meta if m.name == "run")
    assert run["cell"] == CELL and run["scenario"] == "bottle_cap" and run["seed"] == "7"
    assert run["revision"] == REVISION and run["host"] == socket.gethostname() and run["start_wall_time"]
    assert rec.path.name.endswith(f"-{CELL}.mcap")

    for schema, channel, message in msgs:  # every typed message matches its channel's schema
        if channel.schema_id:
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            jsonschema.Draft202012Validator(json.loads(schema.data)).validate(json.loads(message.data))
        assert t_before <= message.log_time <= t_after

    topics = by_topic(msgs)
    for key, msgs_sent in sent.items():
        got = [(s, m) for s, c, m in topics[key] if c.schema_id]
        assert [json.loads(m.data) for _, m in got] == [codec.to_dict(x) for x in msgs_sent], key
        assert {s.name for s, _ in got} == {msgs_sent[0].TYPE_NAME}
        stamps = [getattr(x, "stamp_ns", None) for x in msgs_sent]
        if stamps[0] is not None:
            assert [m.publish_time for _, m in got] == stamps
        else:
            assert all(m.publish_time == m.log_time for _, m in got)

    raw = topics[bad_key]
    assert [m.data for _, _, m in raw] == bad_payloads and all(c.schema_id == 0 for _, c, _ in raw)
    assert [m.data for _, _, m in topics[untyped_key]] == [b"plain text"]

    cam = keys.camera_stream(CELL, "head")
    for i, (_, _, m) in enumerate(topics[f"{cam}/rgb"]):
        img = json.loads(m.data)
        assert (img["width"], img["height"], img["encoding"]) == (CAM_W, CAM_H, "rgb8")
        assert img["step"] == 3 * CAM_W
        assert base64.b64decode(img["data"]) == snapshot(i).rgb
    depths = topics[f"{cam}/depth"]
    assert [json.loads(m.data)["encoding"] for _, _, m in depths] == ["32FC1"] * 3
    d0 = np.frombuffer(base64.b64decode(json.loads(depths[0][2].data)["data"]), dtype="<f4")
    assert d0.shape == (CAM_W * CAM_H,) and np.array_equal(d0, np.frombuffer(snapshot(0).depth, np.float32))
    assert {s.name for s, _, _ in topics[f"{cam}/rgb"] + depths} == {foxglove.RAW_IMAGE}
    assert {s.name for s, _, _ in topics[f"{cam}/calibration"]} == {foxglove.CAMERA_CALIBRATION}

    changes = [json.loads(m.data) for _, _, m in topics[keys.alive_all(CELL)]]
    mine = [c["alive"] for c in changes if c["service"] == "test-publisher"]
    assert mine == [True, False]
    assert any(c["service"] == "recorder" and c["alive"] for c in changes)


def _wait_written(path: Path, n: int) -> None:
    """Until the running recorder has handed at least n messages to the file (complete chunks)."""
    deadline = time.monotonic() + START_TIMEOUT_S
    seen = 0
    while time.monotonic() < deadline:
        seen = sum(1 for _ in Trace(str(path), warn=lambda _t: None).messages())
        if seen >= n:
            return
        time.sleep(POLL_S)
    raise AssertionError(f"only {seen} of {n} messages reached {path}")


def _wait_recorded(path: Path, topic: str, pred) -> None:
    """Until the running recorder has a message on ``topic`` satisfying ``pred`` in the file."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if any(pred(json.loads(r.data)) for r in Trace(str(path), warn=lambda _t: None).messages(topic)):
            return
        time.sleep(POLL_S)
    raise AssertionError(f"nothing as expected on {topic} in {path}")


def test_sigterm_finishes_the_file_whole(session, start_recorder):
    rec = start_recorder("--exclude", keys.clock(CELL))
    rec.wait_alive(session)
    pub = publisher(session, keys.arm_state(CELL, "right"), ArmState)
    clock = publisher(session, keys.clock(CELL), ClockTick)
    for i in range(5):
        pub.put(codec.encode(arm_state(i)))
        clock.put(codec.encode(ClockTick(stamp_ns=i, tick=i, period_ns=1, mode="realtime")))
    _wait_written(rec.path, 5)
    code, err = rec.stop(signal.SIGTERM)
    assert code == 0, err
    summary, msgs, meta = read_finished(rec.path)
    assert summary is not None and summary.chunk_indexes
    topics = by_topic(msgs)
    assert len(topics[keys.arm_state(CELL, "right")]) == 5
    assert keys.clock(CELL) not in topics
    end = next(m.metadata for m in meta if m.name == "run_end")
    assert end["excluded"] == "5" and end["dropped"] == "0"


def test_kill_9_keeps_every_complete_chunk(session, start_recorder, tmp_path, capsys):
    rec = start_recorder("--chunk-period", str(CHUNK_PERIOD_S))
    rec.wait_alive(session)
    key = keys.arm_state(CELL, "right")
    pub = publisher(session, key, ArmState)
    first = [arm_state(i) for i in range(20)]
    for m in first:
        pub.put(codec.encode(m))
    _wait_written(rec.path, len(first))  # low traffic: only the time bound gets them to the file
    for i in range(20, 40):
        pub.put(codec.encode(arm_state(i)))
    rec.proc.send_signal(signal.SIGKILL)
    rec.proc.communicate(timeout=STOP_TIMEOUT_S)

    assert rec.path.read_bytes()[-len(MAGIC):] != MAGIC  # no footer: the summary-based reader cannot
    notes: list[str] = []
    trace = Trace(str(rec.path), warn=notes.append)
    assert trace.truncated and notes
    got = [json.loads(r.data) for r in trace.messages(key)]
    assert got[: len(first)] == [codec.to_dict(m) for m in first]
    assert got == [codec.to_dict(arm_state(i)) for i in range(len(got))]  # whatever follows is intact too
    assert dict(trace.metadata())["run"]["revision"] == REVISION

    for argv in (["info", rec.path], ["cat", rec.path, "--limit", "3"],
                 ["plot", rec.path, "--topic", key, "--field", "wrench.2", "-o", tmp_path / "k.png"]):
        assert cli.main(["trace", *map(str, argv)]) == 0
        _, err = capsys.readouterr()
        assert "reading as a stream" in err
    assert (tmp_path / "k.png").stat().st_size > 0
