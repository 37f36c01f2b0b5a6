"""``linktest bench``: this parser against pymavlink's ``parse_buffer``, side by side.

Both decode the same generated stream, fed in the same 4096-byte chunks (what a serial
read returns), alternating runs so machine noise hits both alike; the median of the runs
is reported. Then both decode the same corrupted copy of the stream: corruption events
alternate between a flipped bit inside a frame and a false start (0xFD claiming a
200-byte payload) inserted between frames, one event every ``spacing`` frames, and each
parser's frames lost per event are counted (a frame counts only if it comes back
byte-identical).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import asdict, dataclass

import numpy as np

from link.dialect import statefly as mavlink
from link.parser import Frame, FrameParser
from link.vectors import generate_frames

CHUNK = 4096
FALSE_START = bytes([0xFD, 200, 0x00])  # STX, 200-byte payload, no flags


@dataclass
class BenchResult:
    frames: int
    stream_bytes: int
    repeats: int
    ours_mb_s: float
    ours_objects_mb_s: float
    pymavlink_mb_s: float
    ratio: float
    objects_ratio: float
    corruption_events: int
    lost_per_corruption_ours: float
    lost_per_corruption_pymavlink: float

    def as_dict(self) -> dict:
        return asdict(self)


def _chunks(stream: bytes) -> list[bytes]:
    return [stream[i:i + CHUNK] for i in range(0, len(stream), CHUNK)]


def _parse(chunks: list[bytes]) -> list[Frame]:
    parser = FrameParser()
    frames = []
    for chunk in chunks:
        frames.extend(parser.feed(chunk))
    frames.extend(parser.finish())
    return frames


def decode_ours(chunks: list[bytes]) -> list[bytes]:
    return [f.raw for f in _parse(chunks)]


def decode_ours_objects(chunks: list[bytes]) -> list[bytes]:
    """As :func:`decode_ours`, also building every pymavlink message object."""
    return [bytes(f.message.get_msgbuf()) for f in _parse(chunks)]


def decode_pymavlink(chunks: list[bytes]) -> list[bytes]:
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True  # report bad data instead of raising, as a link must
    frames = []
    for chunk in chunks:
        for message in mav.parse_buffer(chunk) or ():
            if not isinstance(message, mavlink.MAVLink_bad_data):
                frames.append(bytes(message.get_msgbuf()))
    return frames


def corrupt_stream(frames: list[bytes], spacing: int, rng: np.random.Generator) -> tuple[bytes, int]:
    """The stream with one corruption event every ``spacing`` frames; returns it and the
    number of events."""
    out = []
    events = 0
    for i, raw in enumerate(frames):
        if i % spacing == spacing // 2:
            if events % 2 == 0:
                damaged = bytearray(raw)
                bit = int(rng.integers(len(raw) * 8))
                damaged[bit >> 3] ^= 1 << (bit & 7)
                raw = bytes(damaged)
            else:
                out.append(FALSE_START)
            events += 1
        out.append(raw)
    return b"".join(out), events


def _lost_per_event(decoded: list[bytes], originals: list[bytes], events: int) -> float:
    original = set(originals)
    intact = sum(1 for raw in decoded if raw in original)
    return (len(originals) - intact) / events


def run_bench(frames: int = 20_000, repeats: int = 5, spacing: int = 50, seed: int = 0) -> BenchResult:
    originals = [v.raw for v in generate_frames(frames, seed=seed)]
    stream = b"".join(originals)
    chunks = _chunks(stream)
    decoders = {"ours": decode_ours, "ours_objects": decode_ours_objects,
                "pymavlink": decode_pymavlink}
    times: dict[str, list[float]] = {name: [] for name in decoders}
    for _ in range(repeats):
        for name, decode in decoders.items():
            start = time.perf_counter()
            decoded = decode(chunks)
            times[name].append(time.perf_counter() - start)
            if len(decoded) != frames:
                raise RuntimeError(f"{name} decoded {len(decoded)} of {frames} clean frames")
    mb_s = {name: len(stream) / statistics.median(t) / 1e6 for name, t in times.items()}
    corrupted, events = corrupt_stream(originals, spacing, np.random.default_rng(seed))
    corrupted_chunks = _chunks(corrupted)
    return BenchResult(
        frames=frames, stream_bytes=len(stream), repeats=repeats,
        ours_mb_s=mb_s["ours"], ours_objects_mb_s=mb_s["ours_objects"],
        pymavlink_mb_s=mb_s["pymavlink"], ratio=mb_s["ours"] / mb_s["pymavlink"],
        objects_ratio=mb_s["ours_objects"] / mb_s["pymavlink"],
        corruption_events=events,
        lost_per_corruption_ours=_lost_per_event(decode_ours(corrupted_chunks), originals, events),
        lost_per_corruption_pymavlink=_lost_per_event(decode_pymavlink(corrupted_chunks), originals, events))


def format_table(r: BenchResult) -> str:
    w = 44
    lines = [
        f"linktest bench: {r.frames} frames ({r.stream_bytes:,} bytes) in {CHUNK}-byte chunks, "
        f"median of {r.repeats} runs each",
        f"{'':{w}}{'ours':>8}{'pymavlink':>11}{'ratio':>8}",
        f"{'decode MB/s (frames checked, fields unpacked)':{w}}{r.ours_mb_s:>8.2f}"
        f"{r.pymavlink_mb_s:>11.2f}{r.ratio:>7.2f}x",
        f"{'decode MB/s (also pymavlink message objects)':{w}}{r.ours_objects_mb_s:>8.2f}"
        f"{r.pymavlink_mb_s:>11.2f}{r.objects_ratio:>7.2f}x",
        f"{'frames lost per corruption event':{w}}{r.lost_per_corruption_ours:>8.2f}"
        f"{r.lost_per_corruption_pymavlink:>11.2f}",
        f"({r.corruption_events} corruption events: bit flips and false 0xFD starts, alternating;"
        f" pymavlink: parse_buffer, robust_parsing)",
    ]
    return "\n".join(lines)
