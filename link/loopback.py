"""The loopback test behind ``linktest loopback``: frames of every type out and back in.

What goes out is compared with what comes back, frame by frame: a frame that comes back
byte-identical is *received*; one that passed every check but differs from what was sent
is *corrupt-accepted* (the number that must stay zero); one that never comes back is
*lost*.

URLs: ``sim://`` is the simulated wire (timing and every fault modelled, latency and
throughput in simulated time); ``pty`` is a pseudo-terminal pair in this process;
anything else is a pyserial URL or device that must loop TX back to RX (``loop://``, a
jumper on ``/dev/ttyUSB0``, an echo server behind ``socket://``). On those real
transports bit errors, bursts and drops are injected in software on the bytes sent;
cuts and extra latency need the simulated wire.
"""

from __future__ import annotations

import bisect
import time
from collections import deque
from dataclasses import asdict, dataclass

import numpy as np
from tqdm import tqdm

from link.errors import LinkError
from link.parser import Frame, FrameParser
from link.signing import SignatureVerifier, SigningKey
from link.transport import PtyPair, SerialTransport, url_scheme
from link.vectors import generate_frames
from link.wire import NO_FAULTS, FaultInjector, SimWire, WireFaults

#: How far back in the sent frames a returning frame is looked for.
MATCH_WINDOW = 1024
DRAIN_IDLE_S = 0.2
DRAIN_MAX_S = 5.0


@dataclass
class LoopbackReport:
    url: str
    baud: int
    time_base: str  # "simulated" or "wall"
    frames_sent: int
    frames_received: int
    corrupt_accepted: int
    lost: int
    bytes_sent: int
    duration_s: float
    throughput_bytes_s: float
    latency_ms_median: float
    latency_ms_p99: float
    wall_s: float
    stats: dict

    def as_dict(self) -> dict:
        return asdict(self)


class _Matcher:
    """Pairs returning frames with the frames sent, in order."""

    def __init__(self) -> None:
        self.pending: deque[tuple[bytes, int]] = deque()
        self.received = 0
        self.corrupt_accepted = 0
        self.lost = 0
        self.latencies_ns: list[int] = []

    def sent(self, raw: bytes, t_ns: int) -> None:
        self.pending.append((raw, t_ns))

    def returned(self, frame: Frame, t_ns: int) -> None:
        pending = self.pending
        window = min(len(pending), MATCH_WINDOW)
        for k in range(window):
            if pending[k][0] == frame.raw:
                self.lost += k
                for _ in range(k):
                    pending.popleft()
                _, t_sent = pending.popleft()
                self.received += 1
                self.latencies_ns.append(t_ns - t_sent)
                return
        self.corrupt_accepted += 1

    def finish(self) -> None:
        self.lost += len(self.pending)
        self.pending.clear()


def run_loopback(url: str, *, baud: int = 115_200, frames: int = 1000,
                 faults: WireFaults = NO_FAULTS, key: SigningKey | None = None,
                 seed: int = 0, progress: bool = True) -> LoopbackReport:
    """Send ``frames`` frames through the loopback at ``url`` and report what came back."""
    if frames <= 0:
        raise LinkError(f"--frames must be positive, got {frames}")
    parser = FrameParser(SignatureVerifier(key) if key else None, require_signed=key is not None)
    matcher = _Matcher()
    vectors = (v.raw for v in generate_frames(frames, seed=seed, key=key))
    bar = tqdm(vectors, total=frames, unit="frame", disable=not progress or None, leave=False)
    wall_start = time.perf_counter()
    if url_scheme(url) == "sim":
        bytes_sent, first_ns, last_ns = _run_sim(bar, parser, matcher, baud, faults, seed)
        time_base = "simulated"
    else:
        if faults.cuts or faults.extra_latency_ns:
            raise LinkError("cuts and extra latency need the simulated wire (sim://)")
        bytes_sent, first_ns, last_ns = _run_real(url, bar, parser, matcher, baud, faults, seed)
        time_base = "wall"
    wall_s = time.perf_counter() - wall_start
    matcher.finish()
    duration_s = max(last_ns - first_ns, 1) / 1e9
    latencies = np.array(matcher.latencies_ns, dtype=np.float64) / 1e6
    return LoopbackReport(
        url=url, baud=baud, time_base=time_base, frames_sent=frames,
        frames_received=matcher.received, corrupt_accepted=matcher.corrupt_accepted,
        lost=matcher.lost, bytes_sent=bytes_sent, duration_s=duration_s,
        throughput_bytes_s=bytes_sent / duration_s,
        latency_ms_median=float(np.median(latencies)) if latencies.size else float("nan"),
        latency_ms_p99=float(np.percentile(latencies, 99)) if latencies.size else float("nan"),
        wall_s=wall_s, stats=parser.stats.as_dict())


