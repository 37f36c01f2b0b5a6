"""Per-endpoint receive statistics."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class LinkStats:
    """Counters of one receiving endpoint, since it was created.

    ``bytes_discarded`` counts every received byte that did not end up in an accepted
    frame (line noise, false start bytes, rejected frames). ``resyncs`` counts the times
    the parser gave up a candidate frame and rescanned from the byte after its start.
    ``seq_gaps`` is the number of frames lost according to the MAVLink sequence numbers
    of each (system, component) source.
    """

    frames_ok: int = 0
    crc_errors: int = 0
    bytes_discarded: int = 0
    resyncs: int = 0
    signature_rejects: int = 0
    seq_gaps: int = 0
    unknown_ids: int = 0

    def as_dict(self) -> dict[str, int]:
        # The fields are plain ints, so a copy of them is asdict's answer at a twentieth of
        # its cost (it recurses and deep-copies); /link/stats asks for it 20 times a second.
        return dict(vars(self))
