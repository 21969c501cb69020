"""How a primitive asks another service something without blocking its control tick.

A perceptual primitive's ``update`` never blocks, but perception answers in tens of milliseconds: the
primitive asks through its embodiment's :class:`QueryPort` (``Embodiment.queries``) and gets a
``concurrent.futures.Future``, which it polls tick by tick while the arm holds still.

* :class:`BusQueryPort`: the executor's, a small thread pool running ``common.service.Bus.query``.
* :class:`NoQueries`: an embodiment without a bus (the in-process harness unless a test gives one):
  every question fails at once with the reason.
"""

from __future__ import annotations

import concurrent.futures
from typing import Any, Protocol, TypeVar

import zenoh

from common.service import Bus

T = TypeVar("T")


class QueryPort(Protocol):
    def ask(self, key: str, request: Any, reply_cls: type[T], timeout_s: float) -> concurrent.futures.Future:
        """Send ``request`` to the queryable ``key``; a future of the decoded ``reply_cls`` reply."""


class BusQueryPort:
    """Queries over a Zenoh session, each in a worker thread (two at most at a time)."""

    def __init__(self, session: zenoh.Session):
        self.bus = Bus(session)
        self.pool = concurrent.futures.ThreadPoolExecutor(max_workers=2, thread_name_prefix="ask")

    def ask(self, key: str, request: Any, reply_cls: type[T], timeout_s: float) -> concurrent.futures.Future:
        return self.pool.submit(self.bus.query, key, request, reply_cls, timeout_s, 1)

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)


class NoQueries:
    """No bus: every question fails with a :class:`RuntimeError` naming what was asked."""

    def ask(self, key: str, request: Any, reply_cls: type[T], timeout_s: float) -> concurrent.futures.Future:
        f: concurrent.futures.Future = concurrent.futures.Future()
        f.set_exception(RuntimeError(f"query {key}: this embodiment has no bus to ask on"))
        return f
