"""Fingerprints of a flight log's content, to tell whether a change altered a flight.

``log_digest`` hashes every message of an MCAP log per topic (its topic, log time and
bytes, in log-time order); the metadata (which carries the git revision and the command)
is left out, so the same flight flown from two revisions has the same digest exactly when
every message is the same. Flights are bit-identical only on one machine with one set of
libraries (kernels differ between CPUs), so a recorded digest is filed under
``machine_fingerprint()``.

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


def machine_fingerprint() -> str:
    """The CPU (model and feature flags), the Python and the flight libraries' versions,
    hashed: two machines with the same fingerprint fly a seed to the same log."""
    cpu = platform.processor()
    try:
        info = Path("/proc/cpuinfo").read_text()
        cpu = next((line for line in info.splitlines() if line.startswith("model name")), cpu)
        cpu += next((line for line in info.splitlines() if line.startswith("flags")), "")
    except OSError:
        pass
    versions = []
    for name in FLIGHT_LIBRARIES:
        try:
            versions.append(f"{name}={importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            versions.append(f"{name}=absent")
    text = "\n".join([platform.machine(), cpu, platform.python_version(), *versions])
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
