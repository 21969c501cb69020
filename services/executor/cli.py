"""``mp primitives`` (list the vocabulary from the bus) and ``mp run PRIMITIVE`` (run one, follow it).

``mp run explore --embodiment torso/right --param velocity_m_s=0.01 --param direction=[0,0,-1]``:
``NAME=VALUE`` values parse as JSON when they can (numbers, lists, true/false, null), else they
are strings.  It prints the feedback and the result; exit 0 when the event is ``success`` or
``contact`` (a found contact is explore's success), 1 for any other event or a refusal, 2 for a
usage error.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import threading
import time
import uuid

import zenoh

from common import codec, keys
from common.config import add_common_args, config_from_args
from common.messages import (
    ExecutionQuery,
    ExecutionStatus,
    PrimitiveFeedback,
    PrimitiveResult,
    RunReply,
    RunRequest,
    Vocabulary,
)
from common.service import Bus

#: Events after which ``mp run`` exits 0.
GOOD_EVENTS = ("success", "contact")


def side_of(embodiment: str) -> str:
    robot, _, side = embodiment.partition("/")
    valid = ("torso/right", "torso/left", "panda/arm")
    if embodiment not in valid:
        raise ValueError(f"--embodiment {embodiment!r}: not one of {', '.join(valid)}")
    return side


def parse_params(items: list[str]) -> dict:
    """``["a=1", "b=[0,0,1]", "c=hook"]`` -> ``{"a": 1, "b": [0, 0, 1], "c": "hook"}``."""
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise ValueError(f"--param {item!r}: expected NAME=VALUE")
        try:
            out[name] = json.loads(text)
        except ValueError:
            out[name] = text
    return out


# ------------------------------------------------------------------ mp primitives


def _sides(session: zenoh.Session, cell: str, attempts: int = 6) -> list[str]:
    """The sides with an executor; asked again a few times, since a fresh peer's routes take a moment."""
    found: set[str] = set()
    for _ in range(attempts):
        for reply in session.liveliness().get(keys.vocabulary_token(cell, "*"), timeout=2.0):
            if reply.ok is not None:
                found.add(keys.last_chunk(str(reply.ok.key_expr)))
        if found:
            break
        time.sleep(0.5)
    return sorted(found)


def fetch_vocabulary(bus: Bus, cell: str, side: str, timeout_s: float = 5.0) -> Vocabulary:
    return bus.query(keys.executor_vocabulary(cell, side), None, Vocabulary, timeout_s=timeout_s)


def _print_vocabulary(voc: Vocabulary) -> None:
    print(f"{voc.embodiment} ({voc.hand_kind} hand): modules {', '.join(voc.modules) or '-'}")
    for skipped in voc.skipped:
        print(f"  (skipped {skipped})")
    for entry in json.loads(voc.document_json):
        flag = " [perceptual]" if entry.get("perceptual") else ""
        print(f"  {entry['name']}{flag}  <- {entry['implementation']}")
        print(f"      events: {', '.join(entry['events'])}; requires: {', '.join(entry['requires']) or '-'}")
        for p in entry["params"]:
            rng = f" [{p['min']}, {p['max']}]" if p["min"] is not None or p["max"] is not None else ""
            unit = f" {p['unit']}" if p["unit"] else ""
            print(f"      {p['name']} = {json.dumps(p['default'])}{unit}{rng}")


def _primitives(args: argparse.Namespace) -> int:
    try:
        sides = [side_of(args.embodiment)] if args.embodiment else None
    except ValueError as e:
        print(f"mp primitives: {e}", file=sys.stderr)
        return 2
    with zenoh.open(config_from_args(args)) as session:
        bus = Bus(session)
        sides = sides or _sides(session, args.cell)
        if not sides:
            print(f"mp primitives: no executor in cell {args.cell}", file=sys.stderr)
            return 1
        vocs = []
        for side in sides:
            try:
                vocs.append(fetch_vocabulary(bus, args.cell, side))
            except (TimeoutError, RuntimeError, codec.CodecError) as e:
                print(f"mp primitives: {side}: {e}", file=sys.stderr)
                return 1
    if args.json:
        print(json.dumps([{**codec.to_dict(v), "document": json.loads(v.document_json)} for v in vocs]))
    else:
        for v in vocs:
            _print_vocabulary(v)
    return 0


# ------------------------------------------------------------------ mp run


def run_primitive(session: zenoh.Session, cell: str, side: str, primitive: str, params: dict,
                  wall_timeout_s: float, on_feedback=None, execution_id: str = "",
                  abort: threading.Event | None = None, on_accepted=None
                  ) -> tuple[RunReply, PrimitiveResult | None]:
    """Ask the executor to run a primitive and wait for its result.

    Args:
        abort: set it (from any thread) to stop waiting, e.g. when the executor is seen to die.
        on_accepted: called once the executor has taken the run, before waiting for its result (e.g. to
            let a clock held after a reset go on, so that the run starts at the held tick).

    Returns:
        The run reply, and the result (None when refused, aborted, or no result within ``wall_timeout_s``).
    """
    ex_id = execution_id or uuid.uuid4().hex[:12]

    def start(bus: Bus) -> tuple[RunReply, PrimitiveResult | None]:
        request = RunRequest(primitive=primitive, params_json=json.dumps(params), execution_id=ex_id)
        answer = bus.query(keys.executor_run(cell, side), request, RunReply, timeout_s=10.0)
        if answer.accepted and on_accepted is not None:
            on_accepted()
        return answer, None

    return _await_result(session, cell, side, ex_id, start, wall_timeout_s, on_feedback, abort)


