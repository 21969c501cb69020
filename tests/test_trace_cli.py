"""``mp trace info|cat|plot`` on files written by the recorder's writer, finished and cut short."""

from __future__ import annotations

import base64
import dataclasses
import json

import matplotlib
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap.writer import Writer

from common import cli, codec, keys
from common.messages import ArmState, ClockTick
from services.recorder.reading import Trace
from services.recorder.trace_cli import field_value, scan_spans
from services.recorder.writer import McapRecorder

matplotlib.use("Agg")

CELL = "tcell"
N_ARM = 50
N_CLOCK = 20
LOG_PERIOD_NS = 10_000_000  # 100 Hz of receive time for the arm states
CLOCK_PERIOD_NS = 20_000_000  # 50 Hz
T0_NS = 1_750_000_000_000_000_000
RATE_TOL_HZ = 1e-6
TIME_TOL_S = 1e-9
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ARM_KEY = keys.arm_state(CELL, "right")
CLOCK_KEY = keys.clock(CELL)


def arm_state(i: int) -> ArmState:
    return ArmState(stamp_ns=2_000_000 * i, tick=i, side="right", q=(0.01 * i,) * 7, qd=(0.0,) * 7,
                    ee_pose=(0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0),
                    wrench=(0.1 * i, 0.0, -0.5 * i, 0.0, 0.0, 0.0), wrench_base=(0.0,) * 6,
                    mode="twist", limited=False)


def record(path, chunk_size: int = 2048) -> None:
    """A file with N_ARM arm states at 100 Hz, N_CLOCK ticks at 50 Hz and one raw sample."""
    rec = McapRecorder(str(path), {"cell": CELL, "scenario": "cap", "seed": "3"}, chunk_size=chunk_size)
    for i in range(N_ARM):
        m = arm_state(i)
        rec.put_sample(ARM_KEY, str(codec.encoding(m)), codec.encode(m), T0_NS + i * LOG_PERIOD_NS)
    for i in range(N_CLOCK):
        m = ClockTick(stamp_ns=2_000_000 * i, tick=i, period_ns=2_000_000, mode="lockstep")
        rec.put_sample(CLOCK_KEY, str(codec.encoding(m)), codec.encode(m), T0_NS + i * CLOCK_PERIOD_NS)
    rec.put_sample(keys.sim_event(CELL), "text/plain", b"not a typed message", T0_NS)
    rec.close()
    assert rec.error is None


@pytest.fixture
def trace_file(tmp_path):
    path = tmp_path / "run.mcap"
    record(path)
    return path


