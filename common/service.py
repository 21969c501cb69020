"""What every service's ``main()`` shares: signals, liveliness, typed pub/sub.

A service looks like zenoh-python's ``examples/z_sub.py``::

    def main(argv=None):
        args = parser().parse_args(argv)
        log = common.log.setup(NAME, args.log_level)
        stop = stop_event()
        with zenoh.open(config_from_args(args)) as session, alive(session, args.cell, NAME):
            bus = Bus(session)
            ...
            while not stop.is_set(): ...
"""

from __future__ import annotations

import contextlib
import queue
import signal
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import zenoh

from common import codec, keys

T = TypeVar("T")


def stop_event() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so loops end and files close whole."""
    ev = threading.Event()

    def handler(signum, frame):  # noqa: ARG001
        ev.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return ev


@contextlib.contextmanager
def alive(session: zenoh.Session, cell: str, service: str) -> Iterator[zenoh.LivelinessToken]:
    """Declare the service's liveliness token ``mp/<cell>/alive/<service>`` for the block."""
    token = session.liveliness().declare_token(keys.alive(cell, service))
    try:
        yield token
    finally:
        token.undeclare()


class Bus:
    """Typed publishing and subscribing over one session (one codec, cached publishers)."""

    def __init__(self, session: zenoh.Session):
        self.session = session
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()

    def publisher(self, key: str, cls: type, reliable: bool = True) -> zenoh.Publisher:
        with self._lock:
            pub = self._pubs.get(key)
            if pub is None:
                cc = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
                pub = self.session.declare_publisher(key, encoding=codec.encoding(cls), congestion_control=cc)
                self._pubs[key] = pub
            return pub

    def has_subscribers(self, key: str, cls: type) -> bool:
        """Whether any subscriber matches ``key`` (Zenoh's matching status of its publisher, ~1 us)."""
        return self.publisher(key, cls).matching_status.matching

    def put(self, key: str, msg: Any) -> None:
        self.publisher(key, type(msg)).put(codec.encode(msg))

    def subscribe(self, key: str, cls: type[T], callback: Callable[[T, str], None],
                  on_error: Callable[[str, Exception], None] | None = None) -> zenoh.Subscriber:
        """Subscribe with decoding; a payload that does not decode goes to ``on_error`` (key, error)."""

        def cb(sample: zenoh.Sample) -> None:
            try:
                msg = codec.decode(sample.payload, cls)
            except codec.CodecError as e:
                if on_error:
                    on_error(str(sample.key_expr), e)
                return
            callback(msg, str(sample.key_expr))

        return self.session.declare_subscriber(key, cb)

    def query(self, key: str, request: Any | None, reply_cls: type[T], timeout_s: float = 5.0,
              attempts: int = 3) -> T:
        """One query, the first good reply decoded; raises TimeoutError, RuntimeError or codec.CodecError.

        A query that finds no queryable at all ends at once; right after a peer session opens,
        its routes to the other peers may not be known yet, so such a query is tried again
        (``attempts`` times, 0.5 s apart) before giving up.
        """
        payload = codec.encode(request) if request is not None else None
        for attempt in range(attempts):
            t0 = time.monotonic()
            for reply in self.session.get(key, payload=payload, timeout=timeout_s):
                if reply.ok is not None:
                    return codec.decode(reply.ok.payload, reply_cls)
                err = reply.err.payload.to_string() if reply.err is not None else "unknown error"
                raise RuntimeError(f"query {key}: {err}")
            if time.monotonic() - t0 >= timeout_s or attempt == attempts - 1:
                break
            time.sleep(0.5)
        raise TimeoutError(f"query {key}: no reply within {timeout_s} s (is the service up?)")

    def close(self) -> None:
        with self._lock:
            for pub in self._pubs.values():
                pub.undeclare()
            self._pubs.clear()


def reply(query: zenoh.Query, msg: Any) -> None:
    """Answer a query with a typed message on the query's own key."""
    query.reply(query.key_expr, codec.encode(msg), encoding=codec.encoding(type(msg)))


def reply_error(query: zenoh.Query, text: str) -> None:
    query.reply_err(text)


def serve_queued(requests: queue.Queue, stop: threading.Event, answer: Callable[[str, zenoh.Query], None],
                 poll_s: float = 0.2) -> None:
    """Answer ``(kind, query)`` pairs a queryable's callback queued, in the calling thread, until ``stop``.

    A service whose answers take long (a nested query, a render) queues its queries from the Zenoh callback
    and answers them here, so Zenoh's callback threads are never blocked; each query is dropped once
    answered, since a query answered outside its callback ends only when dropped.
    """
    while not stop.is_set():
        try:
            kind, query = requests.get(timeout=poll_s)
        except queue.Empty:
            continue
        try:
            answer(kind, query)
        finally:
            query.drop()