def attach_execution(session: zenoh.Session, cell: str, side: str, execution_id: str, wall_timeout_s: float,
                     on_feedback=None, abort: threading.Event | None = None
                     ) -> tuple[RunReply, PrimitiveResult | None]:
    """Wait for the result of an execution started earlier (by this process before it restarted, say).

    Returns:
        As :func:`run_primitive`; the reply is refused, with the reason, when the executor does not know
        the execution (it restarted, or it was never sent).

    Raises:
        TimeoutError: no executor answered the ``execution`` query.
    """
    def status(bus: Bus) -> tuple[RunReply, PrimitiveResult | None]:
        st = bus.query(keys.executor_execution(cell, side), ExecutionQuery(execution_id=execution_id),
                       ExecutionStatus, timeout_s=10.0)
        if st.state == "unknown":
            return RunReply(accepted=False, execution_id=execution_id, stamp_ns=st.stamp_ns,
                            reason=f"{keys.service('executor', side)} has no record of execution "
                                   f"{execution_id}"), None
        return RunReply(accepted=True, execution_id=execution_id, stamp_ns=st.stamp_ns), st.result

    return _await_result(session, cell, side, execution_id, status, wall_timeout_s, on_feedback, abort)


def _await_result(session: zenoh.Session, cell: str, side: str, ex_id: str, begin, wall_timeout_s: float,
                  on_feedback, abort: threading.Event | None) -> tuple[RunReply, PrimitiveResult | None]:
    """Subscribe to the executor's results and feedback, ``begin(bus)``, then wait for ``ex_id``'s result.

    The subscriptions come first so that a result published right after ``begin`` is not missed.
    """
    bus = Bus(session)
    results: queue.Queue[PrimitiveResult] = queue.Queue()

    def on_result(msg: PrimitiveResult, _key: str) -> None:
        if msg.execution_id == ex_id:
            results.put(msg)

    def on_fb(msg: PrimitiveFeedback, _key: str) -> None:
        if msg.execution_id == ex_id and on_feedback is not None:
            on_feedback(msg)

    subs = [bus.subscribe(keys.executor_result(cell, side), PrimitiveResult, on_result),
            bus.subscribe(keys.executor_feedback(cell, side), PrimitiveFeedback, on_fb)]
    try:
        answer, known = begin(bus)
        if not answer.accepted or known is not None:
            return answer, known
        deadline = time.monotonic() + wall_timeout_s
        while abort is None or not abort.is_set():
            try:
                return answer, results.get(timeout=min(0.2, max(deadline - time.monotonic(), 0.0)))
            except queue.Empty:
                if time.monotonic() >= deadline:
                    break
        return answer, None
    finally:
        for s in subs:
            s.undeclare()


def _print_feedback(fb: PrimitiveFeedback) -> None:
    meas = ", ".join(f"{k}={v:.4g}" for k, v in fb.measurements.items())
    print(f"[{fb.stamp_ns / 1e9:9.3f} s] {fb.primitive} {fb.phase}: {meas}", flush=True)


def _run(args: argparse.Namespace) -> int:
    try:
        side = side_of(args.embodiment)
        params = parse_params(args.param)
    except ValueError as e:
        print(f"mp run: {e}", file=sys.stderr)
        return 2
    if args.timeout is not None:
        params["timeout_s"] = args.timeout
    t0 = time.monotonic()
    with zenoh.open(config_from_args(args)) as session:
        try:
            show = None if args.json else _print_feedback
            answer, result = run_primitive(session, args.cell, side, args.primitive, params,
                                           args.wall_timeout, on_feedback=show)
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            print(f"mp run: {e}", file=sys.stderr)
            return 1
    if not answer.accepted:
        print(f"mp run: refused: {answer.reason}", file=sys.stderr)
        return 1
    if result is None:
        print(f"mp run: no result within {args.wall_timeout} s (execution {answer.execution_id})",
              file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({**codec.to_dict(result), "outputs": json.loads(result.outputs_json)}))
    else:
        print(f"event: {result.event} ({result.message})")
        print(f"measurements: {json.dumps(result.measurements)}")
        print(f"outputs: {result.outputs_json}")
        print(f"{result.duration_s:.3f} s sim, {result.ticks} ticks, {time.monotonic() - t0:.1f} s wall")
    return 0 if result.event in GOOD_EVENTS else 1


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("primitives", help="list the primitives of the executors on the bus")
    p.add_argument("--embodiment", default="", help="torso/right | torso/left (default: every executor)")
    p.add_argument("--json", action="store_true", help="print the vocabularies as JSON")
    add_common_args(p)
    p.set_defaults(func=_primitives)

    r = sub.add_parser("run", help="run one primitive on an embodiment and follow it to its result")
    r.add_argument("primitive", help="abstract name, e.g. explore")
    r.add_argument("--embodiment", default="torso/right", help="torso/right | torso/left")
    r.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter; VALUE parses as JSON when it can, else it is a string")
    r.add_argument("--timeout", type=float, default=None, help="the primitive's timeout_s, sim seconds")
    r.add_argument("--wall-timeout", type=float, default=600.0, help="wall seconds to wait for the result")
    r.add_argument("--json", action="store_true", help="print only the result, as JSON")
    add_common_args(r)
    r.set_defaults(func=_run)
