"""``mp trace``: look into a recorded MCAP file -- ``info``, ``cat``, ``plot``, ``contacts``.

Decoding uses plain ``json`` and the ``mcap`` reader only, so that a trace stays
readable without this project's message classes.  Files cut short by ``kill -9`` are
read as a stream up to the last complete record (said so on stderr).

Examples::

    mp trace info runs/20250101T120000Z-cell0.mcap
    mp trace cat runs/x.mcap --topic 'mp/cell0/arm/*/state' --limit 5
    mp trace plot runs/x.mcap --topic mp/cell0/arm/right/state --field wrench.2,wrench.0 -o fz.png
    mp trace contacts runs/x.mcap --primitive grasp          # what each grasp touched first

``contacts`` alone builds the cell again in MuJoCo (:mod:`services.recorder.contacts`).
"""

from __future__ import annotations

import argparse
import base64
import json
import math
import sys
from collections import defaultdict

from services.recorder.reading import Record, Spans, Trace

NS_PER_S = 1e9
BRIEF_STRING_CHARS = 80  # --brief: longer strings (images) are shown as their length


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``trace`` and its subcommands on the ``mp`` command's subparsers."""
    p = subparsers.add_parser("trace", help="inspect a recorded MCAP trace (info, cat, plot, contacts)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="trace_command", metavar="SUBCOMMAND")

    def usage(_args) -> int:
        p.print_help()
        return 2

    p.set_defaults(func=usage)

    info = sub.add_parser("info", help="metadata, channels, counts, duration, rates")
    info.add_argument("file")
    info.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    info.set_defaults(func=cmd_info)

    cat = sub.add_parser("cat", help="one JSON object per message: topic, times, message")
    cat.add_argument("file")
    cat.add_argument("--topic", default=None, help="topic glob (fnmatch), e.g. 'mp/*/arm/*/state'")
    cat.add_argument("--limit", type=int, default=None, help="print at most N messages")
    cat.add_argument("--brief", action="store_true",
                     help=f"show strings longer than {BRIEF_STRING_CHARS} chars (images) as their length")
    cat.set_defaults(func=cmd_cat)

    plot = sub.add_parser("plot", help="plot numeric fields against publish time (s)")
    plot.add_argument("file")
    plot.add_argument("--topic", required=True, help="topic glob (fnmatch)")
    plot.add_argument("--field", required=True, help="comma-separated paths, e.g. wrench.2,q.0")
    plot.add_argument("-o", "--output", required=True, help="PNG file to write")
    plot.add_argument("--title", default=None)
    plot.set_defaults(func=cmd_plot)

    con = sub.add_parser("contacts", help="the hand's contacts at instants, the cell rebuilt in MuJoCo")
    con.add_argument("file")
    when = con.add_mutually_exclusive_group(required=True)
    when.add_argument("--at", type=float, action="append", metavar="S",
                      help="sim time (s, the messages' stamps); repeatable")
    when.add_argument("--primitive", metavar="NAME", help="each run of this primitive, at its first touch")
    con.add_argument("--side", default="right", help="the arm and hand (default right)")
    con.add_argument("--model", default="torso", help="the cell's model (the trace does not say; torso)")
    con.add_argument("--margin-mm", type=float, default=3.0, help="list geoms this near too (default 3)")
    con.add_argument("--json", action="store_true", help="one JSON object per instant")
    con.set_defaults(func=cmd_contacts)
    return p


# ---------------------------------------------------------------- helpers


def _open(path: str) -> Trace | None:
    try:
        return Trace(path)
    except (OSError, ValueError) as e:
        print(f"mp trace: cannot read {path}: {e}", file=sys.stderr)
        return None


def decode(record: Record) -> dict:
    """A record as a JSON-ready dict: topic, times (ns), schema and the message.

    A JSON channel's payload is parsed; a raw channel's payload is parsed when it is
    JSON and always also given as ``raw_base64``.
    """
    out = {"topic": record.channel.topic, "log_time": record.log_time, "publish_time": record.publish_time,
           "schema": record.channel.schema_name}
    try:
        out["message"] = json.loads(record.data)
    except (ValueError, UnicodeDecodeError) as e:
        out["message"] = None
        if record.channel.message_encoding == "json":
            out["error"] = f"payload is not JSON: {e}"
    if record.channel.message_encoding != "json":
        out["raw_base64"] = base64.b64encode(record.data).decode("ascii")
        out["zenoh_encoding"] = record.channel.metadata.get("zenoh_encoding", "")
    return out


def _brief(value):
    if isinstance(value, str) and len(value) > BRIEF_STRING_CHARS:
        return f"<{len(value)} chars>"
    if isinstance(value, list):
        return [_brief(v) for v in value]
    if isinstance(value, dict):
        return {k: _brief(v) for k, v in value.items()}
    return value


def field_value(message, path: str):
    """The value at a dotted path, e.g. ``wrench.2`` or ``fingers.0.force_n``.

    Raises:
        KeyError: a part of the path is missing (or indexes past a list's end).
    """
    value = message
    for part in path.split("."):
        if isinstance(value, list):
            try:
                value = value[int(part)]
            except (ValueError, IndexError) as e:
                raise KeyError(f"{path}: {part!r} is not an index of a {len(value)}-item list") from e
        elif isinstance(value, dict):
            if part not in value:
                raise KeyError(f"{path}: no field {part!r}")
            value = value[part]
        else:
            raise KeyError(f"{path}: {part!r} goes into a {type(value).__name__}")
    return value


# ---------------------------------------------------------------- info


def scan_spans(trace: Trace) -> Spans:
    """:class:`Spans` by reading every message (a truncated file, or one without an index)."""
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    counts: dict[int, int] = defaultdict(int)
    pub_first = pub_last = None
    for rec in trace.messages():
        cid = rec.channel.id
        counts[cid] += 1
        first[cid] = min(first.get(cid, rec.log_time), rec.log_time)
        last[cid] = max(last.get(cid, rec.log_time), rec.log_time)
        if rec.publish_time != rec.log_time:  # a sim-time stamp, not the wall-time fallback
            pub_first = rec.publish_time if pub_first is None else min(pub_first, rec.publish_time)
            pub_last = rec.publish_time if pub_last is None else max(pub_last, rec.publish_time)
    return Spans({cid: (n, first[cid], last[cid]) for cid, n in counts.items()},
                 None if pub_first is None else (pub_first, pub_last))


def summarize(trace: Trace) -> dict:
    """Metadata, channels (schema, count, rate) and duration of a trace: from its summary and index when
    it has them (:meth:`Trace.spans`), else by reading every message."""
    spans = trace.spans() or scan_spans(trace)
    start = min((t for _, t, _ in spans.channels.values()), default=0)
    end = max((t for _, _, t in spans.channels.values()), default=0)
    channels = []
    for cid, ch in sorted(trace.channels().items()):
        n, first, last = spans.channels.get(cid, (0, 0, 0))
        span_s = (last - first) / NS_PER_S
        channels.append({"id": cid, "topic": ch.topic, "schema": ch.schema_name or "(raw)",
                         "message_encoding": ch.message_encoding, "count": n,
                         "rate_hz": (n - 1) / span_s if n > 1 and span_s > 0 else None})
    return {"file": trace.path, "truncated": trace.truncated, "note": trace.stop_reason,
            "metadata": {name: data for name, data in trace.metadata()},
            "messages": sum(n for n, _, _ in spans.channels.values()), "start_log_time": start,
            "end_log_time": end, "duration_s": (end - start) / NS_PER_S,
            "sim_time_span_s": (spans.publish[1] - spans.publish[0]) / NS_PER_S if spans.publish else None,
            "channels": channels}


def _print_info(s: dict) -> None:
    state = f"TRUNCATED ({s['note']})" if s["truncated"] else "finished"
    print(f"file:      {s['file']}  [{state}]")
    for name, data in s["metadata"].items():
        print(f"metadata:  {name}: " + ", ".join(f"{k}={v}" for k, v in data.items()))
    print(f"messages:  {s['messages']}")
    sim = f"{s['sim_time_span_s']:.3f} s" if s["sim_time_span_s"] is not None else "-"
    print(f"duration:  {s['duration_s']:.3f} s of wall (log) time, {sim} of sim (publish) time")
    print(f"channels:  {len(s['channels'])}")
    width = max((len(c["topic"]) for c in s["channels"]), default=5)
    print(f"  {'topic':<{width}}  {'schema':<26} {'count':>8} {'rate Hz':>9}")
    for c in s["channels"]:
        rate = f"{c['rate_hz']:9.2f}" if c["rate_hz"] is not None else f"{'-':>9}"
        print(f"  {c['topic']:<{width}}  {c['schema']:<26} {c['count']:>8} {rate}")


def cmd_info(args) -> int:
    trace = _open(args.file)
    if trace is None:
        return 2
    s = summarize(trace)
    if args.json:
        print(json.dumps(s))
    else:
        _print_info(s)
    return 0


# ---------------------------------------------------------------- cat


def cmd_cat(args) -> int:
    trace = _open(args.file)
    if trace is None:
        return 2
    if args.limit is not None and args.limit < 0:
        print(f"mp trace cat: --limit {args.limit} is negative", file=sys.stderr)
        return 2
    n = 0
    try:
        for rec in trace.messages(args.topic):
            if args.limit is not None and n >= args.limit:
                break
            obj = decode(rec)
            print(json.dumps(_brief(obj) if args.brief else obj))
            n += 1
    except BrokenPipeError:  # `mp trace cat ... | head`
        sys.stderr.close()
        return 0
    if n == 0:
        print(f"mp trace cat: no message on topic {args.topic or '*'}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------- plot


def collect_series(trace: Trace, topic_glob: str, paths: list[str]) -> tuple[dict, list[str]]:
    """(topic, path) -> (times s, values) of the numeric values found, and problems met.

    A message without the field, or with a non-numeric value there, adds no point;
    each kind of problem is reported once.
    """
    series: dict[tuple[str, str], tuple[list[float], list[float]]] = {}
    problems: dict[str, None] = {}
    for rec in trace.messages(topic_glob):
        try:
            msg = json.loads(rec.data)
        except (ValueError, UnicodeDecodeError):
            problems[f"{rec.channel.topic}: payload is not JSON"] = None
            continue
        for path in paths:
            try:
                value = field_value(msg, path)
            except KeyError as e:
                problems[f"{rec.channel.topic}: {e.args[0]}"] = None
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                problems[f"{rec.channel.topic}: {path} is a {type(value).__name__}, not a number"] = None
                continue
            xs, ys = series.setdefault((rec.channel.topic, path), ([], []))
            xs.append(rec.publish_time / NS_PER_S)
            ys.append(float(value))
    return series, list(problems)


def cmd_plot(args) -> int:
    trace = _open(args.file)
    if trace is None:
        return 2
    paths = [p.strip() for p in args.field.split(",") if p.strip()]
    if not paths:
        print("mp trace plot: --field names no path", file=sys.stderr)
        return 2
    series, problems = collect_series(trace, args.topic, paths)
    for text in problems:
        print(f"mp trace plot: {text}", file=sys.stderr)
    if not series:
        print(f"mp trace plot: no numeric {', '.join(paths)} on topic {args.topic}", file=sys.stderr)
        return 1
    import matplotlib

    matplotlib.use("Agg")  # files only, never a window
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 5))
    for (topic, path), (xs, ys) in sorted(series.items()):
        order = sorted(range(len(xs)), key=xs.__getitem__)  # truncated files come in file order
        ax.plot([xs[i] for i in order], [ys[i] for i in order], label=f"{topic} {path}", linewidth=1)
    ax.set_xlabel("publish time [s]")
    ax.set_ylabel(", ".join(paths))
    ax.set_title(args.title or args.file)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(args.output, dpi=100)
    plt.close(fig)
    points = sum(len(xs) for xs, _ in series.values())
    print(f"wrote {args.output}: {len(series)} series, {points} points")
    return 0


