"""The ``flightlog`` tools on logs written here: synthetic flights with known answers, and
one short real flight (the truth-fed oracle GAP8, so its MAE is ~0)."""

from __future__ import annotations

import base64
import csv
import json
import math
import struct
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from link.dialect import statefly as mavlink
from link.parser import FrameParser
from log import foxglove, schemas
from log.reader import read_messages
from log.schemas import SCHEMAS, TOPICS
from log.writer import FlightLogWriter
from tools.flightlog import tlog
from tools.flightlog_cli import FIGURE_PX, main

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


# --- MAE ----------------------------------------------------------------------------------


@pytest.mark.process
def test_the_experiment_window_scores_from_the_cnn_enable(tmp_path: Path, capsys) -> None:
    # Ten frames 21 ms apart, the CNN enabled at 100 ms: frames 4..9 (84..189 ms... from
    # capture 105 ms) are the experiment. Errors 1.0 before the enable, 0.2 after.
    messages = []
    for i in range(10):
        capture = (i + 1) * 21 * MS
        error = 1.0 if capture < 100 * MS else 0.2
        pose = (2.0, 0.1, 0.4, 0.2)
        messages.append(("/perception/truth", capture, truth(capture, pose)))
        messages.append(("/perception/prediction", capture + 30 * MS, prediction(
            capture, tuple(p + error for p in pose))))
    log = write_log(tmp_path / "w.mcap", flight_meta("stateful", cnn_enable_s=0.1), messages)
    experiment = run_json(capsys, "mae", str(log))["flights"][0]
    whole = run_json(capsys, "mae", str(log), "--window", "whole")["flights"][0]
    assert experiment["n"] == 6 and experiment["mae"]["z"] == pytest.approx(0.2)
    assert whole["n"] == 10 and whole["mae"]["z"] == pytest.approx((4 * 1.0 + 6 * 0.2) / 10)


@pytest.mark.process
def test_mae_of_one_flight_matches_the_hand_computed_values(tmp_path: Path, capsys) -> None:
    truths = {21: (2.0, 0.1, 0.3, 3.1), 42: (2.1, 0.0, 0.2, 0.0), 63: (2.2, -0.1, 0.1, -0.5),
              84: (2.3, 0.2, 0.0, 1.0)}
    predictions = [
        (21, (2.5, 0.0, 0.5, -3.1), True),    # phi error -6.2 rad wraps to 2π − 6.2
        (42, (2.0, 0.3, 0.2, 0.4), True),
        (63, (2.2, -0.1, 0.4, -0.5), True),
        (84, (9.0, 9.0, 9.0, 9.0), False),    # flagged invalid
        (105, (2.4, 0.0, 0.0, 0.0), True),    # no truth for this capture time
        (126, (None, 0.0, 0.0, 0.0), True),   # a null output (NaN on the wire)
    ]
    messages = [("/perception/truth", c * MS, truth(c * MS, p)) for c, p in truths.items()]
    # Received one and a half frames later than captured: matching must use capture time.
    messages += [("/perception/prediction", c * MS + 31 * MS, prediction(c * MS, p, ok))
                 for c, p, ok in predictions]
    log = write_log(tmp_path / "one.mcap", flight_meta("stateful"), messages)

    report = run_json(capsys, "mae", str(log))
    (flight,) = report["flights"]
    counts = (flight["n"], flight["unmatched"], flight["invalid"], flight["predictions"])
    assert counts == (3, 1, 2, 6)
    expected = {"x": (0.5 + 0.1 + 0.0) / 3, "y": (0.1 + 0.3 + 0.0) / 3,
                "z": (0.2 + 0.0 + 0.3) / 3, "phi": ((2 * math.pi - 6.2) + 0.4 + 0.0) / 3}
    assert flight["mae"] == pytest.approx(expected, abs=1e-12)
    (group,) = report["groups"]
    assert group["n"] == 3 and group["mae"] == pytest.approx(expected, abs=1e-12)


