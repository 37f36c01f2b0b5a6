"""The camera channel: how frames (and, in lockstep, the UART's bytes) reach the perception
node, and how its link output comes back.

It stands for the AI-deck's camera interface (CPI) plus, in lockstep, the timing of the
UART: the world owns the simulated wire, so it hands the node the bytes that arrived at the
GAP8's UART together with their arrival time, and the node hands back what it writes with
the simulated time it writes it. Nothing else crosses between the processes. Importable
without torch: the world uses it too.

Wire format, little-endian, over any byte stream (a pipe, a Unix socket)::

    kind  u8 | length u32 | t_ns i64 | payload (length bytes)

========  ===========  ==================================================================
kind      direction    payload; t_ns
========  ===========  ==================================================================
RESET     world → node JSON :class:`NodeConfig` fields; start of a flight (t_ns 0)
READY     node → world JSON ``{"model", "state_size", "latency_ns", "int8"}``; answer to RESET
ERROR     node → world UTF-8 one-line message; the node exits after sending it
LINK      world → node bytes that arrived at the GAP8's UART; t_ns: they arrived by then
FRAME     world → node seq u32, rows u16, cols u16, rows × cols uint8 pixels; t_ns = capture
OUTPUT    node → world answer to every FRAME: accepted u8, then repeated
                       (t_ns i64, length u32, bytes): link writes due at t_ns (sim time)
========  ===========  ==================================================================
"""

from __future__ import annotations

import json
import struct
from dataclasses import asdict, dataclass
from typing import BinaryIO, NamedTuple

import numpy as np

RESET, READY, ERROR, LINK, FRAME, OUTPUT = range(1, 7)
_HEADER = struct.Struct("<BIq")
_FRAME_HEADER = struct.Struct("<IHH")
_WRITE_HEADER = struct.Struct("<qI")
#: The GAP8's inference time per frame (docs/reference.md §1: 20.8 ms, 48 frames/s).
GAP8_LATENCY_MS = 20.8


class ChannelClosed(EOFError):
    """The other process closed the channel (or died)."""


@dataclass(frozen=True)
class NodeConfig:
    """What the node runs for one flight.

    ``model``: a shipped name (``stateful`` = ``mlp``, ``stateless``), a run directory or a
    model file; ``int8``: run its 8-bit quantised version, as the GAP8 does (the default:
    0.2-0.3 ms a frame here against 0.6 ms in float, within 0.001 R² of it); ``latency_ms``: the modelled inference time of one frame; ``jitter_ms``:
    standard deviation of a Gaussian whose absolute value is added to it, drawn from a
    generator seeded by ``seed``."""

    model: str = "stateful"
    int8: bool = True
    latency_ms: float = GAP8_LATENCY_MS
    jitter_ms: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.latency_ms > 0.0:
            raise ValueError(f"latency_ms must be positive, got {self.latency_ms}")
        if not self.jitter_ms >= 0.0:
            raise ValueError(f"jitter_ms must be >= 0, got {self.jitter_ms}")


class Message(NamedTuple):
    kind: int
    t_ns: int
    payload: bytes


class Channel:
    """Length-prefixed messages over a pair of binary streams (unbuffered writes are
    flushed per message)."""

    def __init__(self, reader: BinaryIO, writer: BinaryIO) -> None:
        self._reader = reader
        self._writer = writer

    def send(self, kind: int, t_ns: int, payload: bytes = b"") -> None:
        self._write(_message(kind, t_ns, payload))

    def _write(self, data: bytes) -> None:
        try:
            self._writer.write(data)
            self._writer.flush()
        except (BrokenPipeError, ConnectionError, ValueError) as exc:
            raise ChannelClosed(str(exc)) from None

    def receive(self) -> Message:
        head = self._read_exact(_HEADER.size)
        kind, length, t_ns = _HEADER.unpack(head)
        return Message(kind, t_ns, self._read_exact(length))

    def _read_exact(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            try:
                chunk = self._reader.read(n - len(data))
            except (ConnectionError, ValueError) as exc:
                raise ChannelClosed(str(exc)) from None
            if not chunk:
                raise ChannelClosed("channel closed")
            data += chunk
        return data

    # -- typed payloads ------------------------------------------------------------------

    def send_reset(self, config: NodeConfig) -> None:
        self.send(RESET, 0, json.dumps(asdict(config)).encode())

    def send_frame(self, t_ns: int, seq: int, frame: np.ndarray, link: bytes = b"") -> None:
        """A FRAME, preceded by a LINK message with ``link`` if given: the link bytes that
        arrived before the frame, in the same write (one wake-up of the reader, not two)."""
        rows, cols = frame.shape
        pixels = _FRAME_HEADER.pack(seq, rows, cols) + np.ascontiguousarray(frame, np.uint8).tobytes()
        self._write((_message(LINK, t_ns, link) if link else b"")
                    + _message(FRAME, t_ns, pixels))

    def send_output(self, t_ns: int, accepted: bool, writes: list[tuple[int, bytes]]) -> None:
        self.send(OUTPUT, t_ns, bytes([accepted]) + b"".join(
            _WRITE_HEADER.pack(t, len(data)) + data for t, data in writes))


def _message(kind: int, t_ns: int, payload: bytes) -> bytes:
    return _HEADER.pack(kind, len(payload), t_ns) + payload


def decode_frame(payload: bytes) -> tuple[int, np.ndarray]:
    """``(seq, frame)`` of a FRAME payload; ValueError if it is malformed."""
    if len(payload) < _FRAME_HEADER.size:
        raise ValueError("truncated frame header")
    seq, rows, cols = _FRAME_HEADER.unpack_from(payload)
    pixels = payload[_FRAME_HEADER.size:]
    if len(pixels) != rows * cols:
        raise ValueError(f"frame of {rows}×{cols} carries {len(pixels)} bytes")
    return seq, np.frombuffer(pixels, np.uint8).reshape(rows, cols)


def decode_output(payload: bytes) -> tuple[bool, list[tuple[int, bytes]]]:
    """``(accepted, [(t_ns, bytes), ...])`` of an OUTPUT payload."""
    accepted = bool(payload[0])
    writes, offset = [], 1
    while offset < len(payload):
        t_ns, length = _WRITE_HEADER.unpack_from(payload, offset)
        offset += _WRITE_HEADER.size
        writes.append((t_ns, payload[offset:offset + length]))
        offset += length
    return accepted, writes


def decode_config(payload: bytes) -> NodeConfig:
    """The :class:`NodeConfig` of a RESET payload; ValueError if it is not one."""
    try:
        return NodeConfig(**json.loads(payload))
    except (TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f"bad node configuration: {exc}") from None
