"""Reading StateFly flight logs (MCAP, JSON messages), finished or cut short.

A finished file is read through its summary and indexes, messages in log-time order.
A file without a valid footer — its writer was killed, or it is still being written — is
*recovered*: read front to back up to the last complete record, messages in file order
(the writer's order, which is simulated-time order for the world's topics). Anything
after the last complete record is lost; the writer flushes every 0.5 s of simulated
time, so that is at most the last half second.

A file damaged in the middle (bytes zeroed or flipped: a chunk that does not decompress or
fails its CRC) is *salvaged* (:mod:`log.salvage`): every intact chunk is read, in file
order, and the summary says which byte and time ranges were lost and, when the footer
survived, how many messages (``damaged``, ``lost``, ``messages_lost``). Every chunk is
checked when a log is first queried (~50 ms for a 13 MB flight).

Messages come back as ``(topic, log_time_ns, dict)``; non-finite floats were logged as
null and read as None. Every failure to read a file is a ``LogError`` whose one-line
message starts with the file name.
"""

from __future__ import annotations

import io
import json
import mmap
import os
import struct
from collections.abc import Iterable, Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Channel, Message, Schema
from mcap.summary import Summary

from log.salvage import LostRange, Salvage, SalvagedChannel, scan

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, content length (bytes)
_FOOTER_LENGTH = 8 + 8 + 4  # summary start, summary offset start, summary CRC
METADATA_NAME = "statefly"

#: What the mcap library raises on bytes that are not the MCAP it expects.
_PARSE_ERRORS = (McapError, struct.error, ValueError, KeyError, zstandard.ZstdError)

Entry = tuple[str, int, dict[str, Any]]


class LogError(Exception):
    """A flight log that cannot be read; the message is one line naming the file."""


@dataclass(frozen=True)
class TopicSummary:
    topic: str
    schema_name: str
    message_count: int


@dataclass(frozen=True)
class LogSummary:
    """What a log holds. ``recovered`` is True when the file had no valid footer and was
    read up to its last complete record, ``valid_bytes`` of ``file_bytes``."""

    path: Path
    recovered: bool
    message_count: int
    start_ns: int | None  # log time of the first message
    end_ns: int | None    # log time of the last message
    topics: dict[str, TopicSummary]  # by topic name, sorted
    valid_bytes: int
    file_bytes: int
    damaged: bool = False
    lost: tuple[LostRange, ...] = ()
    messages_lost: int | None = None   # None: unknown (no summary survived)


