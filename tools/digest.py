"""Fingerprints of a flight log's content, to tell whether a change altered a flight.

``log_digest`` hashes every message of an MCAP log per topic (its topic, log time and
bytes, in log-time order); the metadata (which carries the git revision and the command)
is left out, so the same flight flown from two revisions has the same digest exactly when
every message is the same. Flights are bit-identical only on one machine with one set of
libraries: a recorded digest is filed under ``machine_fingerprint()``, a hash of what
still changes flights between machines (:func:`machine_key`: the architecture, AVX2, the
Python and the libraries; not the CPU model, since the node pins its kernels to AVX2).

    python -m tools.digest LOG.mcap [LOG.mcap ...]     # one JSON object per log
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
import sys
from pathlib import Path

from log.reader import FlightLog, LogError, open_log

#: Libraries whose kernels a flight's numbers go through.
FLIGHT_LIBRARIES = ("numpy", "scipy", "torch", "opencv-python-headless", "jsbsim", "filterpy",
                    "numba", "llvmlite")


def log_digest(log: FlightLog) -> dict[str, str]:
    """Topic → sha256 (hex) of its messages; ``"*"`` → the sha256 over all topics."""
    hashes: dict[str, hashlib._Hash] = {}
    total = hashlib.sha256()
    for topic, log_ns, data in log.raw_messages():
        for h in (hashes.setdefault(topic, hashlib.sha256()), total):
            h.update(topic.encode())
            h.update(log_ns.to_bytes(8, "little"))
            h.update(data)
    return {"*": total.hexdigest(), **{t: h.hexdigest() for t, h in sorted(hashes.items())}}


def has_avx2() -> bool:
    """Whether this CPU has AVX2 (``/proc/cpuinfo``'s flags, else numpy's CPU features)."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        info = ""
    flags = next((line for line in info.splitlines() if line.startswith("flags")), None)
    if flags is not None:
        return "avx2" in flags.split(":", 1)[-1].split()
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:   # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_features__ as features
    return bool(features.get("AVX2"))


def machine_key() -> dict[str, str]:
    """What still changes a flight from one machine to another: the CPU architecture,
    whether it has AVX2, the Python and the flight libraries' versions. Not the CPU's model
    or its other features: the node pins torch's kernels to AVX2
    (:mod:`perception.node.isa`) and the rest fly the same bits on any AVX2 CPU
    (docs/results.md §Identical across machines)."""
    key = {"machine": platform.machine(), "avx2": str(has_avx2()),
           "python": platform.python_version()}
    for name in FLIGHT_LIBRARIES:
        try:
            key[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            key[name] = "absent"
    return key


def machine_fingerprint() -> str:
    """:func:`machine_key`, hashed: two machines with the same fingerprint fly a seed to
    the same log."""
    text = "\n".join(f"{k}={v}" for k, v in machine_key().items())
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def main(argv: list[str] | None = None) -> int:
    paths = sys.argv[1:] if argv is None else argv
    if not paths:
        sys.stderr.write("usage: python -m tools.digest LOG.mcap [LOG.mcap ...]\n")
        return 2
    for path in paths:
        try:
            print(json.dumps({"log": path, "digest": log_digest(open_log(path))}))
        except LogError as exc:
            sys.stderr.write(f"tools.digest: error: {exc}\n")
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
