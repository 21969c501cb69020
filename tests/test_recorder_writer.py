"""The recorder's MCAP writer and Foxglove conversion, on real files (no bus)."""

from __future__ import annotations

import base64
import json
import time

import jsonschema
import pytest
from mcap.reader import make_reader

from common import codec, keys
from common.messages import ArmState, CameraSnapshot, ClockTick
from services.recorder import foxglove
from services.recorder.reading import Trace
from services.recorder.writer import JSONSCHEMA, RAW_ENCODING, McapRecorder

CELL = "wcell"
WAIT_S = 10.0  # generous upper bound for the writer thread to act; not a timing target
POLL_S = 0.02
CHUNK_PERIOD_S = 0.1  # short time bound so that the test stays short


def arm_state(i: int) -> ArmState:
    return ArmState(stamp_ns=1_000_000 * i, tick=i, side="right", q=tuple(0.1 * i + j for j in range(7)),
                    qd=(0.0,) * 7, ee_pose=(0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0),
                    wrench=(0.0, 0.0, -2.0 * i, 0.0, 0.0, 0.0), wrench_base=(0.0,) * 6, mode="idle",
                    limited=False)


def snapshot(width: int = 4, height: int = 3, rgb: bytes | None = None) -> CameraSnapshot:
    import numpy as np

    rgb = bytes(range(width * height * 3)) if rgb is None else rgb
    depth = np.linspace(0.5, 2.0, width * height, dtype=np.float32).tobytes()
    return CameraSnapshot(stamp_ns=2_500_000_000, camera="head", width=width, height=height, fx=500.0,
                          fy=501.0, cx=2.0, cy=1.5, pose=(0.0, 0.0, 1.2, 1.0, 0.0, 0.0, 0.0), rgb=rgb,
                          depth=depth, renderer="raycast")


def put(rec: McapRecorder, key: str, msg, t_ns: int | None = None) -> None:
    rec.put_sample(key, str(codec.encoding(msg)), codec.encode(msg), t_ns or time.time_ns())


def wait_for(pred, what: str):
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(POLL_S)
    raise AssertionError(f"timed out after {WAIT_S} s waiting for {what}")


