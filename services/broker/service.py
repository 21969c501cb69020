"""The plan broker: takes plans over the bus, validates them, walks each on its embodiment's executor.

Queries (``common.keys``): ``broker/submit`` (PlanSubmit -> PlanSubmitReply: a plan id, or every
validation error), ``broker/status`` (one plan or all, with their history), ``broker/cancel``. Queries
are answered from the broker's own worker thread, not Zenoh's callback threads: a submit asks the
executor for its vocabulary (a nested query) before it answers.  Each accepted plan is walked in a
thread of its own (``services.broker.runner.PlanRun`` through ``BusExecutor``); after every node the
walk's state is written to the store (``services.broker.store``), so a restarted broker loses no plan.
One plan at a time per embodiment: a second is refused while the first runs.  A plan binds each of
its task's roles to an embodiment (``torso/right``, or ``holder=torso/left,turner=torso/right``:
``common.tasks.parse_bindings``); each node runs on the executor of its role's embodiment.

Restart: every plan the store still has ``running`` is taken up again.  Its state says where the walk
stood and, if a primitive was under way, that execution's id (saved before the ``run`` was sent).  The
broker asks the executor about it (``execution`` query): still running or pending, the walk waits for
its result; done, it takes the result as if it had seen it; with no execution under way (the broker died
between two nodes) the walk goes on from its node.  A plan is marked ``interrupted``, with the reason,
when the executor does not know the execution (it restarted too: the primitive may have half run, so it
is not run again), or no executor of its embodiment answers within ``resume_wait_s``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import queue
import threading
import time
import uuid
from typing import Any

import zenoh

from common import codec, keys, tasks
from common.clock import ClockWatch
from common.messages import (
    CancelReply,
    CancelRequest,
    ExecutionQuery,
    ExecutionStatus,
    PlanCancelReply,
    PlanEventMsg,
    PlanQuery,
    PlanStatusReply,
    PlanSubmit,
    PlanSubmitReply,
)
from common.service import Bus, reply, reply_error, serve_queued
from services.broker.bus_executor import BusExecutor, RoleExecutor
from services.broker.runner import PlanError, PlanEvent, PlanRun
from services.broker.store import PlanStore
from services.executor.cli import fetch_vocabulary, side_of


def wall_ns() -> int:
    return time.time_ns()


def _with_reasons(issue: str, skipped: dict[str, tuple[str, ...]]) -> str:
    """``issue`` with the executors' own word on each primitive it names that they left out of their
    vocabulary (``Vocabulary.skipped``: ``"unscrew: needs a hand kind in [...]"``)."""
    why = [
        f"{emb}: {entry}"
        for emb, entries in skipped.items()
        for entry in entries
        if ":" in entry and f"'{entry.split(':', 1)[0]}'" in issue and "no primitive for" not in entry
    ]
    return issue + "".join(f" [{w}]" for w in why)


@dataclasses.dataclass
class Running:
    plan_id: str
    embodiments: tuple[str, ...]
    thread: threading.Thread
    cancelled: threading.Event


class Broker:
    """Serves the broker's queries on ``session`` for ``cell``; plans persist in ``store``."""

    def __init__(
        self,
        session: zenoh.Session,
        cell: str,
        store: PlanStore,
        library: tasks.Library,
        log: logging.Logger,
        wall_timeout_s: float = 600.0,
        resume_wait_s: float = 15.0,
    ):
        self.session, self.cell, self.store, self.library, self.log = session, cell, store, library, log
        self.bus = Bus(session)
        self.wall_timeout_s = wall_timeout_s
        self.running: dict[str, Running] = {}
        self.lock = threading.Lock()
        self.requests: queue.Queue = queue.Queue()
        self.resume_wait_s = resume_wait_s
        self.decls = [
            session.declare_queryable(keys.broker_submit(cell), lambda q: self.requests.put(("submit", q))),
            session.declare_queryable(keys.broker_status(cell), lambda q: self.requests.put(("status", q))),
            session.declare_queryable(keys.broker_cancel(cell), lambda q: self.requests.put(("cancel", q))),
        ]
        self.events = session.declare_publisher(keys.broker_event(cell))
        self.clock = ClockWatch(session, cell)  # the events' stamps
        for rec in store.running():  # after the publisher: a resumed plan publishes at once
            self._take_up(rec)

    def close(self) -> None:
        for d in self.decls:
            d.undeclare()
        self.clock.close()
        with self.lock:
            runs = list(self.running.values())
        for r in runs:
            r.cancelled.set()

    # -------------------------------------------------------------- the query loop

    def serve(self, stop: threading.Event) -> None:
        """Answer queued queries until ``stop``."""
        handlers = {
            "submit": (PlanSubmit, self.submit),
            "status": (PlanQuery, self.status),
            "cancel": (PlanQuery, self.cancel),
        }
        serve_queued(self.requests, stop, lambda kind, query: self._answer(kind, query, *handlers[kind]))

    def _answer(self, kind: str, query: zenoh.Query, cls: type, handler) -> None:
        try:
            payload = query.payload
            msg = codec.decode(payload, cls) if payload is not None else cls()
        except (codec.CodecError, TypeError) as e:
            reply_error(query, f"{kind}: malformed {cls.__name__}: {e}")
            return
        try:
            reply(query, handler(msg))
        except Exception as e:  # noqa: BLE001 -- one bad request must not stop the broker
            self.log.exception("%s failed", kind)
            reply_error(query, f"{kind}: {type(e).__name__}: {e}")

    # -------------------------------------------------------------- submit

    def submit(self, req: PlanSubmit) -> PlanSubmitReply:
        def refuse(*errors: str) -> PlanSubmitReply:
            return PlanSubmitReply(accepted=False, plan_id="", errors=tuple(errors))

        try:
            bindings = tasks.parse_bindings(req.embodiment)
            for emb in bindings.values():
                side_of(emb)
            doc = json.loads(req.task_json)
            inputs = json.loads(req.inputs_json or "{}")
            task = tasks.task_from_doc(
                doc, f"<plan {doc.get('task', '?') if isinstance(doc, dict) else '?'}>"
            )
        except (ValueError, tasks.TaskError) as e:
            return refuse(str(e))
        if not isinstance(inputs, dict):
            return refuse(f"inputs_json: expected a JSON object, got {type(inputs).__name__}")
        wanted = set(bindings.values())
        with self.lock:
            busy = [(e, r.plan_id) for r in self.running.values() for e in r.embodiments if e in wanted]
        if busy:
            return refuse(*(f"{e} is busy: plan {pid} runs on it" for e, pid in busy))
        vocabularies, skipped = {}, {}
        for emb in sorted(wanted):
            try:
                voc = fetch_vocabulary(self.bus, self.cell, side_of(emb))
            except (TimeoutError, RuntimeError, codec.CodecError) as e:
                return refuse(f"no executor for {emb}: {e}")
            vocabularies[emb] = json.loads(voc.document_json)
            skipped[emb] = voc.skipped
        issues = tasks.validate(task, self.library, list(vocabularies.values()), inputs)
        issues += tasks.check_bindings(task, self.library, bindings, vocabularies)
        if issues:
            return refuse(*(_with_reasons(str(i), skipped) for i in issues))
        plan_id = uuid.uuid4().hex[:12]
        self.store.add(plan_id, task.name, doc, req.embodiment, inputs, wall_ns())
        self._start(plan_id, bindings, self._walk, (task, inputs, bindings))
        self.log.info("plan %s (%s) accepted on %s", plan_id, task.name, req.embodiment)
        return PlanSubmitReply(accepted=True, plan_id=plan_id)

    # -------------------------------------------------------------- walking

    def _publish(self, plan_id: str, e: PlanEvent) -> None:
        wall = wall_ns()
        sim = self.clock.stamp_ns()
        path = "/".join(e.path)
        self.store.add_event(plan_id, wall, e.kind, path, e.name, e.detail)
        # stamped with the cell's clock, like every other message of the trace (the wall clock without one)
        msg = PlanEventMsg(
            stamp_ns=wall if sim is None else sim, plan_id=plan_id, kind=e.kind, path=path, name=e.name,
            detail=e.detail, wall_ns=wall,
        )
        self.events.put(codec.encode(msg), encoding=codec.encoding(PlanEventMsg))

    def _start(self, plan_id: str, bindings: dict[str, str], target, args: tuple) -> None:
        cancelled = threading.Event()
        thread = threading.Thread(
            target=target, args=(plan_id, *args, cancelled), name=f"plan-{plan_id}", daemon=True
        )
        with self.lock:
            self.running[plan_id] = Running(plan_id, tuple(sorted(set(bindings.values()))), thread, cancelled)
        thread.start()

    def _take_up(self, rec) -> None:
        """A plan the broker died under: resume it in its own thread, or mark it interrupted."""
        try:
            task = tasks.task_from_doc(rec.task_doc, f"<plan {rec.task}>")
        except tasks.TaskError as e:
            self.store.interrupt(rec.id, f"its task no longer loads: {e}", wall_ns())
            return
        try:
            bindings = tasks.parse_bindings(rec.embodiment)
        except ValueError as e:
            self.store.interrupt(rec.id, f"its embodiment binding no longer parses: {e}", wall_ns())
            return
        self._start(rec.id, bindings, self._resume, (task, rec.inputs, bindings, rec.state))

    def _pending_status(self, embodiment: str, execution_id: str) -> ExecutionStatus | str:
        """The executor's word on an execution, or why there is none (no executor within the wait)."""
        side = side_of(embodiment)
        deadline = time.monotonic() + self.resume_wait_s
        while True:
            try:
                return self.bus.query(
                    keys.executor_execution(self.cell, side),
                    ExecutionQuery(execution_id=execution_id),
                    ExecutionStatus,
                    timeout_s=2.0,
                )
            except (TimeoutError, RuntimeError, codec.CodecError) as e:
                if time.monotonic() >= deadline:
                    return f"no executor of {embodiment} answered within {self.resume_wait_s} s ({e})"
                time.sleep(0.5)

    def _why_not_resume(self, embodiment: str, pending: str) -> str:
        """'' if the plan can go on (nothing under way, or the executor knows the execution), else why not."""
        if not pending:
            return ""
        st = self._pending_status(embodiment, pending)
        if isinstance(st, str):
            return st
        if st.state == "unknown":
            return (
                f"{keys.service('executor', side_of(embodiment))} has no record of execution {pending} "
                "(it restarted?): "
                "the primitive may have half run, so it is not run again"
            )
        self.log.info("plan: execution %s is %s", pending, st.state)
        return ""

    def _resume(
        self,
        plan_id: str,
        task: tasks.Task,
        inputs: dict,
        bindings: dict[str, str],
        state: dict,
        cancelled: threading.Event,
    ) -> None:
        pending = (state.get("pending") or {}).get("execution_id", "")
        role = (state.get("pending") or {}).get("role", tasks.DEFAULT_ROLE)
        try:
            if pending and role not in bindings:
                raise ValueError(f"the execution under way ran on role {role!r}, which is not bound")
            why = self._why_not_resume(bindings.get(role, ""), pending)
        except Exception as e:  # noqa: BLE001 -- the plan ends with the reason; the broker goes on
            self.log.exception("plan %s: resuming", plan_id)
            why = f"{type(e).__name__}: {e}"
        if why:
            message = self.store.interrupt(plan_id, why, wall_ns())
            self._publish(plan_id, PlanEvent("outcome", (), "interrupted", message))
            with self.lock:
                self.running.pop(plan_id, None)
            self.log.warning("plan %s interrupted: %s", plan_id, why)
            return
        detail = "after a broker restart" + (f", waiting for execution {pending}" if pending else "")
        self.log.info("plan %s resumed %s", plan_id, detail)
        self._publish(plan_id, PlanEvent("resumed", (), "resumed", detail))
        frames = state.get("frames")
        self._walk(
            plan_id,
            task,
            inputs,
            bindings,
            cancelled,
            state=state if frames else None,
            resume=(role, pending),
        )

    def _walk(
        self,
        plan_id: str,
        task: tasks.Task,
        inputs: dict,
        bindings: dict[str, str],
        cancelled: threading.Event,
        state: dict | None = None,
        resume: tuple[str, str] = ("", ""),
    ) -> None:
        walk = PlanRun(task, self.library, inputs, on_event=lambda e: self._publish(plan_id, e), state=state)

        def started(
            role: str, execution_id: str
        ) -> None:  # saved before the run is sent: a restart asks for it
            pending = {"execution_id": execution_id, "role": role}
            self.store.save_state(plan_id, {**walk.state(), "pending": pending}, wall_ns())

        executor = RoleExecutor(
            {
                role: BusExecutor(
                    self.session,
                    self.cell,
                    emb,
                    self.wall_timeout_s,
                    on_start=functools.partial(started, role),
                    resume=resume[1] if role == resume[0] else "",
                )
                for role, emb in bindings.items()
            }
        )
        status = "done"
        try:
            while not walk.done:
                if cancelled.is_set():
                    walk.outcome, walk.message = "preempted", "cancelled before its next node"
                    break
                walk.step(executor)
                self.store.save_state(plan_id, walk.state(), wall_ns())
        except PlanError as e:
            status, walk.outcome, walk.message = "failed", "failure", str(e)
        except Exception as e:  # noqa: BLE001 -- the plan ends with the reason; the broker goes on
            self.log.exception("plan %s", plan_id)
            status, walk.outcome, walk.message = "failed", "failure", f"{type(e).__name__}: {e}"
        finally:
            self.store.finish(plan_id, status, walk.outcome or "", walk.message, wall_ns())
            self._publish(plan_id, PlanEvent("outcome", (), walk.outcome or "", walk.message))
            with self.lock:
                self.running.pop(plan_id, None)
            self.log.info("plan %s ended %s: %s", plan_id, walk.outcome, walk.message)

    # -------------------------------------------------------------- status and cancel

    def _describe(self, rec) -> dict[str, Any]:
        frames = rec.state.get("frames") or []
        return {
            "id": rec.id,
            "task": rec.task,
            "embodiment": rec.embodiment,
            "status": rec.status,
            "outcome": rec.outcome,
            "message": rec.message,
            "inputs": rec.inputs,
            "at": "/".join(f"{f['task']}/{f['node']}" for f in frames),
            "created_ns": rec.created_ns,
            "updated_ns": rec.updated_ns,
            "events": self.store.events(rec.id),
        }

    def status(self, req: PlanQuery) -> PlanStatusReply:
        if req.plan_id:
            rec = self.store.get(req.plan_id)
            if rec is None:
                return PlanStatusReply(plans_json="[]", error=f"no plan {req.plan_id!r}")
            return PlanStatusReply(plans_json=json.dumps([self._describe(rec)]))
        return PlanStatusReply(plans_json=json.dumps([self._describe(r) for r in self.store.plans()]))

    def cancel(self, req: PlanQuery) -> PlanCancelReply:
        with self.lock:
            run = self.running.get(req.plan_id)
        if run is None:
            rec = self.store.get(req.plan_id)
            why = (
                f"no plan {req.plan_id!r}"
                if rec is None
                else f"plan {req.plan_id} is not running ({rec.status})"
            )
            return PlanCancelReply(ok=False, reason=why)
        run.cancelled.set()
        silent = []
        for (
            emb
        ) in run.embodiments:  # preempt the primitive under way: the arm stops, the walk ends 'preempted'
            try:
                self.bus.query(
                    keys.executor_cancel(self.cell, side_of(emb)), CancelRequest(), CancelReply, timeout_s=5.0
                )
            except (TimeoutError, RuntimeError, codec.CodecError) as e:
                silent.append(f"{emb}: {e}")
        if silent:
            return PlanCancelReply(
                ok=True, reason=f"cancelled; executor(s) did not answer: {'; '.join(silent)}"
            )
        return PlanCancelReply(ok=True)
