"""The broker's persistence: every submitted plan, its walk state and its history, in SQLite.

One row per plan (``plans``) and one per plan event (``events``); every change is its own
transaction, so a broker killed at any moment (``kill -9``) leaves each plan as it was after its last
completed step, never half-written.  A plan's ``state`` carries, while a primitive runs, the id of
its execution (``pending``), written before the primitive is sent: a restarted broker finds each
plan still ``running`` (:meth:`PlanStore.running`) and either resumes it (the executor still knows
that execution, or none had been sent) or marks it ``interrupted`` with the reason
(:meth:`PlanStore.interrupt`).

Statuses: ``running`` -> ``done`` (with its outcome) | ``interrupted`` | ``failed`` (a plan error).
"""

from __future__ import annotations

import dataclasses
import json
import sqlite3
import threading
from pathlib import Path
from typing import Any

SCHEMA = """
CREATE TABLE IF NOT EXISTS plans (
    id TEXT PRIMARY KEY,
    task TEXT NOT NULL,
    task_doc TEXT NOT NULL,          -- the task as submitted (JSON): a later edit of its file changes nothing
    embodiment TEXT NOT NULL,
    inputs TEXT NOT NULL,            -- JSON
    status TEXT NOT NULL,            -- running | done | interrupted | failed
    outcome TEXT NOT NULL DEFAULT '',
    message TEXT NOT NULL DEFAULT '',
    state TEXT NOT NULL DEFAULT '{}',  -- the walk's state (services.broker.runner.PlanRun.state)
    created_ns INTEGER NOT NULL,
    updated_ns INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS events (
    plan_id TEXT NOT NULL REFERENCES plans(id),
    seq INTEGER NOT NULL,
    stamp_ns INTEGER NOT NULL,
    kind TEXT NOT NULL,
    path TEXT NOT NULL,
    name TEXT NOT NULL,
    detail TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (plan_id, seq)
);
"""
STATUSES = ("running", "done", "interrupted", "failed")


@dataclasses.dataclass(frozen=True)
class PlanRecord:
    id: str
    task: str
    task_doc: dict[str, Any]
    embodiment: str
    inputs: dict[str, Any]
    status: str
    outcome: str
    message: str
    state: dict[str, Any]
    created_ns: int
    updated_ns: int


class PlanStore:
    """The SQLite file of the broker's plans; safe to use from several threads."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")  # readers do not block the writer
        self._db.execute("PRAGMA synchronous=FULL")  # a committed step survives a power cut too
        self._db.executescript(SCHEMA)
        self._lock = threading.Lock()

    def close(self) -> None:
        self._db.close()

    def _write(self, sql: str, args: tuple) -> None:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.execute(sql, args)
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise

    def add(
        self,
        plan_id: str,
        task: str,
        task_doc: dict,
        embodiment: str,
        inputs: dict,
        stamp_ns: int,
        state: dict | None = None,
    ) -> None:
        self._write(
            "INSERT INTO plans (id, task, task_doc, embodiment, inputs, status, state, created_ns, "
            "updated_ns) VALUES (?, ?, ?, ?, ?, 'running', ?, ?, ?)",
            (
                plan_id,
                task,
                json.dumps(task_doc),
                embodiment,
                json.dumps(inputs),
                json.dumps(state or {}),
                stamp_ns,
                stamp_ns,
            ),
        )

    def save_state(self, plan_id: str, state: dict, stamp_ns: int) -> None:
        self._write(
            "UPDATE plans SET state = ?, updated_ns = ? WHERE id = ?", (json.dumps(state), stamp_ns, plan_id)
        )

    def finish(self, plan_id: str, status: str, outcome: str, message: str, stamp_ns: int) -> None:
        if status not in STATUSES:
            raise ValueError(f"status {status!r} is not one of {STATUSES}")
        self._write(
            "UPDATE plans SET status = ?, outcome = ?, message = ?, updated_ns = ? WHERE id = ?",
            (status, outcome, message, stamp_ns, plan_id),
        )

    def add_event(
        self, plan_id: str, stamp_ns: int, kind: str, path: str, name: str, detail: str = ""
    ) -> None:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                (seq,) = self._db.execute(
                    "SELECT COUNT(*) FROM events WHERE plan_id = ?", (plan_id,)
                ).fetchone()
                self._db.execute(
                    "INSERT INTO events VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (plan_id, seq, stamp_ns, kind, path, name, detail),
                )
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise

    def get(self, plan_id: str) -> PlanRecord | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM plans WHERE id = ?", (plan_id,)).fetchone()
        return None if row is None else _record(row)

    def plans(self) -> list[PlanRecord]:
        with self._lock:
            rows = self._db.execute("SELECT * FROM plans ORDER BY created_ns, id").fetchall()
        return [_record(r) for r in rows]

    def events(self, plan_id: str) -> list[dict[str, Any]]:
        with self._lock:
            rows = self._db.execute(
                "SELECT seq, stamp_ns, kind, path, name, detail FROM events WHERE plan_id = ? ORDER BY seq",
                (plan_id,),
            ).fetchall()
        return [
            dict(zip(("seq", "stamp_ns", "kind", "path", "name", "detail"), r, strict=True)) for r in rows
        ]

    def running(self) -> list[PlanRecord]:
        """The plans still ``running``: after a restart, those the broker died under."""
        return [r for r in self.plans() if r.status == "running"]

    def interrupt(self, plan_id: str, reason: str, stamp_ns: int) -> str:
        """Mark a plan ``interrupted``: the message says where it stood and why it was not resumed."""
        rec = self.get(plan_id)
        frames = (rec.state.get("frames") if rec else None) or []
        at = "/".join(f"{f['task']}/{f['node']}" for f in frames) or "its start"
        message = f"the broker stopped while the plan stood at {at}; not resumed: {reason}"
        self.finish(plan_id, "interrupted", "interrupted", message, stamp_ns)
        return message


def _record(row: tuple) -> PlanRecord:
    (pid, task, doc, emb, inputs, status, outcome, message, state, created, updated) = row
    return PlanRecord(
        pid,
        task,
        json.loads(doc),
        emb,
        json.loads(inputs),
        status,
        outcome,
        message,
        json.loads(state),
        created,
        updated,
    )
