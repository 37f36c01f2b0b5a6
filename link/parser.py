"""A resyncing MAVLink v2 stream parser.

Frames are found by scanning for the 0xFD start byte and checked by length, known message
id, CRC-16/MCRF4XX with the message's CRC_EXTRA, and (when a key is configured) the
signature. When a candidate fails any check the parser rescans from the byte *after*
its 0xFD, so a false start byte that claims a long payload costs nothing but itself: the
good frames it seemed to cover are still found. pymavlink's parser instead skips the
claimed length, losing every frame inside it.

Decisions depend only on the bytes, never on how they were chunked: feeding a stream
byte by byte or all at once yields the same frames and the same statistics. A candidate
is decided as soon as all the bytes it claims have arrived; :meth:`FrameParser.finish`
settles the ones still waiting at the end of a stream.

MAVLink v1 frames (0xFE) are not part of this link and are discarded as noise.
"""

from __future__ import annotations

from dataclasses import dataclass

from fastcrc.crc16 import mcrf4xx

from link.dialect import statefly as mavlink
from link.signing import SIGNATURE_BLOCK_LEN, SignatureVerifier
from link.stats import LinkStats

STX = 0xFD
HEADER_LEN = 10
CRC_LEN = 2
IFLAG_SIGNED = 0x01
MAX_FRAME_LEN = HEADER_LEN + 255 + CRC_LEN + SIGNATURE_BLOCK_LEN


@dataclass(slots=True)
class Frame:
    """One accepted frame: the pymavlink message and where it was in the stream."""

    message: mavlink.MAVLink_message
    offset: int  # stream offset of the frame's 0xFD, in bytes
    raw: bytes   # the frame exactly as received, signature included

    @property
    def name(self) -> str:
        return self.message.msgname

    @property
    def msgid(self) -> int:
        return self.message._header.msgId

    @property
    def seq(self) -> int:
        return self.message._header.seq

    @property
    def system_id(self) -> int:
        return self.message._header.srcSystem

    @property
    def component_id(self) -> int:
        return self.message._header.srcComponent

    @property
    def signed(self) -> bool:
        return bool(self.raw[2] & IFLAG_SIGNED)

    def fields(self) -> dict:
        """Field values by name, in the dialect's field order."""
        return {name: getattr(self.message, name) for name in self.message.fieldnames}


class _MessageType:
    """Decoding recipe for one message id, built once from the generated class."""

    __slots__ = ("cls", "crc_extra", "size", "unpack", "order", "simple")

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.crc_extra = bytes([cls.crc_extra])
        self.size = cls.unpacker.size
        self.unpack = cls.unpacker.unpack
        identity = list(range(len(cls.orders)))
        self.order = None if cls.orders == identity else cls.orders
        # Arrays and strings take pymavlink's own (slower, general) decode path.
        self.simple = sum(cls.lengths) == len(cls.lengths) and "char" not in cls.fieldtypes