@pytest.mark.process
def test_groups_pool_predictions_and_give_the_paper_style_change(tmp_path: Path, capsys) -> None:
    # stateless: one frame with x error 0.9 and three with -0.74: pooled x = 0.78 (the
    # per-flight mean would be 0.82); stateful: 0.54 etc., the paper's in-field numbers.
    constant_error_flight(tmp_path / "a.mcap", flight_meta("stateless", seed=1),
                          (0.9, 0.45, -0.54, 0.63), frames=1)
    constant_error_flight(tmp_path / "b.mcap", flight_meta("stateless", seed=2, subject=2),
                          (-0.74, -0.45, 0.54, -0.63), frames=3)
    constant_error_flight(tmp_path / "c.mcap", flight_meta("stateful", seed=1),
                          (0.54, 0.30, 0.34, 0.65), frames=2)
    constant_error_flight(tmp_path / "d.mcap", flight_meta("oracle", scenario="stand"),
                          (0.0, 0.0, 0.0, 0.0), frames=2)

    report = run_json(capsys, "mae", str(tmp_path))
    groups = {(g["model"], g["scenario"]): g for g in report["groups"]}
    assert set(groups) == {("stateless", "kneel"), ("stateful", "kneel"), ("oracle", "stand")}
    old, new = groups[("stateless", "kneel")], groups[("stateful", "kneel")]
    assert (old["flights"], old["n"], new["flights"], new["n"]) == (2, 4, 1, 2)
    assert old["mae"] == pytest.approx({"x": 0.78, "y": 0.45, "z": 0.54, "phi": 0.63}, abs=1e-9)
    assert new["mae"] == pytest.approx({"x": 0.54, "y": 0.30, "z": 0.34, "phi": 0.65}, abs=1e-9)
    (change,) = report["changes"]
    assert change["scenario"] == "kneel"
    assert change["change_pct"] == pytest.approx(
        {"x": 100 * (0.54 - 0.78) / 0.78, "y": 100 * (0.30 - 0.45) / 0.45,
         "z": 100 * (0.34 - 0.54) / 0.54, "phi": 100 * (0.65 - 0.63) / 0.63}, abs=1e-6)

    code, out, _ = run_cli(capsys, "mae", str(tmp_path))
    assert code == 0
    assert ("kneel: MAE stateless → stateful: x 0.78 → 0.54 m (-31 %), y 0.45 → 0.30 m "
            "(-33 %), z 0.54 → 0.34 m (-37 %), phi 0.63 → 0.65 rad (+3 %)") in out

    by_subject = run_json(capsys, "mae", str(tmp_path), "--by", "model,subject")
    keys = {(g["model"], g["subject"]): g["n"] for g in by_subject["groups"]}
    assert keys == {("stateless", "1"): 1, ("stateless", "2"): 3, ("stateful", "1"): 2,
                    ("oracle", "1"): 2}


# --- compare ------------------------------------------------------------------------------


def _pairs(tmp_path: Path, differences: Sequence[Pose]) -> Path:
    """One stateless and one stateful flight per difference, paired by the flight index
    (their seeds differ); stateless MAE (1, 1, 1, 1), stateful 1 + difference."""
    for i, diff in enumerate(differences):
        scenario, subject = ("stand", "kneel")[i % 2], 1 + i % 3
        for model, error, seed in (("stateless", (1.0,) * 4, 100 + i),
                                   ("stateful", tuple(1.0 + d for d in diff), 200 + i)):
            constant_error_flight(tmp_path / f"{model}_{i}.mcap", flight_meta(
                model, scenario, subject, seed=seed, flight=i), error, frames=1)
    return tmp_path


@pytest.mark.process
def test_compare_gives_the_exact_wilcoxon_p_and_change(tmp_path: Path, capsys) -> None:
    # x: stateful better in all 6 pairs: exact two-sided p = 2/2⁶. y: better in 5, worse
    # in the one of smallest |difference| (rank 1): p = 2·2/2⁶. z: no difference: p = 1.
    x = [-0.1, -0.2, -0.3, -0.4, -0.5, -0.6]
    y = [0.05, -0.2, -0.3, -0.4, -0.5, -0.6]
    _pairs(tmp_path, [(a, b, 0.0, 0.1) for a, b in zip(x, y)])
    constant_error_flight(tmp_path / "lonely.mcap", flight_meta("stateful", flight=99),
                          (0.5, 0.5, 0.5, 0.5), frames=1)
    constant_error_flight(tmp_path / "oracle.mcap", flight_meta("oracle", flight=0),
                          (0.0, 0.0, 0.0, 0.0), frames=1)

    report = run_json(capsys, "compare", str(tmp_path))
    assert report["n_pairs"] == 6 and report["note"] is None
    assert report["unpaired"] == [str(tmp_path / "lonely.mcap")]
    out = report["outputs"]
    assert out["x"]["p"] == pytest.approx(2 / 2 ** 6, rel=1e-12)
    assert out["y"]["p"] == pytest.approx(4 / 2 ** 6, rel=1e-12)
    assert out["z"]["p"] == 1.0 and out["z"]["change_pct"] == 0.0
    assert out["x"]["stateless"] == pytest.approx(1.0)
    assert out["x"]["stateful"] == pytest.approx(1.0 - 2.1 / 6)
    assert out["x"]["change_pct"] == pytest.approx(-100 * 2.1 / 6)
    assert out["phi"]["change_pct"] == pytest.approx(10.0)
    pairs = {(p["scenario"], p["subject"], p["flight"]) for p in report["pairs"]}
    assert pairs == {(("stand", "kneel")[i % 2], str(1 + i % 3), i) for i in range(6)}


