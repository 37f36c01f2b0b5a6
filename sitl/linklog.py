"""The link as a logic analyser sees it: tapped wire ends and the /link/* topics."""

from __future__ import annotations

from link.endpoint import Endpoint
from link.wire import WireEnd
from sitl.flightlog import FlightLogWriter


class TappedEnd:
    """A wire end whose received bytes are also kept for the log (``keep``; without a log
    nothing would take them): each delivery chunk with the arrival time (ns) of its last
    byte."""

    def __init__(self, end: WireEnd, keep: bool = True) -> None:
        self._end = end
        self._keep = keep
        self.chunks: list[tuple[int, bytes]] = []

    def write(self, data: bytes) -> None:
        self._end.write(data)

    def read(self, timeout_s: float = 0.0) -> bytes:
        pieces = self._end.read_chunks()
        if not pieces:
            return b""
        if self._keep:
            self.chunks += pieces
        if len(pieces) == 1:
            return pieces[0][1]
        return b"".join(data for _, data in pieces)

    def close(self) -> None:
        self._end.close()


def write_raw(log: FlightLogWriter, t_ns: int, direction: str, tap: TappedEnd) -> None:
    """/link/raw: the bytes ``tap``'s end received since the last call, with the arrival
    time of each delivery chunk's last byte."""
    if not tap.chunks:
        return
    log.write("/link/raw", t_ns, {
        "direction": direction, "data": b"".join(d for _, d in tap.chunks),
        "chunk_sizes": [len(d) for _, d in tap.chunks],
        "arrival_ns": [arrival for arrival, _ in tap.chunks]})
    tap.chunks.clear()


def write_stats(log: FlightLogWriter, t_ns: int, stm32: Endpoint, gap8: Endpoint,
                poses_rejected: int = 0) -> None:
    """/link/stats: each receiver's counters and health (named by the direction it hears);
    ``poses_rejected``: the STM32's implausible SUBJECT_POSE frames."""
    log.write("/link/stats", t_ns, {
        "gap8_to_stm32": {**stm32.stats.as_dict(), "up": stm32.is_up(),
                          "poses_rejected": poses_rejected},
        "stm32_to_gap8": {**gap8.stats.as_dict(), "up": gap8.is_up()}})
