"""The bus side of an executor: run / cancel / vocabulary queryables and the tick worker.

Protocol, like an action server:

* ``run`` (:class:`RunRequest` -> :class:`RunReply`): answered at once, with the execution id or a
  refusal naming the reason (unknown primitive and the valid names; the bad parameter and its
  value; the embodiment busy with another execution);
* ``feedback`` (:class:`PrimitiveFeedback`) every ``feedback_every`` ticks while it runs;
* ``result`` (:class:`PrimitiveResult`) once, when it ends;
* ``cancel`` (:class:`CancelRequest` -> :class:`CancelReply`): the running primitive is preempted at
  the next tick -- its ``terminate`` commands (zero twist) go out that very tick -- and ends with
  the event ``preempted``.

From the moment a run is taken until its primitive ends, the executor is a member of the arm's and the
hand's lockstep scopes:
per arm state of tick N it waits for the hand state of tick N, steps the primitive, sends its
commands stamped with N (``source`` = the member name) and acks both scopes with the number of
commands sent to each.  Between runs it is no member, so the cell ticks without it.

In a lockstep cell (``hold_s`` > 0) a tick whose primitive has work open off the tick (a perception
query, the transport's planner: the embodiment's port, ``services.executor.queries.OffTick``) is held,
its commands and acks not sent, until that work is done or ``hold_s`` wall seconds have passed.  The cell
waits meanwhile, so the work takes one tick of sim time whatever its wall time: a trial repeats tick for
tick.  ``hold_s`` stays under the drivers' waits for their commanders (5 s), so that a longer wait costs
a tick more instead of a timeout: a driver that gave up on the executor would take the held tick's
commands as late ones (a trajectory sent after it was then overridden by the held tick's twist).
Likewise it keeps the last tick of a primitive, its result published, for up to :data:`LINGER_S` until
the next run comes (the broker and the experiment send it on hearing the result): the next primitive
starts at the next tick, so a plan's nodes follow each other at the same ticks in every run.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import queue
import threading
import uuid
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

import zenoh

from common import codec, keys
from common.clock import LockstepMember
from common.messages import (
    ArmState,
    CancelReply,
    CancelRequest,
    ExecutionQuery,
    ExecutionStatus,
    HandCommand,
    HandState,
    JointTrajectoryCommand,
    JointVelocityCommand,
    PrimitiveFeedback,
    PrimitiveResult,
    RunReply,
    RunRequest,
    SimEvent,
    TareReply,
    TareRequest,
    TwistCommand,
)
from common.messages import Vocabulary as VocabularyMsg
from common.service import Bus, reply
from services.executor.primitive import BaseEvent, Commands, Outcome, ParamError, Primitive, Tick
from services.executor.vocabulary import Vocabulary

#: Wall seconds to wait for the hand state of a tick once its arm state is in (lockstep: both come).
HAND_WAIT_S = 0.5
#: results kept for ``execution`` queries (a restarted broker asks for the one it had started)
KEPT_RESULTS = 256
#: A hand whose newest state is more ticks behind than this is taken as absent: no waiting for it.
HAND_LAG_TICKS = 50
#: Wall seconds a lockstep executor holds a tick for work open off it (under the drivers' 5 s barriers; a
#: detection under load takes about 0.85 s, a plan up to its 2 s budget).
HOLD_S = 3.0
#: Wall seconds a lockstep executor keeps the tick of a result for the next run (a plan's next node, sent on
#: hearing the result): the next primitive then starts at the next tick, not when its request comes.
LINGER_S = 0.5


def _finite_floats(values: Mapping[str, Any]) -> dict[str, float]:
    """The finite numeric entries of a measurements mapping (the bus refuses NaN)."""
    out = {}
    for k, v in values.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            out[str(k)] = float(v)
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)


@dataclasses.dataclass
class Execution:
    """One primitive run: its id, the primitive, and its bookkeeping."""
    id: str
    primitive: Primitive
    first: Tick | None = None
    last: Tick | None = None
    cancel: bool = False
    ticks: int = 0


class ExecutorService:
    """Serves one embodiment's vocabulary on the bus.

    Args:
        session: open Zenoh session.
        cell: cell id.
        vocabulary: the embodiment's primitives.
        log: logger.
        feedback_every: ticks between two feedback messages.
        tare_timeout_s: wall seconds for a tare query.
        hold_s: wall seconds to hold a tick while the primitive's work off the tick is open (lockstep
            cells: :data:`HOLD_S`); 0: never hold (realtime, where the clock does not wait).
    """

    def __init__(self, session: zenoh.Session, cell: str, vocabulary: Vocabulary, log: logging.Logger,
                 feedback_every: int = 25, tare_timeout_s: float = 5.0, hold_s: float = 0.0):
        self.session, self.cell, self.voc, self.log = session, cell, vocabulary, log
        self.hold_s = hold_s
        self._work = vocabulary.embodiment.queries
        self.side = vocabulary.embodiment.side
        self.name = keys.service("executor", self.side)
        self.feedback_every = max(1, int(feedback_every))
        self.tare_timeout_s = tare_timeout_s
        self.bus = Bus(session)
        self._lock = threading.Lock()
        self._run_cv = threading.Condition(self._lock)  # notified when a run is queued
        self._current: Execution | None = None
        self._pending: Execution | None = None
        self._finished: OrderedDict[str, PrimitiveResult] = OrderedDict()
        self._arm_states: queue.Queue[ArmState] = queue.Queue()
        self._hand_cv = threading.Condition()
        self._hand: HandState | None = None
        self._last_stamp_ns = 0
        self._members: tuple[LockstepMember, LockstepMember] | None = None
        self._reset_stamp_ns = 0  # the sim stamp of the cell's last reset (Tick.reset_stamp_ns)
        c, s = cell, self.side
        kinds = {"twist": TwistCommand, "joint_velocity": JointVelocityCommand,
                 "trajectory": JointTrajectoryCommand}
        self._keys = {kind: keys.arm_cmd(c, s, kind) for kind in kinds}
        self._keys["hand"] = keys.hand_cmd(c, s)
        for key, cls in (*((self._keys[k], t) for k, t in kinds.items()), (self._keys["hand"], HandCommand),
                         (keys.executor_feedback(c, s), PrimitiveFeedback),
                         (keys.executor_result(c, s), PrimitiveResult)):
            self.bus.publisher(key, cls)
        self._subs = [
            self.bus.subscribe(keys.arm_state(c, s), ArmState, self._on_arm_state, self._bad_state),
            self.bus.subscribe(keys.hand_state(c, s), HandState, self._on_hand_state, self._bad_state),
            self.bus.subscribe(keys.sim_event(c), SimEvent, self._on_sim_event),
        ]
        self._queryables = [
            session.declare_queryable(keys.executor_run(c, s), self._on_run),
            session.declare_queryable(keys.executor_cancel(c, s), self._on_cancel),
            session.declare_queryable(keys.executor_vocabulary(c, s), self._on_vocabulary),
            session.declare_queryable(keys.executor_execution(c, s), self._on_execution),
        ]
        self._token = session.liveliness().declare_token(keys.vocabulary_token(c, s))

    # ------------------------------------------------------------ callbacks (Zenoh threads)

    def _bad_state(self, key: str, error: Exception) -> None:
        self.log.warning("ignored a state on %s: %s", key, error)

    def _on_arm_state(self, st: ArmState, _key: str) -> None:
        self._last_stamp_ns = st.stamp_ns
        self._arm_states.put(st)

    def _on_hand_state(self, st: HandState, _key: str) -> None:
        with self._hand_cv:
            if self._hand is None or st.tick >= self._hand.tick:
                self._hand = st
            self._hand_cv.notify_all()

    def _decode_query(self, query: zenoh.Query, cls: type):
        payload = query.payload
        if payload is None or not len(payload.to_bytes()):
            return cls()
        return codec.decode(payload, cls)

    def _on_run(self, query: zenoh.Query) -> None:
        try:
            request = self._decode_query(query, RunRequest)
        except (codec.CodecError, TypeError) as e:
            reply(query, RunReply(accepted=False, execution_id="", reason=f"malformed run request: {e}",
                                  stamp_ns=self._last_stamp_ns))
            return
        answer = self.submit(request)
        reply(query, answer)
        self.log.info("run %s: %s", request.primitive, "accepted as " + answer.execution_id if answer.accepted
                      else "refused: " + answer.reason)

    def submit(self, request: RunRequest) -> RunReply:
        """Validate and queue a run; the reply says why when it is refused."""
        def refuse(reason: str) -> RunReply:
            return RunReply(accepted=False, execution_id=request.execution_id, reason=reason,
                            stamp_ns=self._last_stamp_ns)

        try:
            values = json.loads(request.params_json or "{}")
        except ValueError as e:
            return refuse(f"params_json is not JSON: {e}")
        if not isinstance(values, dict):
            return refuse(f"params_json must be a JSON object, got {type(values).__name__}")
        try:
            prim = self.voc.registry.create(request.primitive, values, self.voc.embodiment)
        except KeyError as e:
            return refuse(str(e.args[0]) if e.args else str(e))
        except (ParamError, ValueError, TypeError) as e:
            return refuse(f"bad parameter: {e}")
        with self._lock:
            busy = self._current or self._pending
            if busy is not None:
                return refuse(f"embodiment {self.voc.embodiment.name} is busy running "
                              f"{busy.primitive.name} (execution {busy.id})")
            ex = Execution(id=request.execution_id or uuid.uuid4().hex[:12], primitive=prim)
            self._pending = ex
            # a member from now: the drivers learn of it before the next tick (a clock held after a reset
            # goes on once the run is taken), and the run's first tick is the one after this reply
            self._join()
            self._run_cv.notify_all()
        return RunReply(accepted=True, execution_id=ex.id, stamp_ns=self._last_stamp_ns)

    def _on_cancel(self, query: zenoh.Query) -> None:
        try:
            request = self._decode_query(query, CancelRequest)
        except codec.CodecError as e:
            reply(query, CancelReply(ok=False, execution_id="", message=f"malformed cancel request: {e}",
                                     stamp_ns=self._last_stamp_ns))
            return
        reply(query, self.cancel(request.execution_id))

    def cancel(self, execution_id: str = "") -> CancelReply:
        with self._lock:
            ex = self._current or self._pending
            if ex is None:
                return CancelReply(ok=False, execution_id=execution_id, message="nothing is running",
                                   stamp_ns=self._last_stamp_ns)
            if execution_id and execution_id != ex.id:
                return CancelReply(ok=False, execution_id=execution_id,
                                   message=f"execution {execution_id} is not running ({ex.id} is)",
                                   stamp_ns=self._last_stamp_ns)
            ex.cancel = True
        self.log.info("cancel %s (%s)", ex.id, ex.primitive.name)
        return CancelReply(ok=True, execution_id=ex.id, message=f"preempting {ex.primitive.name}",
                           stamp_ns=self._last_stamp_ns)

    def execution_status(self, execution_id: str) -> ExecutionStatus:
        """Pending, running, done (with the result), or unknown."""
        def status(state: str, primitive: str = "", result: PrimitiveResult | None = None) -> ExecutionStatus:
            return ExecutionStatus(execution_id=execution_id, state=state, primitive=primitive, result=result,
                                   stamp_ns=self._last_stamp_ns)

        with self._lock:  # a result first: it is kept before the execution stops being current
            result = self._finished.get(execution_id)
            if result is not None:
                return status("done", result.primitive, result)
            for state, ex in (("running", self._current), ("pending", self._pending)):
                if ex is not None and ex.id == execution_id:
                    return status(state, ex.primitive.name)
        return status("unknown")

    def _on_execution(self, query: zenoh.Query) -> None:
        try:
            request = self._decode_query(query, ExecutionQuery)
        except (codec.CodecError, TypeError) as e:
            reply(query, ExecutionStatus(execution_id="", state="unknown", primitive=f"malformed query: {e}"))
            return
        reply(query, self.execution_status(request.execution_id))

    def vocabulary_message(self) -> VocabularyMsg:
        emb = self.voc.embodiment
        return VocabularyMsg(embodiment=emb.name, hand_kind=emb.hand_kind, modules=self.voc.modules,
                             skipped=self.voc.skipped,
                             document_json=json.dumps(_jsonable(self.voc.document())))

    def _on_vocabulary(self, query: zenoh.Query) -> None:
        reply(query, self.vocabulary_message())

    # ------------------------------------------------------------ the tick worker

    def _next_arm_state(self, stop: threading.Event) -> ArmState | None:
        """The newest arm state (older ones are stale), or None on stop."""
        while not stop.is_set():
            try:
                st = self._arm_states.get(timeout=0.1)
            except queue.Empty:
                continue
            while True:
                try:
                    st = self._arm_states.get_nowait()
                except queue.Empty:
                    return st
        return None

    def _on_sim_event(self, event: SimEvent, _key: str) -> None:
        if event.kind == "reset":
            self._reset_stamp_ns = event.stamp_ns

    def _hand_for(self, tick: int) -> HandState | None:
        """The hand state of ``tick`` (waiting briefly for it), else the newest one."""
        with self._hand_cv:
            if self._hand is not None and self._hand.tick >= tick - HAND_LAG_TICKS:
                self._hand_cv.wait_for(lambda: self._hand.tick >= tick, HAND_WAIT_S)
            return self._hand

    def run(self, stop: threading.Event) -> None:
        while (st := self._next_arm_state(stop)) is not None:
            with self._lock:
                if self._current is None and self._pending is not None:  # a member since submit()
                    self._current, self._pending = self._pending, None
                ex = self._current
            if ex is None:
                continue
            try:
                self._tick(ex, Tick(tick=st.tick, stamp_ns=st.stamp_ns, arm=st, hand=self._hand_for(st.tick),
                                    reset_stamp_ns=self._reset_stamp_ns))
            except Exception as e:  # a primitive's bug ends that execution, never the service
                self.log.exception("execution %s failed at tick %d", ex.id, st.tick)
                try:
                    self._finish(ex, ex.last, Outcome(BaseEvent.FAILURE.value, f"internal error: {e!r}"),
                                 ack=False)
                except Exception:  # noqa: BLE001 -- e.g. the bus is closing: forget the execution
                    self.log.exception("could not end execution %s cleanly", ex.id)
                    with self._lock:
                        self._current = None
                        self._leave()
        with self._lock:
            ex = self._current
        if ex is not None:  # shutting down mid-run: leave the arm stopped
            self._finish(ex, ex.last, Outcome(BaseEvent.PREEMPTED.value, "executor stopped"), ack=False)

    def _join(self) -> None:
        if self._members is not None:  # still a member: the last primitive's tick was kept for this one
            return
        self._members = (LockstepMember(self.session, self.cell, keys.arm_scope(self.side), self.name),
                         LockstepMember(self.session, self.cell, keys.hand_scope(self.side), self.name))

    def _leave(self) -> None:
        if self._members is not None:
            for m in self._members:
                m.close()
            self._members = None

    def _tick(self, ex: Execution, tick: Tick) -> None:
        prim = ex.primitive
        if ex.first is None:
            ex.first = ex.last = tick
            self._send(tick, prim.initialise(tick))
            return
        ex.last = tick
        ex.ticks += 1
        elapsed_s = (tick.stamp_ns - ex.first.stamp_ns) * 1e-9
        if ex.cancel:
            outcome = Outcome(BaseEvent.PREEMPTED.value, "cancelled", measurements=dict(prim.measurements))
        elif elapsed_s >= prim.common.timeout_s:
            outcome = Outcome(BaseEvent.TIMEOUT.value, f"no outcome within {prim.common.timeout_s} s",
                              measurements=dict(prim.measurements))
        else:
            result = prim.update(tick)
            if not isinstance(result, Outcome):
                self._send(tick, result)
                if ex.ticks % self.feedback_every == 0:
                    self._feedback(ex, tick)
                return
            outcome = result
        self._finish(ex, tick, outcome)

    def _finish(self, ex: Execution, tick: Tick | None, outcome: Outcome, ack: bool = True) -> None:
        try:
            cmd = ex.primitive.terminate(tick, outcome)
        except Exception:  # noqa: BLE001 -- whatever the primitive does, the arm gets its zero twist
            self.log.exception("terminate of %s failed", ex.primitive.name)
            cmd = Commands(twist=(0.0,) * 6)
        if tick is None:
            self._result(ex, tick, outcome)
            return
        keep = ack and self.hold_s > 0
        sent = self._send(tick, cmd, ack=ack and not keep)
        self._result(ex, tick, outcome, leave=not keep)
        if keep:  # lockstep: the next run, if it comes at once, starts at the next tick
            with self._lock:
                self._run_cv.wait_for(lambda: self._pending is not None, LINGER_S)
            self._ack(tick, *sent)
            with self._lock:
                if self._current is None and self._pending is None:
                    self._leave()

    # ------------------------------------------------------------ output

    def _send(self, tick: Tick, cmd: Commands, ack: bool = True) -> tuple[int, int]:
        """Publish one tick's commands, then (``ack``) ack both scopes with how many went to each; those
        numbers (arm, hand)."""
        stamp, n, src = tick.stamp_ns, tick.tick, self.name
        arm_sent = hand_sent = 0
        if self.hold_s > 0 and self._work.busy():
            if not self._work.wait_idle(self.hold_s):
                self.log.info("tick %d: work off the tick still open after %.1f s; going on", n, self.hold_s)
        if cmd.tare:
            try:
                self.bus.query(keys.arm_tare(self.cell, self.side), TareRequest(), TareReply,
                               timeout_s=self.tare_timeout_s)
            except (TimeoutError, RuntimeError, codec.CodecError) as e:
                self.log.warning("tare failed: %s", e)
        if cmd.twist is not None:
            self.bus.put(self._keys["twist"], TwistCommand(stamp_ns=stamp, tick=n, twist=tuple(cmd.twist),
                                                           frame=cmd.twist_frame, source=src))
            arm_sent += 1
        if cmd.joint_velocity is not None:
            self.bus.put(self._keys["joint_velocity"], JointVelocityCommand(
                stamp_ns=stamp, tick=n, qd=tuple(cmd.joint_velocity), source=src))
            arm_sent += 1
        if cmd.trajectory is not None:
            self.bus.put(self._keys["trajectory"], JointTrajectoryCommand(
                stamp_ns=stamp, tick=n, waypoints=tuple(tuple(w) for w in cmd.trajectory),
                max_velocity=tuple(cmd.trajectory_max_velocity),
                max_acceleration=tuple(cmd.trajectory_max_acceleration), source=src))
            arm_sent += 1
        if cmd.hand is not None:
            self.bus.put(self._keys["hand"],
                         dataclasses.replace(cmd.hand, stamp_ns=stamp, tick=n, source=src))
            hand_sent += 1
        if ack:
            self._ack(tick, arm_sent, hand_sent)
        return arm_sent, hand_sent

    def _ack(self, tick: Tick, arm_sent: int, hand_sent: int) -> None:
        if self._members is not None:
            self._members[0].ack(tick.tick, tick.stamp_ns, sent=arm_sent)
            self._members[1].ack(tick.tick, tick.stamp_ns, sent=hand_sent)

    def _feedback(self, ex: Execution, tick: Tick) -> None:
        phase, measurements = ex.primitive.feedback()
        self.bus.put(keys.executor_feedback(self.cell, self.side), PrimitiveFeedback(
            stamp_ns=tick.stamp_ns, tick=tick.tick, execution_id=ex.id, primitive=ex.primitive.name,
            phase=str(phase), measurements=_finite_floats(measurements)))

    def _result(self, ex: Execution, tick: Tick | None, outcome: Outcome, leave: bool = True) -> None:
        first = ex.first
        duration = (tick.stamp_ns - first.stamp_ns) * 1e-9 if tick is not None and first is not None else 0.0
        msg = PrimitiveResult(
            stamp_ns=tick.stamp_ns if tick is not None else self._last_stamp_ns,
            tick=tick.tick if tick is not None else -1, execution_id=ex.id, primitive=ex.primitive.name,
            embodiment=self.voc.embodiment.name, event=str(outcome.event), message=outcome.message,
            measurements=_finite_floats(outcome.measurements),
            outputs_json=json.dumps(_jsonable(outcome.outputs)),
            duration_s=duration, ticks=ex.ticks)
        with self._lock:  # kept before it is published: whoever hears of it can ask for it
            self._finished[ex.id] = msg
            while len(self._finished) > KEPT_RESULTS:
                self._finished.popitem(last=False)
            # and the arm free before it is published: whoever hears of it may send the next primitive at
            # once (a grasp sent on a transport's result was refused as busy on a loaded machine, Dec. 2026)
            if self._current is ex:
                self._current = None
                if leave:
                    self._leave()
        self.bus.put(keys.executor_result(self.cell, self.side), msg)
        self.log.info("%s %s ended: %s (%s) after %.3f s", ex.primitive.name, ex.id, outcome.event,
                      outcome.message, duration)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        for q in self._queryables:
            q.undeclare()
        self._token.undeclare()
        self._leave()
        self.bus.close()
