"""Frame encoding with pymavlink's generated code: sequence numbers and signing."""

from __future__ import annotations

import struct
import time
from typing import Callable

from fastcrc.crc16 import mcrf4xx

from link.dialect import statefly as mavlink
from link.signing import SigningKey, signing_timestamp

#: MAVLink v2 header: STX, payload length, incompat flags, compat flags, sequence, system,
#: component, message id (24 bits, little-endian: 16 + 8).
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class _Packing:
    """How to lay out one message type's payload, taken once from its generated class."""

    __slots__ = ("crc_extra", "msgid", "pack", "wire_order")

    def __init__(self, cls: type) -> None:
        self.msgid = cls.id
        self.crc_extra = bytes([cls.crc_extra])
        self.pack = cls.unpacker.pack
        # The constructor takes the fields in the XML's order; the payload is in
        # pymavlink's wire order (largest types first).
        order = [cls.fieldnames.index(name) for name in cls.ordered_fieldnames]
        self.wire_order = None if order == list(range(len(order))) else order


def _plain_fields(cls: type) -> bool:
    """Scalar fields only: no arrays or strings, which pymavlink converts while packing."""
    return sum(cls.lengths) == len(cls.lengths) and "char" not in cls.fieldtypes


class Encoder:
    """Packs messages of the dialect for one source (system id, component id).

    Build messages with the generated factories on :attr:`mav`
    (``encoder.mav.statefly_state_encode(...)``) and turn them into bytes with
    :meth:`encode`, or give the field values straight to :meth:`encode_values`. With a key,
    every frame is signed; its timestamp is the larger of the clock's and the previous
    frame's plus one tick, so timestamps never repeat or go back even if the clock does.
    ``unix_time_ns`` is the wall clock on real links and a fixed epoch plus simulated time
    in lockstep runs (deterministic signatures).
    """

    def __init__(self, system_id: int, component_id: int, key: SigningKey | None = None,
                 unix_time_ns: Callable[[], int] = time.time_ns) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._unix_time_ns = unix_time_ns
        self._packings: dict[type, _Packing | None] = {}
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

    def encode_values(self, cls: type, values: tuple) -> bytes:
        """The frame that ``encode(cls(*values))`` gives (``values`` in the order of the
        generated constructor), packed here without building pymavlink's message object
        — a fraction of the cost, for messages sent at 100 Hz. Signed frames, and messages
        with array or string fields, take pymavlink's path."""
        packing = self._packings.get(cls, False)
        if packing is False:
            packing = self._packings[cls] = _Packing(cls) if _plain_fields(cls) else None
        mav = self.mav
        if packing is None or mav.signing.sign_outgoing:
            return self.encode(cls(*values))
        order = packing.wire_order
        payload = packing.pack(*(values if order is None else [values[i] for i in order]))
        # MAVLink 2 drops the payload's trailing zero bytes, keeping at least one.
        payload = payload.rstrip(b"\0") or b"\0"
        msgid = packing.msgid
        header = _HEADER.pack(0xFD, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                              msgid & 0xFFFF, msgid >> 16)
        body = header[1:] + payload
        crc = mcrf4xx(packing.crc_extra, mcrf4xx(body))
        mav.seq = (mav.seq + 1) % 256
        return header[:1] + body + _CRC.pack(crc)
