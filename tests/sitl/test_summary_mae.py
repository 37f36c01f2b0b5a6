"""The MAE ``sitl run`` prints is the MAE ``flightlog mae`` reads from the same flight's
log: one metric (``scene.scoring``), whichever side computes it.

The world scores the predictions the STM32 receives from the CNN enable on, the
``experiment`` window that ``flightlog mae`` defaults to (the paper's), not the ``whole``
flight (the node runs from take-off)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tools.flightlog_cli import main

pytestmark = [pytest.mark.slow, pytest.mark.process]
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def kneel_flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    """8 s of the kneel flight with the shipped stateful CNN: (the printed summary, log)."""
    log = tmp_path_factory.mktemp("flight") / "kneel.mcap"
    run = subprocess.run([sys.executable, "-m", "sitl.cli", "run", "--subject", "kneel",
                          "--duration", "8", "--json", "--out", str(log), "--force"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout), log


def _flightlog_mae(capsys: pytest.CaptureFixture[str], log: Path, window: str) -> dict:
    assert main(["mae", str(log), "--json", "--window", window]) == 0
    (flight,) = json.loads(capsys.readouterr().out)["flights"]
    return flight


def test_the_printed_mae_is_flightlog_mae_of_the_default_window(kneel_flight, capsys) -> None:
    summary, log = kneel_flight
    experiment = _flightlog_mae(capsys, log, "experiment")
    assert summary["mae"] is not None and experiment["n"] > 100
    assert experiment["unmatched"] == 0 and experiment["invalid"] == 0
    assert experiment["mae"] == pytest.approx(summary["mae"], rel=1e-12, abs=1e-15)
    whole = _flightlog_mae(capsys, log, "whole")
    assert whole["mae"] != pytest.approx(summary["mae"], rel=1e-6)


def test_the_experiment_window_scores_fewer_frames(kneel_flight, capsys) -> None:
    _, log = kneel_flight
    whole = _flightlog_mae(capsys, log, "whole")
    experiment = _flightlog_mae(capsys, log, "experiment")
    assert 0 < experiment["n"] < whole["n"]
