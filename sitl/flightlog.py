"""The flight log: one MCAP file per flight, JSON messages with JSON-Schema schemas.

``FlightLogWriter`` writes messages on the topics of ``sitl.schemas.TOPICS`` into
zstd-compressed chunks. ``log_time`` and ``publish_time`` are the simulated time of the
event (integer ns). The chunk in progress is written out as soon as a message arrives at
least ``flush_interval_ns`` of simulated time after the previous flush, so a run killed
at any moment leaves a file that ``tools.logreader`` recovers, missing at most the last
flush interval. (Data reaches the operating system, not necessarily the disk platter:
it survives the process being killed, not a power cut.)

Message encoding: compact JSON. Non-finite floats (NaN, ±inf), which JSON cannot carry,
become ``null``; ``bytes`` become base64 strings (Foxglove's encoding of byte fields);
numpy arrays and scalars become lists and numbers; dataclasses become objects.

A metadata record named ``"statefly"`` describes the flight; MCAP metadata maps strings
to strings, so non-string values are stored as JSON text (``None`` as ``""``).

Needs ``mcap`` ≥ 1.5, the first with ``Writer.flush()``.
"""

from __future__ import annotations

import base64
import functools
import importlib.metadata
import os
import subprocess
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import orjson
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from sitl.schemas import TOPICS, schema_bytes

if not hasattr(Writer, "flush"):
    raise ImportError("sitl.flightlog needs mcap >= 1.5 (Writer.flush): pip install 'mcap>=1.5'")

#: Keys the caller must give in ``metadata``.
REQUIRED_METADATA = ("scenario", "subject", "model", "seed")
#: Keys the writer adds itself.
WRITER_METADATA = ("statefly_version", "git_revision")
METADATA_NAME = "statefly"
DEFAULT_FLUSH_INTERVAL_NS = 500_000_000
DEFAULT_CHUNK_SIZE = 1 << 20  # bytes, uncompressed; the flush interval usually ends a chunk first


def _plain(obj: Any) -> Any:
    """The JSON encoder's hook for the types it does not know."""
    if isinstance(obj, (bytes, bytearray, memoryview)):
        return base64.b64encode(obj).decode("ascii")
    raise TypeError(f"cannot log a {type(obj).__name__} as JSON")


_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def to_json(obj: Any) -> bytes:
    """``obj`` as compact JSON bytes, non-finite floats as null.

    orjson, not the stdlib: it encodes a float ~10x faster (0.04 µs against 0.44 µs), and
    the log writes ~1000 messages per simulated second inside a loop that must run 50x
    faster than real time. It also maps NaN/inf to null and encodes dataclasses and
    numpy values natively.
    """
    return orjson.dumps(obj, default=_plain, option=_OPTIONS)


@functools.cache
def package_version() -> str:
    """The installed version of StateFly, or ``"unknown"``."""
    try:
        return importlib.metadata.version("statefly")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