@pytest.mark.process
def test_compare_says_when_too_few_pairs_can_reach_significance(tmp_path: Path, capsys) -> None:
    _pairs(tmp_path, [(-0.1 * (i + 1), 0.0, 0.0, 0.0) for i in range(5)])
    report = run_json(capsys, "compare", str(tmp_path))
    assert report["n_pairs"] == 5
    assert report["outputs"]["x"]["p"] == pytest.approx(2 / 2 ** 5)  # the smallest there is
    assert report["min_p"] == pytest.approx(0.0625)
    assert "p < 0.05 cannot be reached" in report["note"]
    code, out, _ = run_cli(capsys, "compare", str(tmp_path))
    assert code == 0 and "note: with 5 pairs" in out


# --- plot ---------------------------------------------------------------------------------


def _follow_flight(path: Path, model: str, scenario: str, k: int, enable_s: float) -> Path:
    """The drone flies +x at 0.5 m/s at 1 m; the subject stands facing it (yaw π), so the
    paper's target, 1.3 m in front of the head, is k + 0.5·(enable − t) m ahead of the drone
    and 0.1·k m below it. Samples every 20 ms for 3 s (linear motion: resampling between
    them is exact); CNN enabled at ``enable_s``."""
    head = (1.3 + k + 0.5 * enable_s, 0.0, 1.0 - 0.1 * k)
    facing = (math.cos(math.pi / 2), 0.0, 0.0, math.sin(math.pi / 2))  # yaw π
    messages = [("/events", round(enable_s * 1e9), foxglove.log_line(
        round(enable_s * 1e9), schemas.LogLevel.INFO, "follow enabled (CNN output enabled)",
        "stm32"))]
    for i in range(151):
        t = i * 20 * MS
        messages.append(("/truth/drone", t, foxglove.pose_in_frame(
            t, "world", (0.5 * t / 1e9, 0.0, 1.0), Q0)))
        messages.append(("/truth/subject", t, foxglove.pose_in_frame(t, "world", head, facing)))
    return write_log(path, flight_meta(model, scenario, seed=k, cnn_enable_s=9.0), messages)


@pytest.mark.slow
@pytest.mark.process
def test_plot_aligns_on_the_cnn_enable_and_draws_the_t_interval(tmp_path: Path, capsys) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    for k in range(1, 16):
        _follow_flight(logs / f"stateful_{k}.mcap", "stateful", "stand", k, 1.0 + 0.01 * k)
    for k in (1, 3):
        _follow_flight(logs / f"stateless_{k}.mcap", "stateless", "kneel", k, 1.5)
    out = tmp_path / "fig.png"

    report = run_json(capsys, "plot", str(logs), "--out", str(out))
    assert png_size(out) == FIGURE_PX == (report["width_px"], report["height_px"])
    curves = {(c["scenario"], c["model"]): c for c in report["curves"]}
    assert list(curves) == [("stand", "stateful"), ("kneel", "stateless")]  # the paper's order
    c = curves[("stand", "stateful")]
    t = np.array(c["t_s"])
    # The grid runs to the last sample of the earliest-enabled flight: 3.0 − 1.01 s.
    assert t[0] == 0.0 and t[-1] == pytest.approx(1.9) and len(t) == 20
    h, v = c["horizontal"], c["vertical"]
    full = t <= 1.8 + 1e-9  # k = 15 has data up to 3.0 − 1.15 = 1.85 s after its enable
    assert np.all(np.array(h["n"])[full] == 15) and h["n"][-1] == 10
    # 15 flights at distances k − 0.5 t, k = 1..15: mean 8 − 0.5 t, s² = 20, and the
    # half-width t(0.95, 14)·√20/√15.
    half = T_095_14 * math.sqrt(20.0) / math.sqrt(15.0)
    assert np.array(h["mean"])[full] == pytest.approx(8.0 - 0.5 * t[full], abs=1e-9)
    assert (np.array(h["high"]) - np.array(h["mean"]))[full] == pytest.approx(half, rel=1e-4)
    assert (np.array(h["mean"]) - np.array(h["low"]))[full] == pytest.approx(half, rel=1e-4)
    assert h["mean"][-1] == pytest.approx(5.5 - 0.5 * 1.9)  # the ten flights k = 1..10
    assert np.array(v["mean"])[full] == pytest.approx(0.8, abs=1e-9)
    assert (np.array(v["high"]) - 0.8)[full] == pytest.approx(0.1 * half, rel=1e-4)
    two = curves[("kneel", "stateless")]["horizontal"]
    assert two["n"][0] == 2 and two["mean"][0] == pytest.approx(2.0)
    # Two flights, distances 1 and 3: s = √2, t(0.95, 1) = 6.3138: a half-width of 6.3138.
    assert two["high"][0] - two["mean"][0] == pytest.approx(6.3138, rel=1e-4)


