"""Frame encoding with pymavlink's generated code: sequence numbers and signing."""

from __future__ import annotations

import time
from typing import Callable

from link.dialect import statefly as mavlink
from link.signing import SigningKey, signing_timestamp


class Encoder:
    """Packs messages of the dialect for one source (system id, component id).

    Build messages with the generated factories on :attr:`mav`
    (``encoder.mav.statefly_state_encode(...)``) and turn them into bytes with
    :meth:`encode`. With a key, every frame is signed; its timestamp is the larger of
    the clock's and the previous frame's plus one tick, so timestamps never repeat or go
    back even if the clock does. ``unix_time_ns`` is the wall clock on real links and a
    fixed epoch plus simulated time in lockstep runs (deterministic signatures).
    """

    def __init__(self, system_id: int, component_id: int, key: SigningKey | None = None,
                 unix_time_ns: Callable[[], int] = time.time_ns) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._unix_time_ns = unix_time_ns
        if key is not None:
            self.mav.signing.secret_key = key.secret
            self.mav.signing.link_id = key.link_id
            self.mav.signing.sign_outgoing = True

    def encode(self, message: mavlink.MAVLink_message) -> bytes:
        mav = self.mav
        if mav.signing.sign_outgoing:
            # pymavlink adds one tick after each signed frame; keep up with the clock too.
            mav.signing.timestamp = max(mav.signing.timestamp,
                                        signing_timestamp(self._unix_time_ns()))
        frame = bytes(message.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        return frame