def read_all(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        return reader.get_summary(), list(reader.iter_messages()), list(reader.iter_metadata())


def test_typed_messages_keep_bytes_schema_and_sim_time(tmp_path):
    path = tmp_path / "a.mcap"
    rec = McapRecorder(str(path), {"cell": CELL, "scenario": "s1"})
    key = keys.arm_state(CELL, "right")
    sent = [arm_state(i) for i in range(5)]
    for m in sent:
        put(rec, key, m, t_ns=1_700_000_000_000_000_000 + m.tick)
    tick = ClockTick(stamp_ns=42, tick=1, period_ns=2_000_000, mode="lockstep")
    put(rec, keys.clock(CELL), tick)
    stats = rec.close()
    assert stats.total == 6 and stats.raw == 0 and rec.error is None

    summary, msgs, meta = read_all(path)
    assert summary is not None and summary.statistics.message_count == 6
    assert meta[0].name == "run" and meta[0].metadata == {"cell": CELL, "scenario": "s1"}
    assert meta[-1].name == "run_end" and meta[-1].metadata["messages"] == "6"
    arm = [(s, c, m) for s, c, m in msgs if c.topic == key]
    assert [json.loads(m.data) for _, _, m in arm] == [codec.to_dict(m) for m in sent]
    assert [m.publish_time for _, _, m in arm] == [m.stamp_ns for m in sent]
    assert [m.log_time for _, _, m in arm] == [1_700_000_000_000_000_000 + m.tick for m in sent]
    schema, channel, _ = arm[0]
    assert (schema.name, schema.encoding, channel.message_encoding) == ("mp.ArmState", JSONSCHEMA, "json")
    assert json.loads(schema.data) == codec.json_schema(ArmState)


def test_undecodable_and_unknown_payloads_are_kept_raw(tmp_path):
    path = tmp_path / "raw.mcap"
    rec = McapRecorder(str(path), {})
    key = keys.arm_state(CELL, "left")
    bad = [
        (str(codec.encoding(ArmState)), b"\xff\xfe not json"),
        (str(codec.encoding(ArmState)), b'{"stamp_ns": 1}'),  # missing fields
        (str(codec.encoding(ArmState)), codec.encode(arm_state(1)).replace(b'"tick":1', b'"tick":NaN')),
        (str(codec.encoding(CameraSnapshot)), codec.encode(snapshot()).replace(b'"rgb":"', b'"rgb":"A')),
        (str(codec.encoding(ArmState)), b"[" * 100_000 + b"]" * 100_000),  # too deep for any parser
        ("application/json;mp.NoSuchType", b"{}"),
        ("text/plain", b"hello"),
        ("zenoh/bytes", b""),
    ]
    for enc, payload in bad:
        rec.put_sample(key, enc, payload, time.time_ns())
    put(rec, key, arm_state(2))  # a good one after the bad ones is still recorded, typed
    stats = rec.close()
    assert stats.raw == len(bad)

    _, msgs, _ = read_all(path)
    raw = [(s, c, m) for s, c, m in msgs if c.schema_id == 0]
    assert [m.data for _, _, m in raw] == [p for _, p in bad]
    assert all(s is None and c.message_encoding == RAW_ENCODING and c.topic == key for s, c, _ in raw)
    assert {c.metadata["zenoh_encoding"] for _, c, _ in raw} == {e for e, _ in bad}
    typed = [m for s, c, m in msgs if c.schema_id != 0]
    assert [json.loads(m.data) for m in typed] == [codec.to_dict(arm_state(2))]


def test_open_chunk_reaches_the_file_within_the_time_bound(tmp_path):
    """Low traffic: the chunk is far below the size bound, yet it is written before close."""
    path = tmp_path / "t.mcap"
    rec = McapRecorder(str(path), {}, chunk_size=1 << 20, chunk_period_s=CHUNK_PERIOD_S)
    try:
        put(rec, keys.arm_state(CELL, "right"), arm_state(7))
        trace = wait_for(lambda: _streamed_count(path) == 1 and Trace(str(path), warn=lambda _t: None),
                         "the message to be in a complete chunk")
        assert trace.truncated  # unfinished file, read as a stream
        assert [json.loads(r.data)["tick"] for r in trace.messages()] == [7]
        assert rec.stats.chunks_by_time >= 1
    finally:
        rec.close()


def _streamed_count(path) -> int:
    return sum(1 for _ in Trace(str(path), warn=lambda _t: None).messages())


def test_chunks_are_bounded_in_size(tmp_path):
    chunk_size = 4096
    path = tmp_path / "s.mcap"
    rec = McapRecorder(str(path), {}, chunk_size=chunk_size)
    n = 200
    for i in range(n):
        put(rec, keys.arm_state(CELL, "right"), arm_state(i))
    rec.close()
    summary, msgs, _ = read_all(path)
    one = len(codec.encode(arm_state(n))) + 64  # a message record may overshoot the bound once
    assert len(summary.chunk_indexes) > 1
    assert all(ci.uncompressed_size <= chunk_size + one for ci in summary.chunk_indexes)
    assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
    assert len(msgs) == n


def test_exclude_predicate_and_liveliness_channel(tmp_path):
    path = tmp_path / "e.mcap"
    skipped = keys.lockstep_ack(CELL, keys.SIM_SCOPE, "arm-right")
    rec = McapRecorder(str(path), {}, exclude=lambda key: key == skipped)
    put(rec, skipped, arm_state(1))
    put(rec, keys.arm_state(CELL, "right"), arm_state(2))
    topic = keys.alive_all(CELL)
    rec.put_liveliness(topic, keys.alive(CELL, "sim"), True, time.time_ns())
    rec.put_liveliness(topic, keys.alive(CELL, "sim"), False, time.time_ns())
    stats = rec.close()
    assert stats.excluded == 1
    _, msgs, _ = read_all(path)
    assert skipped not in {c.topic for _, c, _ in msgs}
    live = [(s, json.loads(m.data)) for s, c, m in msgs if c.topic == topic]
    assert [d for _, d in live] == [{"key": keys.alive(CELL, "sim"), "service": "sim", "alive": True},
                                    {"key": keys.alive(CELL, "sim"), "service": "sim", "alive": False}]
    for s, d in live:
        jsonschema.validate(d, json.loads(s.data))


def test_recorder_refuses_an_existing_file(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"keep me")
    with pytest.raises(FileExistsError):
        McapRecorder(str(path), {})
    assert path.read_bytes() == b"keep me"


# ------------------------------------------------------------------ foxglove


def test_foxglove_messages_of_a_snapshot_match_their_schemas():
    snap = snapshot()
    key = keys.camera_stream(CELL, "head")
    derived, problems = foxglove.from_snapshot(key, snap)
    assert problems == []
    by_topic = {d.topic: d for d in derived}
    assert set(by_topic) == {f"{key}/rgb", f"{key}/depth", f"{key}/calibration"}
    for d in derived:
        jsonschema.validate(json.loads(d.data), foxglove.SCHEMAS[d.schema_name])
    rgb = json.loads(by_topic[f"{key}/rgb"].data)
    depth = json.loads(by_topic[f"{key}/depth"].data)
    cal = json.loads(by_topic[f"{key}/calibration"].data)
    assert (rgb["width"], rgb["height"], rgb["encoding"], rgb["step"]) == (4, 3, "rgb8", 12)
    assert base64.b64decode(rgb["data"]) == snap.rgb
    assert (depth["encoding"], depth["step"]) == ("32FC1", 16)
    assert base64.b64decode(depth["data"]) == snap.depth
    assert rgb["timestamp"] == {"sec": 2, "nsec": 500_000_000} and rgb["frame_id"] == "head"
    assert cal["K"] == [500.0, 0.0, 2.0, 0.0, 501.0, 1.5, 0.0, 0.0, 1.0]
    assert cal["P"] == [500.0, 0.0, 2.0, 0.0, 0.0, 501.0, 1.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert cal["distortion_model"] == "plumb_bob"


def test_foxglove_skips_an_image_of_the_wrong_size_and_says_so():
    snap = snapshot(rgb=b"\x00" * 5)
    derived, problems = foxglove.from_snapshot("k", snap)
    assert [d.topic for d in derived] == ["k/depth", "k/calibration"]
    assert len(problems) == 1 and "rgb has 5 bytes" in problems[0] and "36" in problems[0]


def test_snapshot_is_recorded_both_original_and_as_foxglove(tmp_path):
    path = tmp_path / "cam.mcap"
    rec = McapRecorder(str(path), {})
    key = keys.camera_stream(CELL, "head")
    snap = snapshot()
    put(rec, key, snap)
    rec.close()
    _, msgs, _ = read_all(path)
    topics = {c.topic: (s.name, m) for s, c, m in msgs}
    assert topics[key][0] == "mp.CameraSnapshot"
    assert codec.decode(topics[key][1].data, CameraSnapshot) == snap
    assert topics[f"{key}/rgb"][0] == foxglove.RAW_IMAGE
    assert topics[f"{key}/calibration"][0] == foxglove.CAMERA_CALIBRATION
    assert all(m.publish_time == snap.stamp_ns for _, m in topics.values())


def test_perceptions_annotated_image_is_recorded_as_a_foxglove_image(tmp_path):
    import cv2
    import numpy as np

    from common.messages import AnnotatedImage

    pixels = np.zeros((3, 4, 3), np.uint8)
    pixels[1, 2] = (255, 0, 0)
    ok, jpeg = cv2.imencode(".jpg", pixels)
    assert ok
    key = keys.perception_annotated(CELL)
    images = [AnnotatedImage(stamp_ns=2_500_000_000, camera="head", width=4, height=3, encoding="jpeg",
                             data=jpeg.tobytes(), caption="1 cluster"),
              AnnotatedImage(stamp_ns=2_600_000_000, camera="head", width=4, height=3, encoding="rgb8",
                             data=pixels.tobytes())]
    path = tmp_path / "annotated.mcap"
    rec = McapRecorder(str(path), {})
    for img in images:
        put(rec, key, img)
    rec.close()
    _, msgs, _ = read_all(path)
    derived = [(s.name, json.loads(m.data), m.publish_time) for s, c, m in msgs if c.topic == f"{key}/image"]
    assert [(name, t) for name, _, t in derived] == [(foxglove.COMPRESSED_IMAGE, 2_500_000_000),
                                                      (foxglove.RAW_IMAGE, 2_600_000_000)]
    for name, data, _ in derived:
        jsonschema.validate(data, foxglove.SCHEMAS[name])
    assert derived[0][1]["format"] == "jpeg" and base64.b64decode(derived[0][1]["data"]) == jpeg.tobytes()
    assert derived[1][1]["encoding"] == "rgb8" and base64.b64decode(derived[1][1]["data"]) == pixels.tobytes()
    bad = AnnotatedImage(stamp_ns=1, camera="head", width=4, height=3, encoding="bmp", data=b"x")
    problem = f"{key}: image encoding 'bmp' is not jpeg, png or rgb8"
    assert foxglove.from_annotated(key, bad) == ([], [problem])