@pytest.mark.process
def test_plot_refuses_when_no_flight_can_be_drawn(tmp_path: Path, capsys) -> None:
    log = constant_error_flight(tmp_path / "no_follow.mcap", flight_meta("stateful"),
                                (0.1, 0.1, 0.1, 0.1), frames=2)
    code, _, err = run_cli(capsys, "plot", str(log), "--out", str(tmp_path / "f.png"))
    assert code == 2
    assert "left out of the figure: no /truth/drone" in err
    assert err.strip().splitlines()[-1] == "flightlog: error: no flights to plot"


# --- export -------------------------------------------------------------------------------


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.process
def test_csv_export_holds_the_logged_values_on_the_grid(tmp_path: Path, capsys) -> None:
    messages = []
    for i in range(1, 51):  # 10 ms: /truth/drone on every grid point
        t = i * 10 * MS
        messages.append(("/truth/drone", t, foxglove.pose_in_frame(
            t, "world", (0.1 * i + 1 / 3, -0.2, 1.0 + i / 7), Q0)))
        if i <= 20:  # a target that stops at 200 ms: held for 2 intervals, then empty
            messages.append(("/follow/target", t, foxglove.pose_in_frame(
                t, "world", (i / 3, 0.0, 1.2), Q0)))
    for i in range(1, 21):  # 40 Hz range: held between its samples
        t = i * 25 * MS
        messages.append(("/sensors/range", t, {"t_ns": t, "distance_m": 0.5 + i / 9}))
    for b in range(30):  # IMU batches of 10 samples at 1 kHz, logged at the last one
        times = [(10 * b + j + 1) * MS for j in range(10)]
        messages.append(("/sensors/imu", times[-1], {
            "t_ns": times, "gyro": [[t / MS / 3, 0.0, -j / 7] for j, t in enumerate(times)],
            "accel": [[0.0, 0.0, 9.81 + b / 11] for _ in range(10)]}))
    messages.append(("/perception/truth", 21 * MS, truth(21 * MS, (2.0, 0.1, 0.2, 0.3))))
    messages.append(("/perception/prediction", 40 * MS,
                     prediction(21 * MS, (2.1, 0.0, 0.25, 0.1))))
    messages.append(("/events", 300 * MS, foxglove.log_line(
        290 * MS, schemas.LogLevel.WARNING, "hold: no valid pose", "stm32")))
    log = write_log(tmp_path / "x.mcap", flight_meta("stateful"), messages)
    out = tmp_path / "csv"

    report = run_json(capsys, "export", str(log), "--csv", str(out))
    assert report["csv"]["rows"] == {"truth.csv": 50, "control.csv": 50, "sensors.csv": 50,
                                     "perception.csv": 1, "events.csv": 1}
    truth_rows = _read_csv(out / "truth.csv")
    logged = {t: m for _, t, m in read_messages(log, "/truth/drone")}
    for row in truth_rows:
        t = int(row["t_ns"])
        p = logged[t]["pose"]["position"]
        assert [float(row[f"/truth/drone.pose.position.{a}"]) for a in "xyz"] == [
            p["x"], p["y"], p["z"]]  # exactly: floats are written in full
        assert float(row["t_s"]) == t / 1e9
    control = {int(r["t_ns"]): r for r in _read_csv(out / "control.csv")}
    assert float(control[200 * MS]["/follow/target.pose.position.x"]) == 20 / 3
    assert float(control[220 * MS]["/follow/target.pose.position.x"]) == 20 / 3  # held
    assert control[230 * MS]["/follow/target.pose.position.x"] == ""  # silent > 2 intervals
    sensors = {int(r["t_ns"]): r for r in _read_csv(out / "sensors.csv")}
    assert sensors[20 * MS]["/sensors/range.distance_m"] == ""  # before the first sample
    assert float(sensors[60 * MS]["/sensors/range.distance_m"]) == 0.5 + 2 / 9  # from 50 ms
    assert float(sensors[250 * MS]["/sensors/range.distance_m"]) == 0.5 + 10 / 9
    # The IMU sample of 230 ms is the last of batch 22, logged at 230 ms.
    assert float(sensors[230 * MS]["/sensors/imu.gyro[0]"]) == 230 / 3
    assert float(sensors[230 * MS]["/sensors/imu.accel[2]"]) == 9.81 + 22 / 11
    assert int(sensors[230 * MS]["/sensors/imu.t_ns"]) == 230 * MS
    assert sensors[400 * MS]["/sensors/imu.t_ns"] == ""  # the IMU stopped at 300 ms
    assert "/truth/drone.timestamp.sec" not in truth_rows[0]  # the grid is the time
    (frame,) = _read_csv(out / "perception.csv")
    assert (frame["capture_time_ns"], frame["received_ns"], frame["x"], frame["truth_x"],
            frame["valid"]) == (str(21 * MS), str(40 * MS), "2.1", "2.0", "true")
    (event,) = _read_csv(out / "events.csv")
    assert (event["t_ns"], event["level"], event["message"]) == (
        str(290 * MS), "WARNING", "hold: no valid pose")


