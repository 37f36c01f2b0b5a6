"""The link as a logic analyser sees it: wire ends whose received bytes are kept, with
their arrival times, for ``/link/raw`` (written by :mod:`sitl.worldlog`)."""

from __future__ import annotations

from link.wire import WireEnd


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
