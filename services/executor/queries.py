"""How a primitive asks another service something without blocking its control tick.

A perceptual primitive's ``update`` never blocks, but perception answers in tens of milliseconds: the
primitive asks through its embodiment's :class:`QueryPort` (``Embodiment.queries``) and gets a
``concurrent.futures.Future``, which it polls tick by tick while the arm holds still.

* :class:`BusQueryPort`: the executor's, a small thread pool running ``common.service.Bus.query``.
* :class:`NoQueries`: an embodiment without a bus (the in-process harness unless a test gives one):
  every question fails at once with the reason.

Every port is also an :class:`OffTick`: it keeps the futures of the work started off the control tick
(its queries, and what a primitive gives it with :meth:`OffTick.track`, e.g. the transport's planner), so
that an executor in a lockstep cell can hold the tick until that work is done.  The sim time such work
takes is then one tick, whatever its wall time, and a trial runs the same way every time it is run.
"""

from __future__ import annotations

import concurrent.futures
import threading
from typing import Any, Protocol, TypeVar

import zenoh

from common.service import Bus

T = TypeVar("T")


class QueryPort(Protocol):
    def ask(self, key: str, request: Any, reply_cls: type[T], timeout_s: float) -> concurrent.futures.Future:
        """Send ``request`` to the queryable ``key``; a future of the decoded ``reply_cls`` reply."""


class OffTick:
    """The futures of work in flight off the control tick: which are open, and a wait until none is."""

    def __init__(self):
        self._cv = threading.Condition()
        self._open: set[concurrent.futures.Future] = set()

    def track(self, future: concurrent.futures.Future) -> concurrent.futures.Future:
        """Count ``future`` as open work until it is done; returns it."""
        with self._cv:
            self._open.add(future)
        future.add_done_callback(self._done)  # at once, here, if it is done already
        return future

    def _done(self, future: concurrent.futures.Future) -> None:
        with self._cv:
            self._open.discard(future)
            self._cv.notify_all()

    def busy(self) -> bool:
        """Some tracked work is not done yet."""
        with self._cv:
            return bool(self._open)

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until no tracked work is open, at most ``timeout_s`` wall seconds; True if none is."""
        with self._cv:
            return self._cv.wait_for(lambda: not self._open, timeout_s)


class BusQueryPort(OffTick):
    """Queries over a Zenoh session, each in a worker thread (two at most at a time)."""

    def __init__(self, session: zenoh.Session):
        super().__init__()
        self.bus = Bus(session)
        self.pool = concurrent.futures.ThreadPoolExecutor(max_workers=2, thread_name_prefix="ask")

    def ask(self, key: str, request: Any, reply_cls: type[T], timeout_s: float) -> concurrent.futures.Future:
        return self.track(self.pool.submit(self.bus.query, key, request, reply_cls, timeout_s, 1))

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)


class NoQueries(OffTick):
    """No bus: every question fails with a :class:`RuntimeError` naming what was asked."""

    def ask(self, key: str, request: Any, reply_cls: type[T], timeout_s: float) -> concurrent.futures.Future:
        f: concurrent.futures.Future = concurrent.futures.Future()
        f.set_exception(RuntimeError(f"query {key}: this embodiment has no bus to ask on"))
        return f