def _frames_and_noise() -> tuple[list[bytes], bytes]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    state = mav.statefly_state_encode(123_000, 0.1, -0.05, 1.0, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0)
    heartbeat = mav.heartbeat_encode(2, 0, 0, 0, 4)
    return [bytes(state.pack(mav)), bytes(heartbeat.pack(mav))], b"\x00\xfd\x07garbage"


@pytest.mark.process
def test_tlog_export_writes_the_frames_at_their_arrival_times(tmp_path: Path, capsys,
                                                              monkeypatch) -> None:
    (state, heartbeat), noise = _frames_and_noise()
    stream = state + noise + heartbeat
    split = len(state) + len(noise) + 5  # the heartbeat straddles two /link/raw messages
    first, second = stream[:split], stream[split:]
    chunks = [(first, [len(state), len(first) - len(state)], [10 * MS, 12 * MS]),
              (second, [len(second)], [25 * MS + 777])]
    messages = [("/link/raw", arrivals[-1] + MS, {
        "direction": "stm32_to_gap8", "data": data, "chunk_sizes": sizes,
        "arrival_ns": arrivals}) for data, sizes, arrivals in chunks]
    log = write_log(tmp_path / "raw.mcap", flight_meta("stateful"), messages)
    out = tmp_path / "link.tlog"

    report = run_json(capsys, "export", str(log), "--tlog", str(out))
    assert report["tlog"]["frames"] == 2
    assert report["tlog"]["bytes_discarded"] == {"stm32_to_gap8": len(noise)}
    data = out.read_bytes()
    # 8-byte big-endian µs, then the frame, twice: the state's last byte arrived at 10 ms,
    # the heartbeat's at 25.000777 ms (µs floor).
    assert data == struct.pack(">Q", 10_000) + state + struct.pack(">Q", 25_000) + heartbeat
    decoded = _mavutil_messages(out, monkeypatch)
    assert [(m.get_type(), round(m._timestamp * 1e6)) for m in decoded] == [
        ("STATEFLY_STATE", 10_000), ("HEARTBEAT", 25_000)]
    assert decoded[0].time_usec == 123_000 and decoded[0].vx == pytest.approx(0.2)


def _mavutil_messages(path: Path, monkeypatch) -> list[Any]:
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


# --- info, recovery and bad input ---------------------------------------------------------


