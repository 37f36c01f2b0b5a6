"""The follow's facing (flight/facing.py): held in world against an uninformative phi,
moved round on a real turn of the subject; unit cases and oracle flights."""

import math
from dataclasses import replace

import pytest

from flight.facing import FacingAnchor, FacingConfig
from log.reader import open_log
from sitl.flightspec import FlightSpec
from sitl.scenario import SubjectSetup, load_scenario
from sitl.world import World

S = 1_000_000_000
MS = 1_000_000
DEG = math.radians(1.0)


def test_anchor_starts_on_the_line_of_sight_and_ignores_small_offsets():
    anchor = FacingAnchor()
    assert anchor.update(0, 2.0, 1.0) == 1.0
    for k in range(1, 500):   # 5 s at 100 Hz of a filtered facing 20° off
        assert anchor.update(k * 10 * MS, 1.0 + 20 * DEG, 1.0) == 1.0
    assert anchor.turns == 0


def test_anchor_turns_to_a_sustained_change_at_the_slew_rate_and_holds_there():
    cfg = FacingConfig()
    anchor = FacingAnchor(cfg)
    anchor.update(0, 0.0, 0.0)
    goal = 40 * DEG
    held = [anchor.update(k * 10 * MS, goal, 0.0) for k in range(1, 301)]
    # Nothing for the dwell, then at most slew_radps, then exactly the goal, one turn.
    dwell_steps = round(cfg.dwell_s / 0.01)
    assert all(h == 0.0 for h in held[:dwell_steps - 1])
    assert max(b - a for a, b in zip(held, held[1:])) <= cfg.slew_radps * 0.01 + 1e-12
    assert held[-1] == pytest.approx(goal) and anchor.turns == 1


def test_anchor_ignores_a_spike_shorter_than_the_dwell():
    anchor = FacingAnchor()
    anchor.update(0, 0.0, 0.0)
    t = [k * 10 * MS for k in range(1, 200)]
    out = [anchor.update(tk, 60 * DEG if 50 <= k < 90 else 0.0, 0.0)   # a 0.4 s spike
           for k, tk in enumerate(t)]
    assert max(out) == 0.0


def test_anchor_goal_is_fixed_when_the_turn_begins():
    # A phi that moves with the drone (the orbit case) keeps the filtered facing 30° ahead
    # of the held one; the anchor takes one goal and stops there, it does not chase.
    anchor = FacingAnchor()
    held = anchor.update(0, 0.0, 0.0)
    for k in range(1, 1000):
        held = anchor.update(k * 10 * MS, held + 30 * DEG, 0.0)
        if anchor.goal is None and anchor.turns:
            break
    assert anchor.turns == 1 and held == pytest.approx(30 * DEG, abs=1e-9)


def test_direct_mode_is_the_frontnet_app():
    anchor = FacingAnchor(FacingConfig(mode="direct"))
    assert anchor.update(0, 0.7, 0.0) == 0.7


@pytest.mark.parametrize("bad", [{"mode": "sideways"}, {"engage_rad": 0.0},
                                 {"dwell_s": math.nan}, {"slew_radps": -1.0}])
def test_config_rejects_bad_values(bad):
    with pytest.raises(ValueError):
        FacingConfig(**bad)


# ---- oracle flights ---------------------------------------------------------------------

def _fly(tmp_path, *, facing="anchored", constant_phi=None, keyframes=(), duration=30.0):
    scenario = load_scenario("stand")
    scenario = replace(scenario, duration_s=duration,
                       flight=replace(scenario.flight, facing=facing))
    if keyframes:
        scenario = replace(scenario, subject=SubjectSetup(id=1, keyframes=keyframes))
    out = tmp_path / "flight.mcap"
    world = World(FlightSpec(scenario), out)
    world.oracle.constant_phi_rad = constant_phi
    summary = world.run()
    log = open_log(out)
    drone = {t: m["pose"]["position"] for _, t, m in log.messages("/truth/drone")}
    head = {t: m["pose"]["position"] for _, t, m in log.messages("/truth/subject")}
    enable = scenario.mission.cnn_enable_s
    return summary, enable, drone, head


def _bearing(drone, head, t_ns):
    """The drone's bearing around the subject's head (rad, world)."""
    d, h = drone[t_ns], head[t_ns]
    return math.atan2(d["y"] - h["y"], d["x"] - h["x"])


def _nearest(series, t_ns):
    return min(series, key=lambda t: abs(t - t_ns))


@pytest.mark.slow
@pytest.mark.parametrize("phi_deg", [10.0, -10.0])
def test_a_constant_phi_does_not_make_the_drone_orbit(tmp_path, phi_deg):
    summary, enable, drone, head = _fly(tmp_path, constant_phi=math.radians(phi_deg))
    assert not summary.crashed
    # 20 s of hold, from 8 s after the CNN is enabled (the approach takes ~6 s).
    start, end = (_nearest(drone, round((enable + t) * S)) for t in (8.0, 28.0))
    turned = math.remainder(_bearing(drone, head, end) - _bearing(drone, head, start), math.tau)
    assert abs(math.degrees(turned)) < 20.0
    assert summary.final_horizontal_error_m < 0.3


@pytest.mark.slow
def test_the_frontnet_apps_direct_facing_orbits_on_a_constant_phi(tmp_path):
    # The control for the test above: the same flight with phi used as it comes circles.
    summary, enable, drone, head = _fly(tmp_path, facing="direct",
                                        constant_phi=math.radians(10.0), duration=20.0)
    start, end = (_nearest(drone, round((enable + t) * S)) for t in (6.0, 16.0))
    turned = math.remainder(_bearing(drone, head, end) - _bearing(drone, head, start), math.tau)
    assert abs(math.degrees(turned)) > 40.0


@pytest.mark.slow
def test_the_drone_moves_round_to_the_new_front_when_the_subject_turns(tmp_path):
    keyframes = ({"t": 10.0, "x": 6.0, "y": 0.0, "yaw_deg": 180.0, "posture": 0.0},
                 {"t": 11.0, "x": 6.0, "y": 0.0, "yaw_deg": 210.0, "posture": 0.0})
    summary, enable, drone, head = _fly(tmp_path, keyframes=keyframes)
    assert not summary.crashed
    before = _bearing(drone, head, _nearest(drone, round((enable + 9.5) * S)))
    after = _bearing(drone, head, _nearest(drone, round((enable + 25.0) * S)))
    assert math.degrees(math.remainder(before - math.pi, math.tau)) == pytest.approx(0.0, abs=5)
    assert math.degrees(math.remainder(after - math.radians(210), math.tau)) == pytest.approx(
        0.0, abs=8)
    assert summary.final_horizontal_error_m < 0.3


def test_no_turn_starts_off_station_but_one_under_way_finishes():
    anchor = FacingAnchor()
    anchor.update(0, 0.0, 0.0)
    # 3 s of a filtered facing 60° off while the drone is still approaching: no turn.
    assert all(anchor.update(k * 10 * MS, 60 * DEG, 0.0, at_station=False) == 0.0
               for k in range(1, 301))
    # At station the turn starts after the dwell ...
    k = 301
    while anchor.goal is None:
        anchor.update(k * 10 * MS, 60 * DEG, 0.0, at_station=True)
        k += 1
    # ... and finishes even if the drone, moving round, is no longer at station.
    for j in range(k, k + 300):
        held = anchor.update(j * 10 * MS, 60 * DEG, 0.0, at_station=False)
    assert held == pytest.approx(60 * DEG) and anchor.turns == 1