def run(capsys, *argv) -> tuple[int, str, str]:
    code = cli.main(["trace", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def test_info_counts_rates_duration_and_metadata(capsys, trace_file):
    code, out, err = run(capsys, "info", trace_file, "--json")
    assert code == 0 and err == ""
    info = json.loads(out)
    assert info["truncated"] is False
    assert info["metadata"]["run"] == {"cell": CELL, "scenario": "cap", "seed": "3"}
    chans = {c["topic"]: c for c in info["channels"]}
    assert chans[ARM_KEY]["schema"] == "mp.ArmState" and chans[ARM_KEY]["count"] == N_ARM
    assert chans[CLOCK_KEY]["count"] == N_CLOCK
    assert chans[ARM_KEY]["rate_hz"] == pytest.approx(1e9 / LOG_PERIOD_NS, abs=RATE_TOL_HZ)
    assert chans[CLOCK_KEY]["rate_hz"] == pytest.approx(1e9 / CLOCK_PERIOD_NS, abs=RATE_TOL_HZ)
    assert chans[keys.sim_event(CELL)]["schema"] == "(raw)" and chans[keys.sim_event(CELL)]["rate_hz"] is None
    assert info["messages"] == N_ARM + N_CLOCK + 1
    expected_s = max((N_ARM - 1) * LOG_PERIOD_NS, (N_CLOCK - 1) * CLOCK_PERIOD_NS) / 1e9
    assert info["duration_s"] == pytest.approx(expected_s, abs=TIME_TOL_S)
    sim_span_s = (N_ARM - 1) * 2_000_000 / 1e9  # the arm states' stamp_ns span the longest sim time
    assert info["sim_time_span_s"] == pytest.approx(sim_span_s, abs=TIME_TOL_S)


def test_info_text_lists_every_channel(capsys, trace_file):
    code, out, _ = run(capsys, "info", trace_file)
    assert code == 0
    assert "finished" in out and "scenario=cap" in out
    expected = ((ARM_KEY, "mp.ArmState"), (CLOCK_KEY, "mp.ClockTick"), (keys.sim_event(CELL), "(raw)"))
    for topic, schema in expected:
        line = next(ln for ln in out.splitlines() if topic in ln)
        assert schema in line


def test_cat_prints_decoded_messages_filtered_and_limited(capsys, trace_file):
    code, out, _ = run(capsys, "cat", trace_file, "--topic", f"mp/{CELL}/arm/*/state", "--limit", 7)
    assert code == 0
    rows = [json.loads(line) for line in out.splitlines()]
    assert len(rows) == 7
    assert [r["message"] for r in rows] == [codec.to_dict(arm_state(i)) for i in range(7)]
    assert [r["publish_time"] for r in rows] == [arm_state(i).stamp_ns for i in range(7)]
    assert [r["log_time"] for r in rows] == [T0_NS + i * LOG_PERIOD_NS for i in range(7)]
    assert {r["topic"] for r in rows} == {ARM_KEY}


def test_cat_shows_a_raw_sample_as_base64(capsys, trace_file):
    code, out, _ = run(capsys, "cat", trace_file, "--topic", keys.sim_event(CELL))
    assert code == 0
    (row,) = [json.loads(line) for line in out.splitlines()]
    assert base64.b64decode(row["raw_base64"]) == b"not a typed message"
    assert row["message"] is None and row["zenoh_encoding"] == "text/plain"


def test_plot_writes_a_png(capsys, tmp_path, trace_file):
    png = tmp_path / "fz.png"
    code, out, err = run(capsys, "plot", trace_file, "--topic", ARM_KEY, "--field", "wrench.2,wrench.0",
                         "-o", png)
    assert code == 0, err
    assert png.read_bytes()[:8] == PNG_MAGIC
    assert f"2 series, {2 * N_ARM} points" in out
    image = matplotlib.image.imread(str(png))
    assert image.shape[0] > 100 and image.shape[1] > 100


def test_plot_of_a_missing_field_fails_clearly(capsys, tmp_path, trace_file):
    png = tmp_path / "none.png"
    code, _, err = run(capsys, "plot", trace_file, "--topic", ARM_KEY, "--field", "nosuch.1", "-o", png)
    assert code == 1 and "no field 'nosuch'" in err and not png.exists()


def test_reader_errors_are_messages_not_tracebacks(capsys, tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not mcap")
    code, _, err = run(capsys, "info", bad)
    assert code == 2 and "not an MCAP file" in err
    code, _, err = run(capsys, "cat", tmp_path / "missing.mcap")
    assert code == 2 and "cannot read" in err


def _messages_per_chunk(path) -> list[tuple[int, int, int]]:
    """(chunk start offset, chunk length, messages in it) of a finished file, by mcap's own reader."""
    out = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset + 1 + 8)
            chunk = Chunk.read(ReadDataStream(f))
            out.append((ci.chunk_start_offset, ci.chunk_length,
                        sum(isinstance(r, Message) for r in breakup_chunk(chunk))))
    return out


@pytest.mark.parametrize("where", ["mid_second_chunk", "mid_last_chunk", "in_summary"])
def test_tools_read_a_file_cut_short(capsys, tmp_path, trace_file, where):
    """A file cut short (as by kill -9): the tools read every chunk complete before the cut."""
    chunks = _messages_per_chunk(trace_file)
    assert len(chunks) >= 3, "the fixture must span several chunks"
    data = trace_file.read_bytes()
    total = N_ARM + N_CLOCK + 1
    if where == "in_summary":
        cut_at, expected = len(data) - 40, total
    else:
        k = 1 if where == "mid_second_chunk" else len(chunks) - 1
        start, length, _ = chunks[k]
        cut_at, expected = start + length // 2, sum(n for _, _, n in chunks[:k])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:cut_at])

    code, out, err = run(capsys, "info", cut, "--json")
    assert code == 0 and "reading as a stream" in err
    info = json.loads(out)
    assert info["truncated"] is True and info["metadata"]["run"]["cell"] == CELL
    assert info["messages"] == expected

    code, out, err = run(capsys, "cat", cut)
    assert code == 0
    rows = [json.loads(line) for line in out.splitlines()]
    arm = [r["message"] for r in rows if r["topic"] == ARM_KEY]
    assert arm == [codec.to_dict(arm_state(i)) for i in range(len(arm))]  # a prefix, intact
    assert len(rows) == expected

    code, _, err = run(capsys, "plot", cut, "--topic", ARM_KEY, "--field", "q.0", "-o", tmp_path / "c.png")
    assert code == 0, err


def test_streaming_read_matches_the_summary_read(trace_file):
    whole = Trace(str(trace_file))
    assert not whole.truncated
    streamed = Trace(str(trace_file))
    streamed.truncated = True  # force the fallback path on a finished file
    key = lambda r: (r.channel.topic, r.log_time, r.data)  # noqa: E731
    assert sorted(map(key, whole.messages())) == sorted(map(key, streamed.messages()))
    assert whole.metadata() == streamed.metadata()
    assert streamed.stop_reason == "end of file"


def test_info_of_a_finished_file_reads_its_index_and_gives_what_a_scan_does(trace_file):
    trace = Trace(str(trace_file))
    assert len(_messages_per_chunk(trace_file)) >= 3, "the fixture must span several chunks"
    spans = trace.spans()
    assert spans is not None and spans == scan_spans(trace)
    arm = next(cid for cid, c in trace.channels().items() if c.topic == ARM_KEY)
    assert spans.channels[arm] == (N_ARM, T0_NS, T0_NS + (N_ARM - 1) * LOG_PERIOD_NS)
    assert spans.publish == (0, (N_ARM - 1) * 2_000_000)


def test_the_stamps_span_is_the_recorders_even_when_the_greatest_is_mid_file(tmp_path):
    path = tmp_path / "reset.mcap"
    rec = McapRecorder(str(path), {"cell": CELL}, chunk_size=2048)
    for i in range(N_ARM):  # the sim reset mid-file: its greatest stamp is in a middle chunk
        stamp = 10_000_000 * i if i < N_ARM // 2 else 2_000_000 * (i - N_ARM // 2)
        m = dataclasses.replace(arm_state(i), stamp_ns=stamp)
        rec.put_sample(ARM_KEY, str(codec.encoding(m)), codec.encode(m), T0_NS + i * LOG_PERIOD_NS)
    rec.close()
    trace = Trace(str(path))
    spans = trace.spans()
    assert spans is not None and spans == scan_spans(trace)
    assert spans.publish == (0, 10_000_000 * (N_ARM // 2 - 1))


def test_a_file_whose_run_end_has_no_stamps_span_is_scanned(capsys, tmp_path):
    """A trace recorded before the recorder wrote the stamps' span (Dec. 2026) gives the same info."""
    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel(ARM_KEY, "json", 0)
        for i in range(N_ARM):
            w.add_message(cid, log_time=T0_NS + i * LOG_PERIOD_NS, data=codec.encode(arm_state(i)),
                          publish_time=arm_state(i).stamp_ns)
        w.add_metadata("run_end", {"messages": str(N_ARM)})
        w.finish()
    trace = Trace(str(path))
    assert not trace.truncated and trace.spans() is None
    code, out, _ = run(capsys, "info", path, "--json")
    info = json.loads(out)
    assert code == 0 and info["messages"] == N_ARM
    assert info["sim_time_span_s"] == pytest.approx((N_ARM - 1) * 2_000_000 / 1e9, abs=TIME_TOL_S)


def test_field_value_paths():
    msg = {"wrench": [1.0, 2.0, 3.0], "fingers": [{"force_n": 0.5}]}
    assert field_value(msg, "wrench.2") == 3.0
    assert field_value(msg, "fingers.0.force_n") == 0.5
    for bad, why in (("wrench.9", "not an index"), ("nope", "no field"), ("wrench.0.x", "goes into a float")):
        with pytest.raises(KeyError, match=why):
            field_value(msg, bad)


def test_trace_without_subcommand_prints_usage(capsys):
    code, out, _ = run(capsys)
    assert code == 2 and "info" in out and "plot" in out