@pytest.mark.process
def test_info_reports_topics_rates_metadata_and_events(tmp_path: Path, capsys) -> None:
    messages = [("/truth/drone", i * 10 * MS, foxglove.pose_in_frame(
        i * 10 * MS, "world", (0.0, 0.0, 1.0), Q0)) for i in range(101)]
    messages += [("/sensors/range", i * 25 * MS, {"t_ns": i * 25 * MS, "distance_m": 1.0})
                 for i in range(1, 41)]
    messages.append(("/events", 500 * MS, foxglove.log_line(
        500 * MS, schemas.LogLevel.INFO, "follow enabled (CNN output enabled)", "stm32")))
    log = write_log(tmp_path / "info.mcap", flight_meta("stateless", "stand", 2, seed=7,
                                                         flight=3, cnn_enable_s=2.0), messages)
    info = run_json(capsys, "info", str(log))
    assert (info["scenario"], info["behaviour"], info["subject"], info["model"], info["seed"],
            info["flight"]) == ("stand", "stand", "2", "stateless", 7, 3)
    assert info["recovered"] is False and info["messages"] == 142
    assert info["duration_s"] == pytest.approx(1.0) and info["cnn_enabled_ns"] == 500 * MS
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["/truth/drone"]["messages"] == 101
    assert topics["/truth/drone"]["rate_hz"] == pytest.approx(100.0)
    assert topics["/sensors/range"]["rate_hz"] == pytest.approx(40.0)
    assert info["events"] == [{"t_ns": 500 * MS, "level": "INFO", "name": "stm32",
                               "message": "follow enabled (CNN output enabled)"}]
    code, out, _ = run_cli(capsys, "info", str(log))
    assert code == 0 and "CNN output enabled at 0.500 s (planned 2.00 s)" in out


@pytest.mark.process
def test_a_cut_log_is_recovered_and_the_recovery_reported(tmp_path: Path, capsys) -> None:
    messages = []
    for i in range(10):  # one chunk per message (flushed each time)
        capture = (i + 1) * 21 * MS
        messages.append(("/perception/truth", capture, truth(capture, (2.0, 0.0, 0.5, 0.0))))
        messages.append(("/perception/prediction", capture + 5 * MS,
                         prediction(capture, (2.5, 0.0, 0.5, 0.0))))
    whole = write_log(tmp_path / "whole.mcap", flight_meta("stateful"), messages,
                      flush_interval_ns=1)
    with open(whole, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) == 20
    cut_at = chunks[7].chunk_start_offset + chunks[7].chunk_length // 2  # mid-chunk 7
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[:cut_at])

    info = run_json(capsys, "info", str(cut))
    assert info["recovered"] is True
    assert info["messages"] == 7  # chunks 0..6, one message each
    assert info["valid_bytes"] == chunks[7].chunk_start_offset and info["file_bytes"] == cut_at
    assert info["end_ns"] == chunks[6].message_end_time == 4 * 21 * MS  # truth of frame 4
    code, out, _ = run_cli(capsys, "info", str(cut))
    assert code == 0 and "RECOVERED: no footer" in out
    assert f"7 messages up to t = {4 * 21 / 1000:.3f} s from the first " \
           f"{chunks[7].chunk_start_offset:,} of {cut_at:,} bytes" in out

    code, out, err = run_cli(capsys, "mae", str(cut), "--json")
    assert code == 0 and "truncated log (no footer) recovered" in err
    (flight,) = json.loads(out)["flights"]
    # 4 truths and 3 predictions survived (frames 1-3 complete, frame 4's truth alone).
    assert (flight["n"], flight["unmatched"]) == (3, 0)
    assert flight["mae"]["x"] == pytest.approx(0.5)


@pytest.mark.process
@pytest.mark.parametrize("kind", ["empty", "text", "missing", "no_logs_dir", "not_statefly"])
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys, kind: str) -> None:
    path = tmp_path / "bad.mcap"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("this is not a flight log\n")
    elif kind == "no_logs_dir":
        path = tmp_path / "empty_dir"
        path.mkdir()
    elif kind == "not_statefly":
        from mcap.writer import Writer

        with open(path, "wb") as f:
            writer = Writer(f)
            writer.start()
            writer.finish()
    for argv in (["info", str(path)], ["mae", str(path)], ["compare", str(path)],
                 ["export", str(path), "--tlog", str(tmp_path / "o.tlog")]):
        if kind == "no_logs_dir" and argv[0] in ("info", "export"):
            continue  # those take one file
        code, out, err = run_cli(capsys, *argv)
        assert code == 2, (argv, err)
        assert out == "" and len(err.strip().splitlines()) == 1, err
        assert err.startswith("flightlog: error: ") and str(path) in err


