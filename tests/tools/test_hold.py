"""flightlog hold: follow-quality metrics on synthetic logs with known answers."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from log import foxglove, schemas
from log.reader import open_log
from tests.tools.flightlog_helpers import MS, Q0, flight_meta, run_json, write_log
from tools.flightlog import hold
from tools.flightlog_cli import main

YAW_PI = (0.0, 0.0, 0.0, 1.0)   # (w, x, y, z): facing −x


def _circling_flight(path: Path, *, rate_deg_s: float, radius: float, height: float,
                     crash_at_s: float | None = None, approach_s: float = 2.0) -> Path:
    """The head at (6, 0, 1.5) facing −x, so the paper's target is (4.7, 0, 1.5). CNN enabled
    at 1 s. The drone flies in from (0, 0, height) along −x's line for ``approach_s``, then
    circles the head at ``radius`` starting on the target's bearing (π) at ``rate_deg_s``.
    Samples every 10 ms for 11 s."""
    enable_ns = 1000 * MS
    messages = [("/events", enable_ns, foxglove.log_line(
        enable_ns, schemas.LogLevel.INFO, "follow enabled (CNN output enabled)", "stm32"))]
    if crash_at_s is not None:
        t = round(crash_at_s * 1e9)
        messages.append(("/events", t, foxglove.log_line(
            t, schemas.LogLevel.ERROR, "world: the drone hit the person", "world")))
    head = (6.0, 0.0, 1.5)
    for i in range(1101):
        t_ns = i * 10 * MS
        t = t_ns / 1e9 - 1.0
        if t < approach_s:
            u = max(t, 0.0) / approach_s
            drone = ((6.0 - radius) * u, 0.0, height)
        else:
            angle = math.pi + math.radians(rate_deg_s) * (t - approach_s)
            drone = (6.0 + radius * math.cos(angle), radius * math.sin(angle), height)
        messages.append(("/truth/drone", t_ns, foxglove.pose_in_frame(t_ns, "world", drone, Q0)))
        messages.append(("/truth/subject", t_ns, foxglove.pose_in_frame(t_ns, "world", head,
                                                                      YAW_PI)))
    return write_log(path, flight_meta("stateful", "stand", cnn_enable_s=1.0), messages)


def test_a_drone_on_station_holds(tmp_path):
    path = _circling_flight(tmp_path / "a.mcap", rate_deg_s=0.0, radius=1.3, height=1.6)
    f = hold.flight_hold(open_log(path), str(path))
    # Reaches 0.3 m of the target when (4.7 − x) ≤ 0.3: x = 4.7·t/2 ≥ 4.4 → t = 1.872 s.
    assert f.time_to_reach_s == pytest.approx(4.4 / 4.7 * 2.0, abs=0.011)
    assert f.steady_horizontal_m == pytest.approx(0.0, abs=1e-9)
    assert f.steady_vertical_m == pytest.approx(0.1)
    assert f.orbit_deg == pytest.approx(0.0, abs=1e-9)
    assert f.min_range_m == pytest.approx(math.hypot(1.3, 0.1))
    assert f.holds and not f.crashed


def test_an_orbiting_drone_is_measured_and_does_not_hold(tmp_path):
    # 10°/s for the 8 s after the approach: 80° of orbit; at the end the drone is 80° round,
    # so its chord to the target is 2·1.3·sin(40°) (and it was there since the last 3 s
    # average over 50°..80°: chord 2·1.3·sin(θ/2)).
    path = _circling_flight(tmp_path / "b.mcap", rate_deg_s=10.0, radius=1.3, height=1.5)
    f = hold.flight_hold(open_log(path), str(path))
    assert f.orbit_deg == pytest.approx(80.0, abs=0.2)
    thetas = [math.radians(50 + 30 * k / 300) for k in range(301)]
    expected = sum(2 * 1.3 * math.sin(th / 2) for th in thetas) / len(thetas)
    assert f.steady_horizontal_m == pytest.approx(expected, rel=2e-3)
    assert f.steady_vertical_m == pytest.approx(0.0, abs=1e-9)
    assert not f.holds


@pytest.mark.slow
@pytest.mark.process
def test_a_crash_is_read_from_the_events_and_groups_count_it(tmp_path, capsys):
    _circling_flight(tmp_path / "ok.mcap", rate_deg_s=0.0, radius=1.3, height=1.5)
    _circling_flight(tmp_path / "crash.mcap", rate_deg_s=0.0, radius=0.2, height=1.5,
                     crash_at_s=3.0)
    out = run_json(capsys, "hold", str(tmp_path))
    by_path = {Path(f["path"]).name: f for f in out["flights"]}
    assert by_path["crash.mcap"]["crashed"] and not by_path["crash.mcap"]["holds"]
    assert by_path["crash.mcap"]["min_range_m"] == pytest.approx(0.2)
    assert by_path["ok.mcap"]["holds"]
    (group,) = out["groups"]
    assert (group["flights"], group["crashed"], group["holds"]) == (2, 1, 1)
    assert main(["hold", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "crashed" in text and "holds" in text


def test_a_log_without_a_follow_is_a_clean_error(tmp_path, capsys):
    meta = flight_meta("stateful", "hover", cnn_enable_s=1.0)
    del meta["scenario"]["mission"]["cnn_enable_s"]
    path = write_log(tmp_path / "hover.mcap", meta, [
        ("/truth/drone", 0, foxglove.pose_in_frame(0, "world", (0.0, 0.0, 0.5), Q0))])
    assert main(["hold", str(path)]) == 2
    assert "not a follow flight" in capsys.readouterr().err
