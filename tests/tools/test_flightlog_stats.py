"""``flightlog mae``, ``compare`` and ``plot`` on synthetic flights whose answers are
known: the experiment window, pooled groups, the exact Wilcoxon p and the t interval."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from log import foxglove, schemas
from tests.tools.flightlog_helpers import (
    MS,
    Q0,
    T_095_14,
    Pose,
    constant_error_flight,
    flight_meta,
    png_size,
    prediction,
    run_cli,
    run_json,
    truth,
    write_log,
)
from tools.flightlog_cli import FIGURE_PX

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