class FrameParser:
    """Incremental parser: :meth:`feed` bytes in any chunking, get accepted frames out.

    With a ``verifier``, signed frames must carry a valid, fresh signature; with
    ``require_signed`` unsigned frames are rejected too. Without a verifier, signed frames
    are accepted on their CRC alone.
    """

    def __init__(self, verifier: SignatureVerifier | None = None,
                 require_signed: bool = False) -> None:
        if require_signed and verifier is None:
            raise ValueError("require_signed needs a signature verifier")
        self.stats = LinkStats()
        self._verifier = verifier
        self._require_signed = require_signed
        self._types = {msgid: _MessageType(cls) for msgid, cls in mavlink.mavlink_map.items()}
        self._fallback = mavlink.MAVLink(None)
        self._buf = bytearray()
        self._consumed = 0  # stream offset of self._buf[0]
        self._last_seq: dict[tuple[int, int], int] = {}

    def feed(self, data: bytes) -> list[Frame]:
        """Add received bytes; return the frames they completed, in stream order."""
        self._buf += data
        return self._scan(final=False)

    def finish(self) -> list[Frame]:
        """End of stream: decide every candidate still waiting for bytes (each is now
        truncated and rejected), returning the frames found after them."""
        return self._scan(final=True)

    def _scan(self, final: bool) -> list[Frame]:
        buf = self._buf
        stats = self.stats
        types = self._types
        verifier = self._verifier
        out: list[Frame] = []
        n = len(buf)
        pos = 0
        while True:
            start = buf.find(STX, pos)
            if start < 0:
                stats.bytes_discarded += n - pos
                pos = n
                break
            stats.bytes_discarded += start - pos
            pos = start
            if n - start < HEADER_LEN:
                if final:
                    pos = self._reject(start)
                    continue
                break
            payload_len = buf[start + 1]
            flags = buf[start + 2]
            if flags & ~IFLAG_SIGNED:
                pos = self._reject(start)
                continue
            signed = flags & IFLAG_SIGNED
            crc_at = start + HEADER_LEN + payload_len
            end = crc_at + CRC_LEN + (SIGNATURE_BLOCK_LEN if signed else 0)
            if end > n:
                if final:
                    pos = self._reject(start)
                    continue
                break
            msgid = buf[start + 7] | buf[start + 8] << 8 | buf[start + 9] << 16
            mtype = types.get(msgid)
            if mtype is None:
                stats.unknown_ids += 1
                pos = self._reject(start)
                continue
            crc = mcrf4xx(mtype.crc_extra, mcrf4xx(buf[start + 1:crc_at]))
            if crc != buf[crc_at] | buf[crc_at + 1] << 8:
                stats.crc_errors += 1
                pos = self._reject(start)
                continue
            raw = bytes(buf[start:end])
            system_id = raw[5]
            component_id = raw[6]
            if (signed and verifier is not None and not verifier.check(raw, system_id, component_id)) \
                    or (not signed and self._require_signed):
                # A real frame (its CRC holds) that we refuse: skip it whole.
                stats.signature_rejects += 1
                stats.bytes_discarded += end - start
                pos = end
                continue
            message = self._decode(mtype, raw, payload_len)
            out.append(Frame(message, self._consumed + start, raw))
            stats.frames_ok += 1
            source = (system_id, component_id)
            last = self._last_seq.get(source)
            if last is not None:
                stats.seq_gaps += (raw[4] - last - 1) & 0xFF
            self._last_seq[source] = raw[4]
            pos = end
        del buf[:pos]
        self._consumed += pos
        return out

    def _reject(self, start: int) -> int:
        """Give up the candidate at ``start``: drop its 0xFD and rescan after it."""
        self.stats.resyncs += 1
        self.stats.bytes_discarded += 1
        return start + 1

    def _decode(self, mtype: _MessageType, raw: bytes, payload_len: int) -> mavlink.MAVLink_message:
        if not mtype.simple:
            return self._fallback.decode(bytearray(raw))
        payload = raw[HEADER_LEN:HEADER_LEN + payload_len]
        size = mtype.size
        if payload_len < size:
            # MAVLink v2 truncates trailing zero bytes of the payload.
            payload += bytes(size - payload_len)
        elif payload_len > size:
            payload = payload[:size]  # extension fields this dialect does not know
        values = mtype.unpack(payload)
        if mtype.order is not None:
            values = [values[i] for i in mtype.order]
        message = mtype.cls(*values)
        message._header = mavlink.MAVLink_header(
            raw[7] | raw[8] << 8 | raw[9] << 16, raw[2], raw[3], payload_len, raw[4], raw[5], raw[6])
        message._msgbuf = bytearray(raw)
        message._payload = raw[HEADER_LEN:HEADER_LEN + payload_len]
        message._crc = raw[HEADER_LEN + payload_len] | raw[HEADER_LEN + payload_len + 1] << 8
        if raw[2] & IFLAG_SIGNED:
            message._signed = True
            message._link_id = raw[-13]
        return message
