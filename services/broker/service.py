"""The plan broker: takes plans over the bus, validates them, walks each on its embodiment's executor.

Queries (``common.keys``): ``broker/submit`` (PlanSubmit -> PlanSubmitReply: a plan id, or every
validation error), ``broker/status`` (one plan or all, with their history), ``broker/cancel``. Queries
are answered from the broker's own worker thread, not Zenoh's callback threads: a submit asks the
executor for its vocabulary (a nested query) before it answers.  Each accepted plan is walked in a
thread of its own (``services.broker.runner.PlanRun`` through ``BusExecutor``); after every node the
walk's state is written to the store (``services.broker.store``), so a restarted broker loses no plan.
One plan at a time per embodiment: a second is refused while the first runs.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import queue
import threading
import time
import uuid
from typing import Any

import zenoh

from common import codec, keys, tasks
from common.messages import (
    CancelReply,
    CancelRequest,
    PlanCancelReply,
    PlanEventMsg,
    PlanQuery,
    PlanStatusReply,
    PlanSubmit,
    PlanSubmitReply,
)
from common.service import Bus, reply, reply_error
from services.broker.bus_executor import BusExecutor
from services.broker.runner import PlanError, PlanEvent, PlanRun
from services.broker.store import PlanStore
from services.executor.cli import fetch_vocabulary, side_of


def wall_ns() -> int:
    return time.time_ns()


@dataclasses.dataclass
class Running:
    plan_id: str
    embodiment: str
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
    ):
        self.session, self.cell, self.store, self.library, self.log = session, cell, store, library, log
        self.bus = Bus(session)
        self.wall_timeout_s = wall_timeout_s
        self.running: dict[str, Running] = {}
        self.lock = threading.Lock()
        self.requests: queue.Queue = queue.Queue()
        for pid in store.interrupt_running(wall_ns()):
            log.warning("plan %s was running when the broker stopped: marked interrupted", pid)
        self.decls = [
            session.declare_queryable(keys.broker_submit(cell), lambda q: self.requests.put(("submit", q))),
            session.declare_queryable(keys.broker_status(cell), lambda q: self.requests.put(("status", q))),
            session.declare_queryable(keys.broker_cancel(cell), lambda q: self.requests.put(("cancel", q))),
        ]
        self.events = session.declare_publisher(keys.broker_event(cell))

    def close(self) -> None:
        for d in self.decls:
            d.undeclare()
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
        while not stop.is_set():
            try:
                kind, query = self.requests.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self._answer(kind, query, *handlers[kind])
            finally:
                query.drop()  # a query answered outside its callback ends only when dropped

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
            side = side_of(req.embodiment)
            doc = json.loads(req.task_json)
            inputs = json.loads(req.inputs_json or "{}")
            task = tasks.task_from_doc(
                doc, f"<plan {doc.get('task', '?') if isinstance(doc, dict) else '?'}>"
            )
        except (ValueError, tasks.TaskError) as e:
            return refuse(str(e))
        if not isinstance(inputs, dict):
            return refuse(f"inputs_json: expected a JSON object, got {type(inputs).__name__}")
        with self.lock:
            busy = [r.plan_id for r in self.running.values() if r.embodiment == req.embodiment]
        if busy:
            return refuse(f"{req.embodiment} is busy: plan {busy[0]} runs on it")
        try:
            voc = fetch_vocabulary(self.bus, self.cell, side)
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            return refuse(f"no executor for {req.embodiment}: {e}")
        issues = tasks.validate(task, self.library, [json.loads(voc.document_json)], inputs)
        if issues:
            return refuse(*(str(i) for i in issues))
        plan_id = uuid.uuid4().hex[:12]
        self.store.add(plan_id, task.name, doc, req.embodiment, inputs, wall_ns())
        cancelled = threading.Event()
        thread = threading.Thread(
            target=self._walk,
            args=(plan_id, task, inputs, req.embodiment, cancelled),
            name=f"plan-{plan_id}",
            daemon=True,
        )
        with self.lock:
            self.running[plan_id] = Running(plan_id, req.embodiment, thread, cancelled)
        thread.start()
        self.log.info("plan %s (%s) accepted on %s", plan_id, task.name, req.embodiment)
        return PlanSubmitReply(accepted=True, plan_id=plan_id)

    # -------------------------------------------------------------- walking

    def _publish(self, plan_id: str, e: PlanEvent) -> None:
        stamp = wall_ns()
        path = "/".join(e.path)
        self.store.add_event(plan_id, stamp, e.kind, path, e.name, e.detail)
        msg = PlanEventMsg(
            stamp_ns=stamp, plan_id=plan_id, kind=e.kind, path=path, name=e.name, detail=e.detail
        )
        self.events.put(codec.encode(msg), encoding=codec.encoding(PlanEventMsg))

    def _walk(
        self, plan_id: str, task: tasks.Task, inputs: dict, embodiment: str, cancelled: threading.Event
    ) -> None:
        walk = PlanRun(task, self.library, inputs, on_event=lambda e: self._publish(plan_id, e))
        executor = BusExecutor(self.session, self.cell, embodiment, self.wall_timeout_s)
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
        try:  # preempt the primitive under way: the arm stops, the walk ends 'preempted'
            self.bus.query(
                keys.executor_cancel(self.cell, side_of(run.embodiment)),
                CancelRequest(),
                CancelReply,
                timeout_s=5.0,
            )
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            return PlanCancelReply(ok=True, reason=f"cancelled; the executor did not answer: {e}")
        return PlanCancelReply(ok=True)
