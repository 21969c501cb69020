"""Read a recorded MCAP file, whole or cut short by ``kill -9``, with ``mcap`` alone.

A finished file is read through its summary (channels, statistics, chunk indexes:
messages in log-time order).  A file without a readable summary -- the recorder was
killed, the disk filled -- is read as a stream, record by record, up to the last
complete record: every chunk finished before the cut reads back, in file order.
Nothing here imports this project's message classes.
"""

from __future__ import annotations

import fnmatch
import io
import os
import struct
import sys
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

MAGIC = b"\x89MCAP0\r\n"

#: what a cut-short record or chunk raises inside ``mcap`` (and zstandard)
_TRUNCATION_ERRORS: tuple[type[BaseException], ...] = (McapError, struct.error, ValueError, EOFError,
                                                        zlib.error, UnicodeDecodeError, KeyError, IndexError)
try:
    import zstandard

    _TRUNCATION_ERRORS += (zstandard.ZstdError,)
except ImportError:  # pragma: no cover - mcap requires it for zstd files anyway
    pass


@dataclass(frozen=True)
class ChannelInfo:
    """A channel and its schema.

    Attributes:
        id: channel id in the file.
        topic: the channel's topic (the Zenoh key it was recorded from).
        message_encoding: ``json`` or ``application/octet-stream`` (raw).
        schema_name: schema name (e.g. ``mp.ArmState``); ``""`` for a raw channel.
        schema_encoding: ``jsonschema`` or ``""``.
        schema_data: the schema's bytes (a JSON Schema for ``jsonschema``).
        metadata: the channel's metadata.
    """
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str]


@dataclass(frozen=True)
class Spans:
    """What a finished file's summary and index tell of its messages (:meth:`Trace.spans`).

    Attributes:
        channels: channel id -> (message count, first log time, last log time), ns; channels with messages.
        publish: (least, greatest) sim-stamped publish time, ns (a message's ``stamp_ns``; an unstamped
            sample's publish time is its log time), or None when no message has one.
    """
    channels: dict[int, tuple[int, int, int]]
    publish: tuple[int, int] | None


@dataclass(frozen=True)
class Record:
    """One message: its channel, times (ns) and the payload bytes."""
    channel: ChannelInfo
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


def _channel_info(channel: Channel, schema: Schema | None) -> ChannelInfo:
    return ChannelInfo(channel.id, channel.topic, channel.message_encoding,
                       schema.name if schema else "", schema.encoding if schema else "",
                       bytes(schema.data) if schema else b"", dict(channel.metadata))


def _has_footer(path: str) -> bool:
    size = os.path.getsize(path)
    if size < 2 * len(MAGIC):
        return False
    with open(path, "rb") as f:
        f.seek(-len(MAGIC), io.SEEK_END)
        return f.read(len(MAGIC)) == MAGIC


