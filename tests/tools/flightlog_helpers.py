"""Shared helpers of the ``flightlog`` tool tests (tests/tools/test_flightlog_*.py,
test_hold.py, test_phase.py): synthetic flight logs with known answers, written with the
flight's own log writer, and the command line run in-process."""

from __future__ import annotations

import csv
import json
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from log.writer import FlightLogWriter
from tools.flightlog import tlog
from tools.flightlog_cli import main

REPO = Path(__file__).resolve().parents[2]
MS = 1_000_000
Q0 = (1.0, 0.0, 0.0, 0.0)
#: docs/reference.md §9: t(0.95, 14), the 90 % interval's quantile for 15 flights (4 digits).
T_095_14 = 1.7613
Pose = tuple[float, float, float, float]


def flight_meta(model: str, scenario: str = "kneel", subject: int = 1, seed: int = 1,
                flight: int | None = None, cnn_enable_s: float = 0.0) -> dict[str, Any]:
    """Metadata of a synthetic flight; by default the CNN is enabled from the start, so
    every frame is in the MAE's ``experiment`` window."""
    meta: dict[str, Any] = {
        "scenario": {"name": scenario, "seed": seed, "subject": {"id": subject,
                                                                  "behaviour": scenario},
                     "mission": {"kind": "follow", "cnn_enable_s": cnn_enable_s}},
        "subject": subject, "model": model, "seed": seed}
    if flight is not None:
        meta["flight"] = flight
    return meta


def write_log(path: Path, meta: dict[str, Any], messages: Sequence[tuple[str, int, dict]],
              **kwargs: Any) -> Path:
    """A flight log of ``(topic, log_time_ns, message)``, written in time order."""
    with FlightLogWriter(path, meta, **kwargs) as log:
        for topic, t_ns, message in sorted(messages, key=lambda m: m[1]):
            log.write(topic, t_ns, message)
    return path


def prediction(capture_ns: int, pose: Sequence[float | None], valid: bool = True,
               model: str = "stateful") -> dict[str, Any]:
    x, y, z, phi = pose
    return {"x": x, "y": y, "z": z, "phi": phi, "capture_time_ns": capture_ns, "model": model,
            "pitch_input": 0.05, "frame_seq": capture_ns // (21 * MS), "valid": valid}


def truth(capture_ns: int, pose: Pose) -> dict[str, Any]:
    x, y, z, phi = pose
    return {"x": x, "y": y, "z": z, "phi": phi, "capture_time_ns": capture_ns}


def constant_error_flight(path: Path, meta: dict[str, Any], error: Pose, frames: int) -> Path:
    """``frames`` predictions, each the truth plus ``error`` (its MAE is |error|)."""
    messages = []
    for i in range(frames):
        capture = (i + 1) * 21 * MS
        pose = (2.0 + 0.1 * i, 0.1, 0.4, 0.2)
        messages.append(("/perception/truth", capture, truth(capture, pose)))
        messages.append(("/perception/prediction", capture + 30 * MS, prediction(
            capture, tuple(p + e for p, e in zip(pose, error)), model=meta["model"])))
    return write_log(path, meta, messages)


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> Any:
    code, out, err = run_cli(capsys, *argv, "--json")
    assert code == 0, err
    return json.loads(out)


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from the PNG's IHDR chunk."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def read_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV file as dicts keyed by its header."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))



def mavutil_messages(path: Path, monkeypatch) -> list[Any]:
    """Every message of a tlog read by pymavlink's mavutil with the StateFly dialect; the
    module-level dialect mavutil keeps is restored afterwards."""
    monkeypatch.setenv("MAVLINK20", "1")
    from pymavlink import mavutil

    monkeypatch.setattr(mavutil, "mavlink", mavutil.mavlink)
    monkeypatch.setattr(mavutil, "current_dialect", mavutil.current_dialect)
    connection = mavutil.mavlink_connection(str(path), dialect=tlog.register_pymavlink_dialect())
    messages = []
    try:
        while (message := connection.recv_match()) is not None:
            messages.append(message)
    finally:
        connection.close()
    return messages

