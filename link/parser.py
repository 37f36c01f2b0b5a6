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

from fastcrc.crc16 import mcrf4xx

from link.dialect import statefly as mavlink
from link.signing import SIGNATURE_BLOCK_LEN, SignatureVerifier
from link.stats import LinkStats

STX = 0xFD
HEADER_LEN = 10
CRC_LEN = 2
IFLAG_SIGNED = 0x01


class Frame:
    """One accepted frame: its message type, field values and place in the stream.

    Field values are unpacked when the frame is accepted; the pymavlink message object
    (:attr:`message`) is built only when asked for, since building it costs more than
    finding, checking and unpacking the frame together.
    """

    __slots__ = ("msgtype", "values", "offset", "raw", "_message")

    def __init__(self, msgtype: type, values: tuple, offset: int, raw: bytes,
                 message: mavlink.MAVLink_message | None = None) -> None:
        self.msgtype = msgtype  # the generated message class
        self.values = values    # field values in the dialect's field order
        self.offset = offset    # stream offset of the frame's 0xFD, in bytes
        self.raw = raw          # the frame exactly as received, signature included
        self._message = message

    def __repr__(self) -> str:
        return f"Frame({self.name}, seq={self.seq}, offset={self.offset}, {self.fields()})"

    @property
    def name(self) -> str:
        return self.msgtype.msgname

    @property
    def msgid(self) -> int:
        return self.msgtype.id

    @property
    def seq(self) -> int:
        return self.raw[4]

    @property
    def system_id(self) -> int:
        return self.raw[5]

    @property
    def component_id(self) -> int:
        return self.raw[6]

    @property
    def signed(self) -> bool:
        return bool(self.raw[2] & IFLAG_SIGNED)

    @property
    def link_id(self) -> int | None:
        return self.raw[-13] if self.signed else None

    def fields(self) -> dict:
        """Field values by name, in the dialect's field order."""
        return dict(zip(self.msgtype.fieldnames, self.values))

    def __getitem__(self, field: str):
        return self.values[self.msgtype.fieldnames.index(field)]

    @property
    def message(self) -> mavlink.MAVLink_message:
        """The frame as pymavlink's message object (header, CRC, signature set)."""
        if self._message is None:
            self._message = _build_message(self.msgtype, self.values, self.raw)
        return self._message


def _build_message(cls: type, values: tuple, raw: bytes) -> mavlink.MAVLink_message:
    message = cls(*values)
    payload_len = raw[1]
    crc_at = HEADER_LEN + payload_len
    message._header = mavlink.MAVLink_header(
        cls.id, raw[2], raw[3], payload_len, raw[4], raw[5], raw[6])
    message._msgbuf = bytearray(raw)
    message._payload = raw[HEADER_LEN:crc_at]
    message._crc = raw[crc_at] | raw[crc_at + 1] << 8
    if raw[2] & IFLAG_SIGNED:
        message._signed = True
        message._link_id = raw[-13]
    return message


class _MessageType:
    """Decoding recipe for one message id, built once from the generated class."""

    __slots__ = ("cls", "crc_extra", "size", "unpack_from", "order", "simple")

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.crc_extra = bytes([cls.crc_extra])
        self.size = cls.unpacker.size
        self.unpack_from = cls.unpacker.unpack_from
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
        self._rest = b""  # bytes kept from earlier feeds: an undecided candidate
        self._consumed = 0  # stream offset of self._rest[0]
        self._last_seq: dict[tuple[int, int], int] = {}

    def feed(self, data: bytes) -> list[Frame]:
        """Add received bytes; return the frames they completed, in stream order."""
        if not data:
            # Nothing new: what is kept is an undecided candidate (or nothing), and a
            # rescan would decide nothing and count nothing. (Links are polled often.)
            return []
        self._rest += data
        return self._scan(final=False)

    def finish(self) -> list[Frame]:
        """End of stream: decide every candidate still waiting for bytes (each is now
        truncated and rejected), returning the frames found after them."""
        return self._scan(final=True)

    def _scan(self, final: bool) -> list[Frame]:
        buf = self._rest
        view = memoryview(buf)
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
            crc_at = start + HEADER_LEN + payload_len
            end = crc_at + CRC_LEN + (SIGNATURE_BLOCK_LEN if flags else 0)
            if end > n:
                if final:
                    pos = self._reject(start)
                    continue
                break
            mtype = types.get(buf[start + 7] | buf[start + 8] << 8 | buf[start + 9] << 16)
            if mtype is None:
                stats.unknown_ids += 1
                pos = self._reject(start)
                continue
            if mcrf4xx(mtype.crc_extra, mcrf4xx(view[start + 1:crc_at])) \
                    != buf[crc_at] | buf[crc_at + 1] << 8:
                stats.crc_errors += 1
                pos = self._reject(start)
                continue
            raw = buf[start:end]
            if (flags and verifier is not None and not verifier.check(raw, raw[5], raw[6])) \
                    or (not flags and self._require_signed):
                # A real frame (its CRC holds) that we refuse: skip it whole.
                stats.signature_rejects += 1
                stats.bytes_discarded += end - start
                pos = end
                continue
            out.append(self._decode(mtype, raw, payload_len, self._consumed + start))
            stats.frames_ok += 1
            source = raw[5] << 8 | raw[6]
            last = self._last_seq.get(source)
            if last is not None:
                stats.seq_gaps += (raw[4] - last - 1) & 0xFF
            self._last_seq[source] = raw[4]
            pos = end
        view.release()
        self._rest = buf[pos:]
        self._consumed += pos
        return out

    def _reject(self, start: int) -> int:
        """Give up the candidate at ``start``: drop its 0xFD and rescan after it."""
        self.stats.resyncs += 1
        self.stats.bytes_discarded += 1
        return start + 1

    def _decode(self, mtype: _MessageType, raw: bytes, payload_len: int, offset: int) -> Frame:
        if not mtype.simple:
            message = self._fallback.decode(bytearray(raw))
            values = tuple(getattr(message, name) for name in mtype.cls.fieldnames)
            return Frame(mtype.cls, values, offset, raw, message)
        if payload_len >= mtype.size:  # longer: extension fields this dialect lacks
            values = mtype.unpack_from(raw, HEADER_LEN)
        else:  # MAVLink v2 truncates trailing zero bytes of the payload
            values = mtype.unpack_from(raw[HEADER_LEN:HEADER_LEN + payload_len]
                                       + bytes(mtype.size - payload_len))
        if mtype.order is not None:
            values = tuple([values[i] for i in mtype.order])
        return Frame(mtype.cls, values, offset, raw)
