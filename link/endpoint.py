"""One end of the STM32 <-> GAP8 link over any byte transport."""

from __future__ import annotations

import time
from typing import Callable

from link.dialect import statefly as mavlink
from link.encoder import Encoder
from link.health import DEFAULT_LINK_TIMEOUT_NS, LinkHealth
from link.parser import Frame, FrameParser
from link.signing import SignatureVerifier, SigningKey
from link.stats import LinkStats
from link.transport import Transport


def heartbeat(mav: mavlink.MAVLink) -> mavlink.MAVLink_message:
    """The HEARTBEAT both processors send once a second (an onboard computer, active)."""
    return mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)


class Endpoint:
    """Sends and receives dialect frames on a transport, with statistics and health.

    ``clock`` gives the monotonic time (ns) that link health is judged by: the wall clock
    on real ports, simulated time in the SITL. With a ``key`` every outgoing frame is
    signed and, unless ``require_signed`` is False, only correctly signed fresh frames are
    accepted.
    """

    def __init__(self, transport: Transport, *, system_id: int, component_id: int,
                 key: SigningKey | None = None, require_signed: bool | None = None,
                 link_timeout_ns: int = DEFAULT_LINK_TIMEOUT_NS,
                 clock: Callable[[], int] = time.monotonic_ns,
                 unix_time_ns: Callable[[], int] = time.time_ns) -> None:
        self.transport = transport
        self._encoder = Encoder(system_id, component_id, key, unix_time_ns)
        require = key is not None if require_signed is None else require_signed
        verifier = SignatureVerifier(key) if key is not None else None
        self._parser = FrameParser(verifier, require_signed=require)
        self.health = LinkHealth(link_timeout_ns)
        self._clock = clock

    @property
    def mav(self) -> mavlink.MAVLink:
        """The generated message factories (``endpoint.mav.heartbeat_encode(...)``)."""
        return self._encoder.mav

    @property
    def stats(self) -> LinkStats:
        return self._parser.stats

    def send(self, message: mavlink.MAVLink_message) -> bytes:
        """Encode and write one message; return the frame's bytes."""
        frame = self._encoder.encode(message)
        self.transport.write(frame)
        return frame

    def send_values(self, cls: type, *values: object) -> bytes:
        """``send(cls(*values))`` without building the message object (for messages sent
        at controller rates, ``link.encoder.Encoder.encode_values``)."""
        frame = self._encoder.encode_values(cls, values)
        self.transport.write(frame)
        return frame

    def send_heartbeat(self) -> bytes:
        return self.send(heartbeat(self.mav))

    def receive(self, data: bytes) -> list[Frame]:
        """Parse bytes obtained elsewhere (e.g. a timed read of the simulated wire)."""
        frames = self._parser.feed(data)
        if frames:
            self.health.frame_received(self._clock())
        return frames

    def poll(self, timeout_s: float = 0.0) -> list[Frame]:
        """Read what the transport has (waiting at most ``timeout_s``) and parse it."""
        return self.receive(self.transport.read(timeout_s))

    def is_up(self) -> bool:
        return self.health.is_up(self._clock())

    def close(self) -> None:
        self.transport.close()