@functools.cache
def source_revision() -> str | None:
    """``git rev-parse HEAD`` of the checkout this module was loaded from; None when it was
    not loaded from a git checkout or git is missing. Never raises."""
    here = Path(__file__).resolve()
    try:
        out = subprocess.run(["git", "rev-parse", "--show-toplevel", "HEAD"], cwd=here.parent,
                             capture_output=True, text=True, timeout=10, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    lines = out.splitlines()
    # An installed copy can sit inside some other repository (a venv in a project): only
    # a checkout that holds this very file names our revision.
    if len(lines) != 2 or Path(lines[0], "sitl", "flightlog.py").resolve() != here:
        return None
    return lines[1]


def _metadata_value(value: Any) -> str:
    if isinstance(value, str):
        return value
    if value is None:
        return ""
    return to_json(value).decode()


class FlightLogWriter:
    """Writes one flight to an MCAP file; use it as a context manager or call ``close()``.

    ``metadata`` must hold ``scenario`` (the full resolved config: a dict or dataclass),
    ``subject``, ``model`` and ``seed``; other keys are stored too. The writer adds
    ``statefly_version`` and ``git_revision`` (``""`` outside a git checkout).

    ``flush_interval_ns`` is in simulated time; ``chunk_size`` (bytes, uncompressed) also
    ends a chunk when reached first.
    """

    def __init__(self, path: str | os.PathLike[str], metadata: Mapping[str, Any], *,
                 flush_interval_ns: int = DEFAULT_FLUSH_INTERVAL_NS,
                 chunk_size: int = DEFAULT_CHUNK_SIZE) -> None:
        missing = [key for key in REQUIRED_METADATA if key not in metadata]
        if missing:
            raise ValueError(f"flight log metadata lacks {', '.join(missing)}")
        reserved = [key for key in WRITER_METADATA if key in metadata]
        if reserved:
            raise ValueError(f"flight log metadata {', '.join(reserved)} is set by the writer")
        if flush_interval_ns <= 0:
            raise ValueError(f"flush interval must be positive, got {flush_interval_ns} ns")
        record = {key: _metadata_value(value) for key, value in metadata.items()}
        record["statefly_version"] = package_version()
        record["git_revision"] = source_revision() or ""

        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._mcap = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._add = self._mcap.add_message
        self._flush_interval_ns = flush_interval_ns
        # The first message is flushed at once: the file holds its schema from the start.
        self._next_flush_ns = 0
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self._closed = False
        # True while the mcap writer's state is being changed: if an exception (Ctrl-C
        # included) leaves it set, the chunk in progress may hold half a record.
        self._busy = False
        self.finished = False
        self.messages_written = 0
        self._mcap.start(library=f"statefly {record['statefly_version']}; {LIBRARY_IDENTIFIER}")
        self._mcap.add_metadata(METADATA_NAME, record)
        self._file.flush()

    def write(self, topic: str, log_time_ns: int, message: dict[str, Any]) -> None:
        """Logs ``message`` (a JSON-able dict) on ``topic`` at simulated time
        ``log_time_ns`` (int ns ≥ 0). Unknown topic → ValueError."""
        if self._closed:
            raise ValueError(f"{self.path}: flight log is closed")
        channel_id = self._channel_ids.get(topic) or self._register(topic)
        if type(log_time_ns) is not int or log_time_ns < 0:
            raise ValueError(f"log time must be a non-negative int (ns), got {log_time_ns!r}")
        data = to_json(message)  # before touching the mcap writer: a bad message costs nothing
        self._busy = True
        self._add(channel_id, log_time_ns, data, log_time_ns)
        self.messages_written += 1
        if log_time_ns >= self._next_flush_ns:
            self._mcap.flush()
            self._next_flush_ns = log_time_ns + self._flush_interval_ns
        self._busy = False

    def flush(self) -> None:
        """Writes everything logged so far to the file now."""
        if self._closed:
            raise ValueError(f"{self.path}: flight log is closed")
        self._busy = True
        self._mcap.flush()
        self._busy = False

    def close(self) -> None:
        """Finishes the file (summary, indexes, footer) and closes it; safe to call again.

        If a ``write`` was interrupted half-way (Ctrl-C inside the mcap writer, a full
        disk), the chunk in progress cannot be trusted: the file is closed without a
        footer, as a killed run would leave it, and ``finished`` stays False.
        """
        if self._closed:
            return
        self._closed = True
        try:
            if not self._busy:
                self._mcap.finish()
                self.finished = True
        finally:
            self._file.close()

    def _register(self, topic: str) -> int:
        """Registers the channel of ``topic`` (and its schema, once) on first use."""
        schema_name = TOPICS.get(topic)
        if schema_name is None:
            raise ValueError(f"unknown topic {topic!r}: not in the topic table "
                             "(sitl.schemas.TOPICS, docs/topics.md)")
        self._busy = True
        schema_id = self._schema_ids.get(schema_name)
        if schema_id is None:
            schema_id = self._mcap.register_schema(schema_name, "jsonschema",
                                                   schema_bytes(schema_name))
            self._schema_ids[schema_name] = schema_id
        channel_id = self._mcap.register_channel(topic, "json", schema_id)
        self._channel_ids[topic] = channel_id  # channel ids start at 1: never falsy
        self._busy = False
        return channel_id

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
