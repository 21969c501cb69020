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

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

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