@pytest.mark.slow
@pytest.mark.process
def test_the_command_line_exits_2_without_a_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "notes.txt"
    bad.write_text("hello")
    result = subprocess.run([sys.executable, "-m", "tools.flightlog_cli", "info", str(bad)],
                            capture_output=True, text=True, cwd=REPO)
    assert result.returncode == 2
    assert result.stderr == f"flightlog: error: {bad}: not an MCAP file (starts with b'hello')\n"


@pytest.mark.process
def test_export_needs_a_format(tmp_path: Path, capsys) -> None:
    log = constant_error_flight(tmp_path / "a.mcap", flight_meta("stateful"), (0, 0, 0, 0), 1)
    code, _, err = run_cli(capsys, "export", str(log))
    assert code == 2
    assert err == "flightlog: error: export: give --csv DIR, --tlog OUT.tlog or both\n"


# --- the Foxglove layout ------------------------------------------------------------------


def _schema_has_path(schema: dict[str, Any], path: str) -> bool:
    """Whether a Foxglove message path (``a.b``, ``a[0]``) exists in a JSON schema."""
    for part in path.replace("[", ".[").split("."):
        if part.startswith("["):
            if "array" not in schema.get("type", []):
                return False
            schema = schema["items"]
        else:
            properties = schema.get("properties", {})
            if part not in properties:
                return False
            schema = properties[part]
    return True


def _leaves(tree: Any) -> list[str]:
    return [tree] if isinstance(tree, str) else _leaves(tree["first"]) + _leaves(tree["second"])


def test_the_foxglove_layout_references_existing_topics_and_fields() -> None:
    layout = json.loads((REPO / "tools" / "foxglove" / "statefly.json").read_text())
    panels = layout["configById"]
    assert sorted(_leaves(layout["layout"])) == sorted(panels)  # every panel shown, no other
    three_d = [c for name, c in panels.items() if name.startswith("3D!")]
    assert len(three_d) == 1 and three_d[0]["followTf"] == "world"
    assert {"/scene", "/tf"} <= set(three_d[0]["topics"])
    referenced = list(three_d[0]["topics"])
    (image,) = [c for name, c in panels.items() if name.startswith("Image!")]
    topic = image["imageMode"]["imageTopic"]
    assert TOPICS[topic] in ("foxglove.RawImage", "foxglove.CompressedImage")
    referenced.append(topic)
    plotted = []
    for name, config in panels.items():
        if name.startswith("Plot!"):
            for series in config["paths"]:
                topic, _, field_path = series["value"].partition(".")
                assert topic in TOPICS, series["value"]
                assert _schema_has_path(SCHEMAS[TOPICS[topic]], field_path), series["value"]
                plotted.append(series["value"])
    assert all(t in TOPICS for t in referenced), referenced
    for o in ("x", "y", "z", "phi"):
        assert {f"/perception/prediction.{o}", f"/perception/truth.{o}"} <= set(plotted)
    assert {f"/truth/drone.pose.position.{a}" for a in "xyz"} <= set(plotted)


# --- a real flight ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def real_flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 s of the kneel flight with the CNN output enabled at 1.5 s (following starts once
    the drone hovers, ~2 s); the oracle GAP8's predictions are the truth (float32)."""
    from sitl.scenario import load_scenario
    from sitl.world import World

    scenario = load_scenario("kneel")
    scenario = replace(scenario, duration_s=3.0,
                       mission=replace(scenario.mission, cnn_enable_s=1.5))
    path = tmp_path_factory.mktemp("flight") / "kneel.mcap"
    World(scenario, path).run()
    return path