def _run_sim(vectors, parser: FrameParser, matcher: _Matcher, baud: int,
             faults: WireFaults, seed: int) -> tuple[int, int, int]:
    wire = SimWire(baud, faults, seed)
    arrivals = _ArrivalTimes()
    bytes_sent = 0
    last_ns = 0

    def collect() -> None:
        nonlocal last_ns
        for times, data in wire.b.read_timed():
            arrivals.add(times)
            last_ns = max(last_ns, int(times[-1]))
            for frame in parser.feed(data):
                matcher.returned(frame, arrivals.of_byte(frame.offset + len(frame.raw) - 1))

    for raw in vectors:
        matcher.sent(raw, wire.now_ns)
        wire.a.write(raw)
        bytes_sent += len(raw)
        wire.advance_to(wire.now_ns + wire.byte_time_ns(len(raw)))
        collect()
    while (next_ns := wire.b.next_arrival_ns()) is not None:
        wire.advance_to(max(wire.now_ns, next_ns))
        collect()
    for frame in parser.finish():
        matcher.returned(frame, last_ns)
    return bytes_sent, 0, last_ns


class _ArrivalTimes:
    """Arrival time of every received byte, by stream offset."""

    def __init__(self) -> None:
        self._starts: list[int] = []
        self._times: list[np.ndarray] = []
        self._total = 0

    def add(self, times: np.ndarray) -> None:
        self._starts.append(self._total)
        self._times.append(times)
        self._total += len(times)

    def of_byte(self, offset: int) -> int:
        i = bisect.bisect_right(self._starts, offset) - 1
        return int(self._times[i][offset - self._starts[i]])


def _run_real(url: str, vectors, parser: FrameParser, matcher: _Matcher, baud: int,
              faults: WireFaults, seed: int) -> tuple[int, int, int]:
    pty = None
    if url_scheme(url) == "pty" or url == "pty":
        pty = PtyPair()
        tx, rx = pty.master, pty.slave()
    else:
        tx = rx = SerialTransport(url, baud)
    injector = FaultInjector(faults, np.random.default_rng(seed))
    now = time.monotonic_ns
    first_ns = now()
    last_ns = first_ns
    bytes_sent = 0

    def collect(timeout_s: float) -> bool:
        nonlocal last_ns
        data = rx.read(timeout_s)
        if not data:
            return False
        t = now()
        last_ns = t
        for frame in parser.feed(data):
            matcher.returned(frame, t)
        return True

    try:
        for raw in vectors:
            matcher.sent(raw, now())
            travelled, keep = injector.corrupt(raw)
            tx.write(travelled[keep].tobytes())
            bytes_sent += len(raw)
            collect(0.0)
        drain_until = time.monotonic() + DRAIN_MAX_S
        while matcher.pending and time.monotonic() < drain_until and collect(DRAIN_IDLE_S):
            pass
        for frame in parser.finish():
            matcher.returned(frame, now())
    finally:
        tx.close()
        if rx is not tx:
            rx.close()
        if pty is not None:
            pty.close()
    return bytes_sent, first_ns, last_ns
