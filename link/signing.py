"""MAVLink v2 message signing: key files, timestamps and the receive-side check.

Outgoing frames are signed by pymavlink's generated encoder (see
:class:`link.endpoint.Endpoint`); this module holds what pymavlink does not do the way
the link needs it:

* keys come from a file (32 raw bytes, or 64 hex digits) and never appear in a repr or a
  log line;
* the receive check verifies the signature *before* it records the timestamp, so a forged
  frame cannot advance a stream's timestamp (pymavlink records it first), and rejects
  replays per (link id, system, component) stream as the MAVLink signing spec says.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass, field
from pathlib import Path

from link.errors import LinkError

KEY_LEN = 32
SIGNATURE_BLOCK_LEN = 13  # link id (1) + timestamp (6) + signature (6)
#: 2015-01-01T00:00:00Z in Unix nanoseconds: the origin of MAVLink signing timestamps.
SIGNING_EPOCH_UNIX_NS = 1_420_070_400 * 1_000_000_000
#: Signing timestamps count 10 µs ticks.
TICK_NS = 10_000
#: A stream never seen before is accepted only if its timestamp is at most one minute
#: behind the newest timestamp seen on the link (MAVLink signing spec).
NEW_STREAM_TOLERANCE_TICKS = 60 * 100_000


def signing_timestamp(unix_ns: int) -> int:
    """MAVLink signing timestamp (10 µs ticks since 2015-01-01) for a Unix time in ns."""
    return max(0, (unix_ns - SIGNING_EPOCH_UNIX_NS) // TICK_NS)


@dataclass(frozen=True)
class SigningKey:
    """A 32-byte shared secret. Its repr never shows the bytes."""

    secret: bytes = field(repr=False)
    link_id: int = 0

    def __post_init__(self) -> None:
        if len(self.secret) != KEY_LEN:
            raise LinkError(f"signing key must be {KEY_LEN} bytes, got {len(self.secret)}")
        if not 0 <= self.link_id <= 255:
            raise LinkError(f"signing link id must be 0..255, got {self.link_id}")


def load_key(path: str | Path, link_id: int = 0) -> SigningKey:
    """Read a key file: exactly 32 raw bytes, or 64 hex digits (whitespace ignored)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise LinkError(f"signing key file not found: {path}") from None
    except OSError as exc:
        raise LinkError(f"cannot read signing key file {path}: {exc.strerror}") from None
    if len(data) != KEY_LEN:
        text = b"".join(data.split())
        try:
            data = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            raise LinkError(f"signing key file {path} must hold {KEY_LEN} raw bytes "
                            f"or {2 * KEY_LEN} hex digits, found {len(data)} bytes") from None
        if len(data) != KEY_LEN:
            raise LinkError(f"signing key file {path} holds {len(data)} bytes of hex, "
                            f"expected {KEY_LEN}")
    return SigningKey(data, link_id)


class SignatureVerifier:
    """Checks signed frames against one shared key, with replay protection."""

    def __init__(self, key: SigningKey) -> None:
        self._secret = key.secret
        self._stream_timestamps: dict[tuple[int, int, int], int] = {}
        self._newest = 0

    def check(self, frame: bytes, system_id: int, component_id: int) -> bool:
        """True if ``frame`` (a whole signed frame, STX to signature) is authentic and
        newer than the last frame accepted from the same stream."""
        expected = hashlib.sha256(self._secret + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, frame[-6:]):
            return False
        link_id = frame[-13]
        timestamp = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, system_id, component_id)
        last = self._stream_timestamps.get(stream)
        if last is not None:
            if timestamp <= last:
                return False
        elif timestamp + NEW_STREAM_TOLERANCE_TICKS < self._newest:
            return False
        self._stream_timestamps[stream] = timestamp
        self._newest = max(self._newest, timestamp)
        return True
