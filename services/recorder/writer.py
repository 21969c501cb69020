"""The MCAP writer: one thread fed by a queue, zstd chunks bounded in size and in time.

Zenoh callbacks only enqueue (:meth:`McapRecorder.put_sample`); the writer thread decodes,
picks the channel and writes.  A chunk ends when it exceeds ``chunk_size`` bytes or has
been open for ``chunk_period_s`` of wall time, and every finished chunk is handed to the
OS at once: after ``kill -9`` every chunk but the one in progress reads back.  On
:meth:`McapRecorder.close` the file is finished whole (summary, indexes, footer).

Channels: one per (key expression, message type).  A typed sample is written as its
original JSON bytes (``message_encoding`` ``json``) under a ``jsonschema`` schema of
its type; ``publish_time`` is its ``stamp_ns`` (sim time) when it has one, else the
receive wall time.  A sample whose type is unknown or whose payload does not decode is
kept raw on a channel with no schema (``schema_id`` 0), never dropped.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import IO

from mcap.writer import CompressionType, Writer

from common import codec, keys
from common.messages import AnnotatedImage, CameraSnapshot
from services.recorder import foxglove

log = logging.getLogger("recorder")

DEFAULT_CHUNK_SIZE = 256 * 1024  # bytes, uncompressed
DEFAULT_CHUNK_PERIOD_S = 1.0  # wall seconds a chunk may stay open
DEFAULT_QUEUE_SIZE = 20_000  # samples waiting for the writer before new ones are dropped
PROFILE = ""  # no MCAP profile: plain JSON channels
LIBRARY = "manipulation-primitives recorder"

JSON = "json"
JSONSCHEMA = "jsonschema"
RAW_ENCODING = "application/octet-stream"

LIVELINESS = "mp.Liveliness"
LIVELINESS_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": LIVELINESS,
    "description": "A service's liveliness token appeared (alive=true) or went away (alive=false)",
    "type": "object",
    "properties": {
        "key": {"type": "string"},
        "service": {"type": "string"},
        "alive": {"type": "boolean"},
    },
    "required": ["key", "service", "alive"],
    "additionalProperties": False,
}


@dataclass(frozen=True)
class Sample:
    """One received sample, as the Zenoh callback enqueues it.

    Attributes:
        key: key expression of the sample.
        encoding: Zenoh encoding text, e.g. ``application/json;mp.ArmState``.
        payload: the raw payload bytes.
        log_time_ns: receive wall time, ns since the Unix epoch.
    """
    key: str
    encoding: str
    payload: bytes
    log_time_ns: int


@dataclass(frozen=True)
class LivelinessChange:
    """A liveliness token appeared or disappeared (see :data:`LIVELINESS_SCHEMA`)."""
    topic: str
    key: str
    alive: bool
    log_time_ns: int


@dataclass
class Stats:
    """What the writer did so far (read them from any thread; ints only)."""
    written: Counter = field(default_factory=Counter)  # topic -> messages
    raw: int = 0  # samples kept raw (unknown type or undecodable)
    dropped: int = 0  # samples refused because the queue was full
    excluded: int = 0  # samples matching an --exclude pattern
    chunks_by_time: int = 0  # chunks ended by the time bound

    @property
    def total(self) -> int:
        return sum(self.written.values())


class _FlushingStream:
    """A file whose every write reaches the OS at once (no user-space buffer to lose on kill -9).

    Not an ``io.RawIOBase``, so that ``mcap.Writer`` uses it as it is.
    """

    def __init__(self, f: IO[bytes]):
        self._f = f

    def write(self, data) -> int:
        n = self._f.write(data)
        self._f.flush()
        return n

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


_STOP = object()


class McapRecorder:
    """Writes samples into one MCAP file from a thread of its own.

    Args:
        path: file to create (it must not exist).
        metadata: the ``run`` metadata record, str -> str.
        chunk_size: bytes (uncompressed) after which a chunk is ended.
        chunk_period_s: wall seconds after which an open chunk is ended.
        queue_size: samples the queue holds before new ones are dropped (and counted).
        exclude: predicate on a key; True = do not record.
    """

    def __init__(self, path: str, metadata: dict[str, str], chunk_size: int = DEFAULT_CHUNK_SIZE,
                 chunk_period_s: float = DEFAULT_CHUNK_PERIOD_S, queue_size: int = DEFAULT_QUEUE_SIZE,
                 exclude=None):
        if chunk_size <= 0 or not chunk_period_s > 0:
            raise ValueError(f"chunk_size {chunk_size} B and chunk_period_s {chunk_period_s} s"
                             " must be positive")
        self.path = path
        self.stats = Stats()
        self._exclude = exclude or (lambda key: False)
        self._excluded_cache: dict[str, bool] = {}
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._period_ns = int(chunk_period_s * 1e9)
        self._stream = _FlushingStream(open(path, "xb"))
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._writer.add_metadata("run", {str(k): str(v) for k, v in metadata.items()})
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple, int] = {}
        self._sequence: Counter = Counter()
        self._stamps: list[int] = []  # the least and greatest stamp_ns written, for run_end
        # monotonic ns of the first message since the last time-bound flush: a chunk mcap ended by
        # size in between only makes the next flush early, never late
        self._open_since_ns: int | None = None
        self._drop_lock = threading.Lock()
        self._warned: set[tuple[str, str]] = set()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ producer side (any thread)

    def put_sample(self, key: str, encoding: str, payload: bytes, log_time_ns: int,
                   block: bool = False) -> None:
        """Enqueue one sample.

        Args:
            block: wait for room in the queue (benchmarks); by default a full queue drops
                the sample and counts it, so that a Zenoh callback never waits.
        """
        item = Sample(key, encoding, payload, log_time_ns)
        if block:
            self._queue.put(item)
        else:
            self._offer(item)

    def put_liveliness(self, topic: str, key: str, alive: bool, log_time_ns: int) -> None:
        """Enqueue a liveliness change of ``key``, recorded on channel ``topic``."""
        self._offer(LivelinessChange(topic, key, alive, log_time_ns))

    def _offer(self, item) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._drop_lock:
                self.stats.dropped += 1

    @property
    def alive(self) -> bool:
        """The writer thread runs (False once closed or after a write error)."""
        return self._thread.is_alive()

    def close(self, end_metadata: dict[str, str] | None = None, timeout_s: float = 30.0) -> Stats:
        """Write what is queued, then finish the file (summary, indexes, footer) and close it.

        Args:
            end_metadata: extra fields for the closing ``run_end`` metadata record.
            timeout_s: wall seconds to wait for the queue to drain.
        """
        if self._thread.is_alive():
            try:
                self._queue.put(_STOP, timeout=timeout_s)
            except queue.Full:
                pass  # the writer is stuck: reported below
            self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.error("writer thread did not drain its queue within %.1f s; the file is left unfinished",
                      timeout_s)
            return self.stats
        if self.error is None:
            try:
                self._finish(end_metadata or {})
            except OSError as e:
                self.error = e
                log.error("could not finish %s: %s", self.path, e)
        self._stream.close()
        return self.stats

    # ------------------------------------------------------------ writer thread

    def _run(self) -> None:
        try:
            while True:
                try:
                    item = self._queue.get(timeout=self._wait_s())
                except queue.Empty:
                    item = None
                if item is _STOP:
                    return
                if item is not None:
                    self._handle(item)
                self._maybe_end_chunk()
        except OSError as e:  # disk full, file gone: nothing more can be recorded
            self.error = e
            log.error("writing %s failed: %s", self.path, e)

    def _wait_s(self) -> float | None:
        if self._open_since_ns is None:
            return None  # nothing pending: sleep until a sample (or the stop) arrives
        left_ns = self._open_since_ns + self._period_ns - time.monotonic_ns()
        return max(left_ns, 0) / 1e9

    def _maybe_end_chunk(self) -> None:
        if self._open_since_ns is None:
            return
        if time.monotonic_ns() - self._open_since_ns >= self._period_ns:
            self._writer.flush()  # ends the chunk in progress and hands it to the OS
            self.stats.chunks_by_time += 1
            self._open_since_ns = None

    def _handle(self, item) -> None:
        try:
            if isinstance(item, LivelinessChange):
                self._write_liveliness(item)
            elif self._is_excluded(item.key):
                self.stats.excluded += 1
            else:
                self._write_sample(item)
        except OSError:
            raise
        except Exception as e:  # noqa: BLE001 -- one bad sample must never stop the recording
            key = getattr(item, "key", "?")
            if (key, type(e).__name__) not in self._warned:
                self._warned.add((key, type(e).__name__))
                log.exception("sample on %s not recorded: %s (further ones not logged)", key, e)

    def _is_excluded(self, key: str) -> bool:
        hit = self._excluded_cache.get(key)
        if hit is None:
            hit = self._excluded_cache[key] = bool(self._exclude(key))
        return hit

    def _write_sample(self, s: Sample) -> None:
        cls = codec.type_from_encoding(s.encoding)
        if cls is None:
            self._write_raw(s, f"encoding {s.encoding!r} names no known message type")
            return
        try:
            obj, snap = self._parse(s.payload, cls)
        except (ValueError, TypeError, RecursionError) as e:  # CodecError, bad base64, bad or too deep JSON
            self._write_raw(s, f"{cls.TYPE_NAME}: {e}")
            return
        stamp = obj.get("stamp_ns")  # sim time; an int by the type's check
        stamped = type(stamp) is int and stamp >= 0
        publish = stamp if stamped else s.log_time_ns
        if stamped:
            self._stamps = [min(self._stamps[0], stamp), max(self._stamps[1], stamp)] if self._stamps \
                else [stamp, stamp]
        channel = self._channel((s.key, cls.TYPE_NAME), s.key, cls.TYPE_NAME, lambda: codec.json_schema(cls),
                                JSON, {"zenoh_encoding": s.encoding})
        self._add(channel, s.key, s.log_time_ns, publish, s.payload)
        if snap is not None:
            self._write_foxglove(s, snap, publish)

    @staticmethod
    def _parse(payload: bytes, cls: type) -> tuple[dict, CameraSnapshot | None]:
        """(the parsed JSON object, the decoded snapshot if it is one), or raise why it is not a ``cls``.

        The codec's checks decide (and say what is wrong); the record keeps the payload as it came.
        """
        if cls in (CameraSnapshot, AnnotatedImage):  # decoded in full anyway, for the Foxglove images
            snap = codec.decode(payload, cls)
            return {"stamp_ns": snap.stamp_ns}, snap
        obj = codec.loads(payload)
        codec.from_json(obj, cls)
        return obj, None

    def _write_foxglove(self, s: Sample, snap: CameraSnapshot | AnnotatedImage, publish: int) -> None:
        convert = foxglove.from_annotated if isinstance(snap, AnnotatedImage) else foxglove.from_snapshot
        derived, problems = convert(s.key, snap)
        for text in problems:
            self._warn_once(s.key, "foxglove", f"camera frame not shown as image: {text}")
        for d in derived:
            channel = self._channel((d.topic, d.schema_name), d.topic, d.schema_name,
                                    lambda name=d.schema_name: foxglove.SCHEMAS[name], JSON,
                                    {"derived_from": s.key})
            self._add(channel, d.topic, s.log_time_ns, publish, d.data)

    def _write_raw(self, s: Sample, reason: str) -> None:
        self.stats.raw += 1
        self._warn_once(s.key, reason.split(":", 1)[0], f"kept raw on {s.key}: {reason}")
        channel = self._channel((s.key, None, s.encoding), s.key, None, None, RAW_ENCODING,
                                {"zenoh_encoding": s.encoding, "raw": "true"})
        self._add(channel, s.key, s.log_time_ns, s.log_time_ns, s.payload)

    def _write_liveliness(self, c: LivelinessChange) -> None:
        channel = self._channel((c.topic, LIVELINESS), c.topic, LIVELINESS, lambda: LIVELINESS_SCHEMA, JSON,
                                {})
        data = json.dumps({"key": c.key, "service": keys.last_chunk(c.key), "alive": c.alive}).encode()
        self._add(channel, c.topic, c.log_time_ns, c.log_time_ns, data)

    def _warn_once(self, key: str, what: str, text: str) -> None:
        if (key, what) not in self._warned:
            self._warned.add((key, what))
            log.warning("%s (further ones on this key not logged)", text)

    def _schema(self, name: str, make_schema) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            data = json.dumps(make_schema(), separators=(",", ":")).encode()
            sid = self._schemas[name] = self._writer.register_schema(name, JSONSCHEMA, data)
        return sid

    def _channel(self, ident: tuple, topic: str, schema_name: str | None, make_schema,
                 message_encoding: str, metadata: dict[str, str]) -> int:
        """The channel id of ``ident``, registered (with its schema) on first use.

        ``make_schema`` returns the JSON Schema dict; it is called only for a new schema.
        """
        cid = self._channels.get(ident)
        if cid is None:
            sid = self._schema(schema_name, make_schema) if schema_name else 0
            cid = self._writer.register_channel(topic, message_encoding, sid, metadata)
            self._channels[ident] = cid
        return cid

    def _add(self, channel: int, topic: str, log_time: int, publish_time: int, data: bytes) -> None:
        self._sequence[channel] += 1
        self._writer.add_message(channel, log_time=log_time, data=data, publish_time=publish_time,
                                 sequence=self._sequence[channel] & 0xFFFFFFFF)
        self.stats.written[topic] += 1
        if self._open_since_ns is None:
            self._open_since_ns = time.monotonic_ns()

    def _finish(self, end_metadata: dict[str, str]) -> None:
        first, last = self._stamps or ("", "")  # (a reader's info takes the sim time span from them)
        end = {"messages": self.stats.total, "raw": self.stats.raw, "dropped": self.stats.dropped,
               "excluded": self.stats.excluded, "end_wall_time_ns": time.time_ns(),
               "first_stamp_ns": first, "last_stamp_ns": last, **end_metadata}
        self._writer.add_metadata("run_end", {k: str(v) for k, v in end.items()})
        self._writer.finish()


def iso_utc(wall_ns: int) -> str:
    """ISO 8601 UTC text of a wall time in ns, e.g. ``2025-01-31T12:00:00.000000Z``."""
    t = time.gmtime(wall_ns // 1_000_000_000)
    return time.strftime("%Y-%m-%dT%H:%M:%S", t) + f".{(wall_ns % 1_000_000_000) // 1000:06d}Z"