class FlightLog:
    """One flight log, checked on opening. Each query reads the file anew, so queries may
    be interleaved and nothing needs closing."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            with open(self.path, "rb") as f:
                self.file_bytes = os.fstat(f.fileno()).st_size
                head = f.read(len(MAGIC))
                if head != MAGIC:
                    what = "empty file" if not head else f"starts with {head[:8]!r}"
                    raise LogError(f"{self.path}: not an MCAP file ({what})")
                self._index = _finished_summary(f, self.file_bytes)
                self.valid_bytes = (self.file_bytes if self._index is not None
                                    else _complete_prefix(f, self.file_bytes))
        except OSError as exc:
            raise LogError(f"{self.path}: cannot read ({exc.strerror or exc})") from None
        self._salvage: Salvage | None = None
        self._checked = False

    @property
    def damaged(self) -> bool:
        """True when chunks between readable data were lost (module docstring)."""
        return self._salvaged() is not None

    def _salvaged(self) -> Salvage | None:
        """The salvage of a damaged file (its chunks checked on the first call), or None
        when every chunk is intact."""
        if not self._checked:
            self._checked = True
            try:
                with open(self.path, "rb") as f, mmap.mmap(f.fileno(), 0,
                                                          access=mmap.ACCESS_READ) as view:
                    found = scan(view, self.file_bytes)
            except (OSError, ValueError) as exc:
                raise LogError(f"{self.path}: cannot read ({exc})") from None
            if found.damaged:
                index = self._index
                if index is not None:   # definitions lost with a chunk: the summary's
                    for schema in index.schemas.values():
                        found.schemas.setdefault(schema.id, schema.name)
                    for ch in index.channels.values():
                        found.channels.setdefault(ch.id, SalvagedChannel(
                            ch.id, ch.schema_id, ch.topic, ch.message_encoding))
                self._salvage = found
        return self._salvage

    @property
    def recovered(self) -> bool:
        """True when the file had no valid footer (its writer did not finish)."""
        return self._index is None

    def messages(self, topics: str | Iterable[str] | None = None) -> Iterator[Entry]:
        """``(topic, log_time_ns, message)`` for the given topics (all when None)."""
        wanted = [topics] if isinstance(topics, str) else None if topics is None else list(topics)
        salvage = self._salvaged()
        if salvage is not None:
            yield from self._salvaged_messages(salvage, wanted)
            return
        for _, channel, message in self._records(wanted):
            if channel.message_encoding != "json":
                raise LogError(f"{self.path}: topic {channel.topic} is encoded as "
                               f"{channel.message_encoding!r}, not json")
            try:
                value = json.loads(message.data)
            except ValueError as exc:
                raise LogError(f"{self.path}: bad JSON on {channel.topic} at "
                               f"{message.log_time} ns ({exc})") from None
            yield channel.topic, message.log_time, value

    def raw_messages(self) -> Iterator[tuple[str, int, bytes]]:
        """``(topic, log_time_ns, bytes)`` of every message as it was written, in log-time
        order; LogError for a damaged log (its salvage is not what was written)."""
        if self._salvaged() is not None:
            raise LogError(f"{self.path}: damaged (chunks lost); its raw messages are not "
                           "the flight's")
        for _, channel, message in self._records(None):
            yield channel.topic, message.log_time, message.data

    def _salvaged_messages(self, salvage: Salvage, wanted: list[str] | None
                           ) -> Iterator[Entry]:
        for channel_id, log_time, data in salvage.messages:
            channel = salvage.channels.get(channel_id)
            if channel is None or (wanted is not None and channel.topic not in wanted):
                continue
            try:
                value = json.loads(data)
            except ValueError:
                continue   # inside a chunk that passed its CRC this cannot be our damage
            yield channel.topic, log_time, value

    def metadata(self) -> dict[str, dict[str, str]]:
        """All metadata records, by name."""
        salvage = self._salvaged()
        if salvage is not None:
            return dict(salvage.metadata)
        records: dict[str, dict[str, str]] = {}
        with self._reader() as reader:
            try:
                for record in reader.iter_metadata():
                    records[record.name] = dict(record.metadata)
            except EndOfFile:
                if not self.recovered:
                    raise self._corrupt(EndOfFile("unexpected end of file")) from None
                # else: the end of the last complete record
            except _PARSE_ERRORS as exc:
                raise self._corrupt(exc) from None
        return records

    def summary(self) -> LogSummary:
        """Topics, schema names and message counts; from the index when there is one."""
        counts: dict[int, int] = {}
        channels: dict[int, Channel] = {}
        schemas: dict[int, Schema] = {}
        start_ns = end_ns = None
        index = self._index
        salvage = self._salvaged()
        if salvage is not None:
            return self._salvaged_summary(salvage)
        if index is not None and index.statistics is not None:
            stats = index.statistics
            counts = dict(stats.channel_message_counts)
            channels, schemas = index.channels, index.schemas
            if stats.message_count:
                start_ns, end_ns = stats.message_start_time, stats.message_end_time
        else:
            for schema, channel, message in self._records(None):
                counts[channel.id] = counts.get(channel.id, 0) + 1
                channels[channel.id] = channel
                if schema is not None:
                    schemas[schema.id] = schema
                start_ns = message.log_time if start_ns is None else min(start_ns, message.log_time)
                end_ns = message.log_time if end_ns is None else max(end_ns, message.log_time)
        topics = {}
        for channel_id, channel in channels.items():
            schema = schemas.get(channel.schema_id)
            topics[channel.topic] = TopicSummary(channel.topic, schema.name if schema else "",
                                                 counts.get(channel_id, 0))
        return LogSummary(path=self.path, recovered=self.recovered,
                          message_count=sum(counts.values()), start_ns=start_ns, end_ns=end_ns,
                          topics=dict(sorted(topics.items())), valid_bytes=self.valid_bytes,
                          file_bytes=self.file_bytes)

    def _salvaged_summary(self, salvage: Salvage) -> LogSummary:
        counts: dict[int, int] = {}
        times = []
        for channel_id, log_time, _ in salvage.messages:
            if channel_id in salvage.channels:
                counts[channel_id] = counts.get(channel_id, 0) + 1
                times.append(log_time)
        topics = {ch.topic: TopicSummary(ch.topic, salvage.schemas.get(ch.schema_id, ""),
                                         counts.get(ch.id, 0))
                  for ch in salvage.channels.values()}
        read = sum(counts.values())
        stats = None if self._index is None else self._index.statistics
        return LogSummary(path=self.path, recovered=self.recovered, message_count=read,
                          start_ns=min(times, default=None), end_ns=max(times, default=None),
                          topics=dict(sorted(topics.items())), valid_bytes=self.file_bytes
                          - sum(r.end - r.start for r in salvage.lost),
                          file_bytes=self.file_bytes, damaged=True, lost=tuple(salvage.lost),
                          messages_lost=None if stats is None else stats.message_count - read)

    def _records(self, topics: list[str] | None
                 ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        with self._reader() as reader:
            try:
                # Time order would hold a recovered file in memory whole; its file order
                # is the writer's order.
                yield from reader.iter_messages(topics=topics,
                                                log_time_order=not self.recovered)
            except EndOfFile:
                if not self.recovered:
                    raise self._corrupt(EndOfFile("unexpected end of file")) from None
                # else: recovery reads whole records only, so this is the end of the last
                # complete one: the data ends here, cleanly.
            except _PARSE_ERRORS as exc:
                raise self._corrupt(exc) from None

    def _reader(self) -> AbstractContextManager[SeekingReader | NonSeekingReader]:
        return _mcap_reader(self.path, self.valid_bytes, self.recovered)

    def _corrupt(self, exc: BaseException) -> LogError:
        return LogError(f"{self.path}: corrupt MCAP data ({type(exc).__name__}: {exc})")


@contextmanager
def _mcap_reader(path: Path, valid_bytes: int, recovered: bool
                 ) -> Iterator[SeekingReader | NonSeekingReader]:
    """The mcap reader for one query, on a file of its own."""
    with open(path, "rb") as f:
        if not recovered:
            yield SeekingReader(f)
            return
        # A NonSeekingReader over the complete records only: it meets a clean end of
        # stream instead of half a record.
        with mmap.mmap(f.fileno(), valid_bytes, access=mmap.ACCESS_READ) as view:
            yield NonSeekingReader(view)


def _finished_summary(f: io.BufferedReader, size: int) -> Summary | None:
    """The summary of a finished file: one that ends in a footer record and the magic and
    whose summary section parses. None for any other file."""
    tail = len(MAGIC) + _RECORD_HEADER.size + _FOOTER_LENGTH
    if size < len(MAGIC) + tail:
        return None
    f.seek(size - tail)
    end = f.read(tail)
    if end[-len(MAGIC):] != MAGIC or _RECORD_HEADER.unpack_from(end) != (Opcode.FOOTER,
                                                                        _FOOTER_LENGTH):
        return None
    f.seek(0)
    try:
        return SeekingReader(f).get_summary()
    except _PARSE_ERRORS:
        return None  # the footer points nowhere sensible: read the data front to back


def _complete_prefix(f: io.BufferedReader, size: int) -> int:
    """Byte length of the file up to the end of its last complete record."""
    end = len(MAGIC)
    while end + _RECORD_HEADER.size <= size:
        f.seek(end)
        opcode, length = _RECORD_HEADER.unpack(f.read(_RECORD_HEADER.size))
        record_end = end + _RECORD_HEADER.size + length
        # Opcode 0 is invalid in MCAP: what follows is not data (e.g. zeros from a crash).
        if opcode == 0 or record_end > size:
            break
        end = record_end
        if opcode == Opcode.FOOTER:
            break
    return end


def open_log(path: str | os.PathLike[str]) -> FlightLog:
    """Opens a flight log; LogError if it is not one."""
    return FlightLog(path)


def read_messages(path: str | os.PathLike[str],
                  topics: str | Iterable[str] | None = None) -> Iterator[Entry]:
    """``(topic, log_time_ns, message)`` of a log, for the given topics (all when None).
    The file is checked at once: a bad file raises here, not at the first message."""
    return open_log(path).messages(topics)


def read_metadata(path: str | os.PathLike[str], name: str = METADATA_NAME) -> dict[str, str]:
    """The metadata record ``name`` (by default the flight's: scenario, subject, model,
    seed, statefly_version, git_revision), strings to strings."""
    records = open_log(path).metadata()
    if name not in records:
        raise LogError(f"{path}: no {name!r} metadata record")
    return records[name]


def summary(path: str | os.PathLike[str]) -> LogSummary:
    """Topics, schema names, counts and whether the file was recovered."""
    return open_log(path).summary()