class Trace:
    """A recorded file.

    Args:
        path: the ``.mcap`` file.
        warn: where to say that the file is read as a stream (default stderr).

    Attributes:
        truncated: True when the file had no readable summary and was read as a stream.
        note: why it was read as a stream ("" otherwise).
    """

    def __init__(self, path: str, warn=None):
        self.path = path
        self._warn = warn if warn is not None else (lambda text: print(text, file=sys.stderr))
        self.truncated = False
        self.note = ""
        self._summary = None
        self._scanned: tuple | None = None
        self._stop = ""
        with open(path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise ValueError(f"{path}: not an MCAP file (bad magic)")
        if _has_footer(path):
            try:
                with open(path, "rb") as f:
                    self._summary = make_reader(f).get_summary()
            except _TRUNCATION_ERRORS as e:
                self._fallback(f"summary unreadable ({type(e).__name__}: {e})")
            else:
                if self._summary is None:
                    self._fallback("the file has no summary")
        else:
            self._fallback("no footer: the recording did not finish (killed?)")

    def _fallback(self, why: str) -> None:
        self.truncated = True
        self.note = f"{self.path}: {why}; reading as a stream up to the last complete record"
        self._warn(self.note)

    # ------------------------------------------------------------ contents

    def _records(self) -> Iterator:
        """Records of the file in order, up to the last complete one (sets ``self._stop``)."""
        with open(self.path, "rb") as f:
            reader = StreamReader(f, record_size_limit=os.path.getsize(self.path))
            try:
                yield from reader.records
                self._stop = "end of file"
            except _TRUNCATION_ERRORS as e:
                self._stop = f"cut short near byte {f.tell()} ({type(e).__name__})"

    def _scan(self) -> tuple[list[tuple[str, dict[str, str]]], dict[int, ChannelInfo]]:
        """One streaming pass for the metadata and the channels (payloads are not kept)."""
        if self._scanned is None:
            metadata: list[tuple[str, dict[str, str]]] = []
            schemas: dict[int, Schema] = {}
            channels: dict[int, ChannelInfo] = {}
            for rec in self._records():
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = _channel_info(rec, schemas.get(rec.schema_id))
                elif isinstance(rec, Metadata):
                    metadata.append((rec.name, dict(rec.metadata)))
            self._scanned = (metadata, channels)
        return self._scanned

    @property
    def stop_reason(self) -> str:
        """Where a streaming read stopped ("" for a file read through its summary)."""
        if not self.truncated:
            return ""
        self._scan()
        return self._stop

    def metadata(self) -> list[tuple[str, dict[str, str]]]:
        """Every metadata record, (name, str -> str), in file order."""
        if self.truncated:
            return self._scan()[0]
        with open(self.path, "rb") as f:
            return [(m.name, dict(m.metadata)) for m in make_reader(f).iter_metadata()]

    def channels(self) -> dict[int, ChannelInfo]:
        """Channel id -> :class:`ChannelInfo`."""
        if self.truncated:
            return self._scan()[1]
        s = self._summary
        return {cid: _channel_info(ch, s.schemas.get(ch.schema_id)) for cid, ch in s.channels.items()}

    def spans(self) -> Spans | None:
        """Counts and first and last times from the summary, reading only the chunks where each channel
        begins and ends, and the stamps' span from the ``run_end`` metadata the recorder writes: a 2 h
        trial's trace (840k messages, 160 MB) in a tenth of a second, where a scan takes 20-50 s.  None
        for a truncated file, one without statistics or chunk index, or one whose ``run_end`` has no
        stamps' span (written before the recorder wrote it): a scan of :meth:`messages` then."""
        s = self._summary
        if self.truncated or s is None or s.statistics is None or not s.chunk_indexes:
            return None
        end = dict(self.metadata()).get("run_end", {})
        if "first_stamp_ns" not in end or "last_stamp_ns" not in end:
            return None
        try:
            publish = None if end["first_stamp_ns"] == "" else (int(end["first_stamp_ns"]),
                                                                 int(end["last_stamp_ns"]))
        except ValueError:
            return None
        counts = {cid: n for cid, n in s.statistics.channel_message_counts.items() if n > 0}
        with open(self.path, "rb") as f:
            read = _ChunkCache(f)
            channels = {}
            for cid, n in counts.items():
                having = [c for c in s.chunk_indexes if cid in c.message_index_offsets]
                if not having:
                    return None
                first = _extreme(read, having, cid, min)
                last = _extreme(read, having, cid, max)
                channels[cid] = (n, first, last)
        return Spans(channels, publish)

    def messages(self, topic_glob: str | None = None) -> Iterator[Record]:
        """Messages whose topic matches ``topic_glob`` (fnmatch; all when None).

        A finished file yields them in log-time order, a truncated one in file order.
        """
        channels = self.channels()
        wanted = {c.id for c in channels.values()
                  if topic_glob is None or fnmatch.fnmatchcase(c.topic, topic_glob)}
        if self.truncated:
            for rec in self._records():
                if isinstance(rec, Message) and rec.channel_id in wanted:
                    yield Record(channels[rec.channel_id], rec.log_time, rec.publish_time, rec.sequence,
                                 bytes(rec.data))
            return
        if not wanted:
            return
        topics = sorted({channels[c].topic for c in wanted})
        with open(self.path, "rb") as f:
            for _schema, channel, msg in make_reader(f).iter_messages(topics=topics):
                if channel.id in wanted:
                    yield Record(channels[channel.id], msg.log_time, msg.publish_time, msg.sequence,
                                 bytes(msg.data))


class _ChunkCache:
    """The messages of a chunk, read once, from its index entry."""

    def __init__(self, f):
        self.f, self.read = f, {}

    def __call__(self, ci: ChunkIndex) -> list[Message]:
        if ci.chunk_start_offset not in self.read:
            self.f.seek(ci.chunk_start_offset + 1 + 8)  # past the record's opcode and length
            chunk = Chunk.read(ReadDataStream(self.f))
            self.read[ci.chunk_start_offset] = [r for r in breakup_chunk(chunk) if isinstance(r, Message)]
        return self.read[ci.chunk_start_offset]


def _extreme(read: _ChunkCache, having: list[ChunkIndex], cid: int, pick) -> int:
    """The least (``pick`` min) or greatest (max) log time of channel ``cid``: from the chunk that starts
    (ends) first (last), and any other whose time range reaches past what that one held."""
    if pick is min:
        ordered = sorted(having, key=lambda c: c.message_start_time)
        reaches = lambda c, t: c.message_start_time <= t  # noqa: E731
    else:
        ordered = sorted(having, key=lambda c: c.message_end_time, reverse=True)
        reaches = lambda c, t: c.message_end_time >= t  # noqa: E731
    best = None
    for ci in ordered:
        if best is not None and not reaches(ci, best):
            break
        times = [m.log_time for m in read(ci) if m.channel_id == cid]
        if times:
            best = pick([best, *times]) if best is not None else pick(times)
    return best