@pytest.mark.slow
@pytest.mark.process
def test_a_real_flight_has_the_topics_and_an_oracle_mae_of_zero(real_flight: Path,
                                                                 capsys) -> None:
    info = run_json(capsys, "info", str(real_flight))
    topics = {t["topic"]: t for t in info["topics"]}
    assert {"/perception/prediction", "/perception/truth", "/truth/drone", "/follow/target",
            "/events", "/link/raw", "/tf", "/scene"} <= set(topics)
    enabled = [e for e in info["events"] if "follow enabled" in e["message"]]
    assert len(enabled) == 1 and info["cnn_enabled_ns"] == enabled[0]["t_ns"]
    assert topics["/perception/truth"]["rate_hz"] == pytest.approx(48.0, rel=0.01)

    report = run_json(capsys, "mae", str(real_flight), "--window", "whole")
    (flight,) = report["flights"]
    assert flight["model"] == "oracle" and flight["unmatched"] == 0 and flight["invalid"] == 0
    assert flight["n"] == topics["/perception/prediction"]["messages"] > 100
    # The experiment: only the frames from the CNN enable on.
    (experiment,) = run_json(capsys, "mae", str(real_flight))["flights"]
    assert 0 < experiment["n"] < flight["n"]
    # The oracle sends the truth as float32: errors are rounding only.
    assert max(flight["mae"].values()) < 1e-6


@pytest.mark.slow
@pytest.mark.process
def test_a_real_flight_plots_against_either_target(real_flight: Path, tmp_path: Path,
                                                   capsys) -> None:
    for target in ("truth", "follow"):
        out = tmp_path / f"{target}.png"
        report = run_json(capsys, "plot", str(real_flight), "--out", str(out), "--target", target)
        assert png_size(out) == FIGURE_PX
        (curve,) = report["curves"]
        assert curve["flights"] == 1 and curve["horizontal"]["n"][0] == 1
        # One flight: a mean and no interval; the drone starts metres from the subject.
        assert curve["horizontal"]["mean"][0] > 3.0 and curve["horizontal"]["low"][0] is None


@pytest.mark.process
def test_a_real_flight_exports_its_link_as_a_tlog_pymavlink_reads(real_flight: Path,
                                                                  tmp_path: Path, capsys,
                                                                  monkeypatch) -> None:
    out = tmp_path / "flight.tlog"
    report = run_json(capsys, "export", str(real_flight), "--tlog", str(out))
    # The frames and arrival times, found here independently: per direction, the bytes in
    # order with each byte's arrival (that of the last byte of its delivery chunk).
    expected = []
    for direction in tlog.LINK_DIRECTIONS:
        raw = [m for _, _, m in read_messages(real_flight, "/link/raw")
               if m["direction"] == direction]
        stream = b"".join(base64.b64decode(m["data"]) for m in raw)
        byte_arrival = np.repeat(np.concatenate([m["arrival_ns"] for m in raw]),
                                 np.concatenate([m["chunk_sizes"] for m in raw]))
        assert len(byte_arrival) == len(stream)
        parser = FrameParser()
        offset = 0
        for frame in parser.feed(stream) + parser.finish():
            offset = stream.index(frame.raw, offset)
            expected.append((int(byte_arrival[offset + len(frame.raw) - 1]) // 1000,
                             bytes(frame.raw)))
            offset += len(frame.raw)
    decoded = _mavutil_messages(out, monkeypatch)
    assert report["tlog"]["frames"] == len(decoded) == len(expected) > 400
    assert sorted((round(m._timestamp * 1e6), bytes(m.get_msgbuf())) for m in decoded) == \
        sorted(expected)
    stamps = [m._timestamp for m in decoded]
    assert stamps == sorted(stamps)
    assert {m.get_type() for m in decoded} == {"HEARTBEAT", "STATEFLY_STATE",
                                               "STATEFLY_SUBJECT_POSE"}


@pytest.mark.slow
@pytest.mark.process
def test_a_real_flight_exports_csv_equal_to_the_log(real_flight: Path, tmp_path: Path,
                                                    capsys) -> None:
    report = run_json(capsys, "export", str(real_flight), "--csv", str(tmp_path))
    assert {"truth.csv", "estimate.csv", "control.csv", "sensors.csv", "link.csv",
            "perception.csv", "events.csv"} == set(report["csv"]["rows"])
    logged = {t: m for _, t, m in read_messages(real_flight, "/truth/drone")}
    rows = _read_csv(tmp_path / "truth.csv")
    assert len(rows) == len(logged)  # the 100 Hz grid is the truth log's own clock
    for row in rows:
        p = logged[int(row["t_ns"])]["pose"]["position"]
        assert [float(row[f"/truth/drone.pose.position.{a}"]) for a in "xyz"] == [
            p["x"], p["y"], p["z"]]
    frames = _read_csv(tmp_path / "perception.csv")
    errors = [abs(float(r["z"]) - float(r["truth_z"])) for r in frames]
    assert len(frames) == report["csv"]["rows"]["perception.csv"] and max(errors) < 1e-6
