"""Flights are bit-identical: the same seed flies the same log, message for message, and a
change that is not meant to alter flights (a refactoring) leaves the kneel flight as it was.

The second check compares `sitl run --subject kneel` (the stateful CNN in its node) and its
oracle twin with digests recorded in tests/data/flight_digests.json. Flights are identical
across x86-64 machines with AVX2 and one set of libraries (the node pins torch's kernels to
AVX2, perception/node/isa.py), so digests are filed by `tools.digest.machine_fingerprint()`,
a hash of `machine_key()` (architecture, AVX2, Python, the flight libraries' versions; not
the CPU model), and the check runs on any such machine; it skips, naming the key, only
where the architecture, AVX2 or a library version differs from every recorded key. A change that alters flights on purpose (a new renderer, new weights, a new
log topic) records them again, after checking what changed:

    STATEFLY_RECORD_FLIGHT_DIGESTS=1 python -m pytest tests/sitl/test_flight_identity.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from log.reader import open_log
from tools.digest import log_digest, machine_fingerprint, machine_key

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "flight_digests.json"
RECORD_ENV = "STATEFLY_RECORD_FLIGHT_DIGESTS"
FLIGHTS = {"kneel": ["--subject", "kneel"], "kneel-oracle": ["--subject", "kneel", "--model", "oracle"]}


def _fly(args: list[str], out: Path) -> dict[str, str]:
    subprocess.run([sys.executable, "-m", "sitl.cli", "run", *args, "--out", str(out)],
                   check=True, capture_output=True, text=True)
    return log_digest(open_log(out))


@pytest.fixture(scope="module")
def digests(tmp_path_factory) -> dict[str, dict[str, str]]:
    tmp = tmp_path_factory.mktemp("identity")
    return {name: _fly(args, tmp / f"{name}.mcap") for name, args in FLIGHTS.items()}


@pytest.mark.slow
@pytest.mark.process
def test_the_same_seed_flies_the_same_log(digests, tmp_path):
    again = _fly(FLIGHTS["kneel"], tmp_path / "again.mcap")
    assert again == digests["kneel"]
    # Not vacuous: the digest sees a different flight.
    other = _fly(["--scenario", "hover", "--duration", "2"], tmp_path / "hover.mcap")
    assert other["*"] != again["*"]


@pytest.mark.slow
@pytest.mark.process
def test_the_kneel_flight_is_the_recorded_one(digests, record_property):
    fingerprint, key = machine_fingerprint(), machine_key()
    record_property("machine_fingerprint", fingerprint)
    record_property("machine_key", json.dumps(key, sort_keys=True))
    print(f"flight digests keyed by {fingerprint}: {key}")
    recorded = json.loads(REFERENCE.read_text()) if REFERENCE.exists() else {}
    if os.environ.get(RECORD_ENV):
        recorded[fingerprint] = {"flights": {name: " ".join(["sitl run", *args])
                                             for name, args in FLIGHTS.items()},
                                 "key": key, "digests": digests}
        REFERENCE.write_text(json.dumps(recorded, indent=1, sort_keys=True) + "\n")
        pytest.skip(f"recorded the digests of this machine ({fingerprint}: {key}) in "
                    f"{REFERENCE}")
    if fingerprint not in recorded:
        pytest.skip(f"no flight digests recorded for this key ({fingerprint}: {key}): "
                    f"another architecture, no AVX2, or other library versions; record "
                    f"them with {RECORD_ENV}=1")
    expected = recorded[fingerprint]["digests"]
    for name in FLIGHTS:
        changed = sorted(t for t in expected[name].keys() | digests[name].keys()
                         if expected[name].get(t) != digests[name].get(t))
        assert not changed, f"{name}: topics changed: {changed} (key {fingerprint}: {key})"