# ---------------------------------------------------------------- contacts


def cmd_contacts(args) -> int:
    from services.recorder import contacts  # MuJoCo and the models: only this subcommand needs them

    if not (math.isfinite(args.margin_mm) and args.margin_mm >= 0):
        print(f"mp trace contacts: --margin-mm {args.margin_mm}: not a distance >= 0", file=sys.stderr)
        return 2
    if args.at and not all(math.isfinite(t) for t in args.at):
        print(f"mp trace contacts: --at {args.at}: not a time in seconds", file=sys.stderr)
        return 2
    trace = _open(args.file)
    if trace is None:
        return 2
    try:
        rebuild = contacts.Rebuild(trace, side=args.side, model=args.model, margin_m=args.margin_mm / 1000)
    except (OSError, ValueError) as e:  # no run metadata or states of that side; no such cell model
        print(f"mp trace contacts: {e}", file=sys.stderr)
        return 2
    if args.at:
        instants = [(None, rebuild.at(int(round(t * NS_PER_S)))) for t in args.at]
    else:
        instants = rebuild.first_touches(args.primitive)
        if not instants:
            print(f"mp trace contacts: no {args.primitive!r} result in {args.file}", file=sys.stderr)
            return 1
    for k, (res, snap) in enumerate(instants):
        if args.json:
            extra = {} if res is None else {"primitive": res["primitive"], "event": res["event"],
                                            "message": res["message"], "run": k}
            print(json.dumps({**contacts.snapshot_json(snap), **extra}))
            continue
        head = f"t={snap.stamp_ns / NS_PER_S:.3f} s"
        if res is not None:
            head += f"  {res['primitive']} #{k} ({res['event']}: {res['message'][:70]})"
        print("\n".join([head, *contacts.format_snapshot(snap)]))
    return 0
