"""Reading what is intact in a damaged flight log: every chunk that decompresses and
passes its CRC, the rest reported as lost (used by ``log.reader``).

A StateFly log is an MCAP file whose messages, schemas and channels live in zstd chunks
of ~0.5 s of simulated time, each with the CRC-32 of its uncompressed records. Bytes
zeroed or flipped in the middle of the file ruin the chunks they touch and nothing else,
but the mcap library stops at the first bad one. :func:`scan` walks the top-level records
front to back instead:

* a chunk that decompresses to its declared size with a matching CRC gives its schemas,
  channels and messages;
* a chunk whose framing holds but whose data does not is skipped, its byte range lost;
* where the framing itself is broken (a record with opcode 0, or running past the end),
  the scanner looks for the next chunk start — the chunk's fixed-size fields followed by
  the compression name ``zstd`` — and goes on from there.

Lost time is the gap between the last message before a lost range and the first after
it. Schemas and channels defined in a lost chunk are taken from the file's summary when
the footer survived (the caller passes them in); messages of a channel known from neither
are lost too, and counted.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

import zstandard
from mcap.opcode import Opcode

_RECORD = struct.Struct("<BQ")          # opcode, length
_CHUNK_HEAD = struct.Struct("<QQQI")    # message start, end, uncompressed size, CRC
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
#: A chunk's compression field as this project writes it, and where it sits in the record.
_ZSTD = _U32.pack(4) + b"zstd"
_ZSTD_OFFSET = _RECORD.size + _CHUNK_HEAD.size   # from the record's first byte
_MAX_OPCODE = 0x0F


@dataclass(frozen=True)
class SalvagedChannel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str


@dataclass(frozen=True)
class LostRange:
    """A damaged stretch of the file: bytes [start, end), and the simulated time between
    the last message read before it (``from_ns``) and the first after it (``to_ns``); None
    where no message was read on that side."""

    start: int
    end: int
    from_ns: int | None = None
    to_ns: int | None = None


@dataclass
class Salvage:
    """What :func:`scan` found: messages ``(channel id, log time ns, data)`` in file order,
    schema names and channels by id, metadata records by name, and the lost ranges."""

    messages: list[tuple[int, int, bytes]] = field(default_factory=list)
    schemas: dict[int, str] = field(default_factory=dict)
    channels: dict[int, SalvagedChannel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    lost: list[LostRange] = field(default_factory=list)
    unknown_channel_messages: int = 0

    @property
    def damaged(self) -> bool:
        """Data lost *between* readable data (a cut-off tail alone is a truncation)."""
        return any(r.to_ns is not None for r in self.lost)


def _string(buf: memoryview, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    return bytes(buf[pos:pos + n]).decode(), pos + n


def _string_map(buf: memoryview, pos: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    end, out = pos + n, {}
    while pos < end:
        key, pos = _string(buf, pos)
        value, pos = _string(buf, pos)
        out[key] = value
    return out, end


def _chunk_records(body: memoryview, decompressor: zstandard.ZstdDecompressor) -> bytes | None:
    """The uncompressed records of a chunk record's body, or None if they are damaged."""
    try:
        _, _, size, crc = _CHUNK_HEAD.unpack_from(body, 0)
        compression, pos = _string(body, _CHUNK_HEAD.size)
        (n,) = _U64.unpack_from(body, pos)
        data = bytes(body[pos + 8:pos + 8 + n])
        if len(data) != n:
            return None
        if compression == "zstd":
            raw = decompressor.decompress(data, max_output_size=size)
        elif compression == "":
            raw = data
        else:
            return None
    except (struct.error, UnicodeDecodeError, zstandard.ZstdError):
        return None
    if len(raw) != size or (crc and zlib.crc32(raw) != crc):
        return None
    return raw


def _read_chunk(raw: bytes, out: Salvage) -> list[tuple[int, int, bytes]]:
    """Schemas and channels of a good chunk into ``out``; its messages returned."""
    buf, pos, messages = memoryview(raw), 0, []
    while pos + _RECORD.size <= len(buf):
        opcode, n = _RECORD.unpack_from(buf, pos)
        start, pos = pos + _RECORD.size, pos + _RECORD.size + n
        if opcode == Opcode.MESSAGE:
            channel, _, log_time, _ = _MESSAGE_HEAD.unpack_from(buf, start)
            messages.append((channel, log_time, bytes(buf[start + _MESSAGE_HEAD.size:pos])))
        elif opcode == Opcode.SCHEMA:
            (schema_id,) = _U16.unpack_from(buf, start)
            name, _ = _string(buf, start + 2)
            out.schemas[schema_id] = name
        elif opcode == Opcode.CHANNEL:
            channel_id, schema_id = struct.unpack_from("<HH", buf, start)
            topic, p = _string(buf, start + 4)
            encoding, _ = _string(buf, p)
            out.channels[channel_id] = SalvagedChannel(channel_id, schema_id, topic, encoding)
    return messages


def _next_chunk(view, start: int, size: int) -> int | None:
    """Offset of the next plausible chunk record at or after ``start``."""
    pos = start
    while True:
        hit = view.find(_ZSTD, pos + _ZSTD_OFFSET, size)
        if hit < 0:
            return None
        candidate = hit - _ZSTD_OFFSET
        opcode, n = _RECORD.unpack_from(view, candidate)
        if opcode == Opcode.CHUNK and candidate + _RECORD.size + n <= size:
            return candidate
        pos = candidate + 1


def scan(view, size: int, data_end: int | None = None) -> Salvage:
    """Salvage the records of ``view`` (bytes or an mmap of ``size`` bytes, magic first) up
    to ``data_end`` (the summary's start, when the footer is intact)."""
    limit = size if data_end is None else data_end
    out = Salvage()
    decompressor = zstandard.ZstdDecompressor()
    lost: list[tuple[int, int]] = []
    # Per chunk read or lost, in file order: its messages, or None for a lost range.
    pieces: list[list[tuple[int, int, bytes]] | None] = []
    pos = 8
    while pos + _RECORD.size <= limit:
        opcode, n = _RECORD.unpack_from(view, pos)
        end = pos + _RECORD.size + n
        if opcode == 0 or opcode > _MAX_OPCODE or end > limit:
            resume = _next_chunk(view, pos + 1, limit)
            lost.append((pos, limit if resume is None else resume))
            pieces.append(None)
            if resume is None:
                break
            pos = resume
            continue
        body = memoryview(view)[pos + _RECORD.size:end]
        if opcode == Opcode.CHUNK:
            raw = _chunk_records(body, decompressor)
            if raw is None:
                lost.append((pos, end))
                pieces.append(None)
            else:
                pieces.append(_read_chunk(raw, out))
        elif opcode == Opcode.METADATA:
            try:
                name, p = _string(body, 0)
                out.metadata[name], _ = _string_map(body, p)
            except (struct.error, UnicodeDecodeError):
                pass   # a damaged metadata record: the flight's description is lost
        elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
            break
        pos = end
    # Lost time: between the neighbouring pieces' messages.
    ranges, k = [], 0
    for i, piece in enumerate(pieces):
        if piece is not None:
            out.messages.extend(piece)
            continue
        before = next((p[-1][1] for p in reversed(pieces[:i]) if p), None)
        after = next((p[0][1] for p in pieces[i + 1:] if p), None)
        ranges.append(LostRange(lost[k][0], lost[k][1], before, after))
        k += 1
    out.lost = ranges
    return out
