"""The SITL world end to end: scenarios, flights, determinism and logs."""

import signal
import subprocess
import sys
import typing
from dataclasses import replace
from pathlib import Path

import pytest
from mcap.reader import make_reader

from flight.commander import Phase
from log.reader import open_log
from log.schemas import MISSION_PHASES, TOPICS
from sitl.config import ConfigError
from sitl.flightspec import FlightSpec
from sitl.scenario import builtin_scenarios, load_scenario, parse_scenario
from sitl.world import World

ROOT = Path(__file__).resolve().parents[2]
#: Topics the world writes with the truth-fed test pilot (the flight stack and perception
#: add the others).
WORLD_TOPICS = {"/tf", "/truth/drone", "/truth/state", "/truth/subject", "/scene", "/sensors/imu",
                "/sensors/flow", "/sensors/range", "/control/setpoint", "/control/motors",
                "/events", "/mission/phase"}


def fly(name: str, tmp_path: Path, seed: int | None = None, duration: float | None = None,
        **kwargs):
    scenario = load_scenario(name)
    if seed is not None:
        scenario = replace(scenario, seed=seed)
    out = tmp_path / f"{name}-{scenario.seed}.mcap"
    summary = World(FlightSpec(scenario, **kwargs), out).run(duration)
    return summary, out


def test_builtin_scenarios_load():
    assert {"hover", "waypoints", "stand", "kneel"} <= set(builtin_scenarios())
    for name in builtin_scenarios():
        assert load_scenario(name).name == name


@pytest.mark.slow
def test_hover_flies_and_holds_half_a_metre(tmp_path):
    summary, out = fly("hover", tmp_path, duration=6.0, pilot="test")
    assert not summary.crashed
    x, y, z = summary.final_position_m
    assert abs(z - 0.5) < 0.05 and abs(x) < 0.05 and abs(y) < 0.05
    log = open_log(out)
    s = log.summary()
    assert not s.recovered
    assert set(s.topics) == WORLD_TOPICS
    for topic, info in s.topics.items():
        assert info.schema_name == TOPICS[topic]
    # Rates, from the counts over 6 s of simulated time.
    assert s.topics["/truth/drone"].message_count == 600
    assert s.topics["/sensors/imu"].message_count == 600  # 10 samples per message
    assert s.topics["/sensors/range"].message_count == 240
    metadata = log.metadata()["statefly"]
    assert {"scenario", "subject", "model", "seed", "statefly_version"} <= set(metadata)
    # Any MCAP reader opens it: the mcap library's own, without our recovering reader.
    with out.open("rb") as f:
        reader = make_reader(f)
        stock = reader.get_summary()
        assert {c.topic for c in stock.channels.values()} == WORLD_TOPICS
        assert sum(1 for _ in reader.iter_messages()) == s.message_count


@pytest.mark.slow
def test_kneel_follow_tracks_the_subject_down(tmp_path):
    summary, out = fly("kneel", tmp_path, pilot="test")
    assert not summary.crashed
    heads = [(t, m["pose"]["position"]["z"]) for _, t, m in open_log(out).messages("/truth/subject")]
    standing = [z for t, z in heads if t < 9.5e9]
    kneeling = [z for t, z in heads if t > 12e9]
    assert 0.45 < standing[0] - kneeling[-1] < 0.65  # the head drops ~0.5-0.6 m
    drone_z = summary.final_position_m[2]
    assert abs(drone_z - kneeling[-1]) < 0.1  # the (truth-fed) follower came down with it
    log = open_log(out)
    phases = [(t, m["t_ns"], m["phase"], m["source"]) for _, t, m in log.messages("/mission/phase")]
    assert [p for _, _, p, _ in phases] == ["idle", "takeoff", "follow"]
    assert all(t == t_ns and source == "sitl" for t, t_ns, _, source in phases)
    enabled = [t for _, t, m in log.messages("/events")
               if m["message"] == "follow enabled (CNN output enabled)"]
    assert enabled == [phases[2][0]] == [4_000_000_000]


def test_mission_phases_are_the_commanders():
    assert MISSION_PHASES == typing.get_args(Phase)


def test_hitting_the_ceiling_is_a_crash_phase_for_good(tmp_path):
    scenario = load_scenario("hover")
    scenario = replace(scenario, room=replace(scenario.room, height_m=1.0),
                       mission=replace(scenario.mission, takeoff_height_m=1.5))
    out = tmp_path / "ceiling.mcap"
    summary = World(FlightSpec(scenario), out).run(5.0)
    assert summary.crashed
    log = open_log(out)
    phases = [m for _, _, m in log.messages("/mission/phase")]
    assert [m["phase"] for m in phases] == ["idle", "takeoff", "crashed"]
    crash = phases[-1]
    assert crash["detail"] == "world: the drone hit the ceiling" and crash["source"] == "sitl"
    events = {m["message"]: m["timestamp"] for _, _, m in log.messages("/events")}
    stamp = events["world: the drone hit the ceiling"]
    assert crash["t_ns"] == stamp["sec"] * 1_000_000_000 + stamp["nsec"]


def test_a_world_without_a_log_scores_and_keeps_nothing(tmp_path):
    # The commander's events, the poses and the link bytes leave the STM32 at the tick they
    # come, not in a log task: a world without a log scores the same predictions.
    scenario = replace(load_scenario("kneel"), duration_s=6.0)
    logged = World(FlightSpec(scenario), tmp_path / "logged.mcap").run()
    world = World(FlightSpec(scenario))
    assert not any(task.name.endswith(" log") for task in world.clock.tasks)
    unlogged = world.run()
    assert unlogged.mae is not None and unlogged.mae == logged.mae
    assert unlogged.final_position_m == logged.final_position_m
    app = world.stm32.app
    assert app.commander.events == [] and app.pose_frames == []
    assert world.stm32.rx.chunks == [] and world.gap8_rx.chunks == []
    assert world.phase == "follow"


def _payloads(path: Path):
    return [(topic, t, m) for topic, t, m in open_log(path).messages()]


@pytest.mark.slow
def test_same_seed_same_log_different_seed_different_log(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _, a = fly("hover", tmp_path / "a", seed=3, duration=2.0)
    _, b = fly("hover", tmp_path / "b", seed=3, duration=2.0)
    _, c = fly("hover", tmp_path, seed=4, duration=2.0)
    assert _payloads(a) == _payloads(b)
    imu = lambda p: [m for topic, _, m in _payloads(p) if topic == "/sensors/imu"]  # noqa: E731
    assert imu(a) != imu(c)


@pytest.mark.slow
@pytest.mark.process
def test_a_killed_run_leaves_a_recoverable_log(tmp_path):
    killed = tmp_path / "killed.mcap"
    result = subprocess.run([sys.executable, str(ROOT / "tests" / "scripts" / "kill_at.py"), "kneel", "2",
                             "5.0", str(killed)], cwd=ROOT, capture_output=True)
    assert result.returncode == -signal.SIGKILL
    # The same flight, not killed: what had been written before the kill at 5 s.
    _, full = fly("kneel", tmp_path, seed=2, duration=5.0)
    expected = _payloads(full)
    recovered_log = open_log(killed)
    assert recovered_log.recovered
    recovered = _payloads(killed)
    assert len(recovered) >= 0.9 * len(expected)
    assert recovered == expected[:len(recovered)]


@pytest.mark.slow
def test_waypoints_visit_every_corner(tmp_path):
    summary, out = fly("waypoints", tmp_path, pilot="test")
    assert not summary.crashed
    track = [m["pose"]["position"] for _, _, m in open_log(out).messages("/truth/drone")]
    for wx, wy, wz in load_scenario("waypoints").mission.waypoints_m:
        closest = min(((p["x"] - wx) ** 2 + (p["y"] - wy) ** 2 + (p["z"] - wz) ** 2) ** 0.5
                      for p in track)
        assert closest < 0.1
    phases = [(t, m["phase"]) for _, t, m in open_log(out).messages("/mission/phase")]
    assert phases == [(0, "idle"), (500_000_000, "takeoff"), (4_000_000_000, "waypoints")]


@pytest.mark.parametrize("text, message", [
    ("duration_s = -1", "duration_s must be positive"),
    ("[mission]\nkind = 'loop'", "[mission] kind: expected one of"),
    ("[sensors.imu]\ngyro_nosie = 1", "[sensors.imu] gyro_nosie: unknown key"),
    ("[link]\nbaud = 'fast'", "[link] baud: expected an integer"),
    ("[subject]\nid = 9", "[subject]: id:"),
    ("[subject]\nbehaviour = 'dance'", "[subject] behaviour: 'dance' is neither"),
    ("[[subject.keyframes]]\nt = 0.0\nx = 6.0", "[subject]"),
    ("seed = ", "invalid TOML"),
    ("[room]\nsize_x_m = 0", "[room]: size_x_m must be > 0"),
])
def test_bad_scenarios_name_the_key(text, message):
    with pytest.raises(ConfigError) as info:
        parse_scenario(text, "bad.toml")
    assert message in str(info.value)
    assert str(info.value).startswith("bad.toml: ")


def test_user_scenario_with_inline_keyframes_and_a_behaviour_file(tmp_path):
    walk = tmp_path / "walk.toml"
    walk.write_text('name = "walk"\n[[keyframes]]\nt = 0.0\nx = 6.0\ny = 0.0\nyaw_deg = 180.0\n'
                    'posture = 0.0\n[[keyframes]]\nt = 4.0\nx = 6.0\ny = 1.0\nyaw_deg = 180.0\n'
                    'posture = 0.0\n')
    scenario_file = tmp_path / "mine.toml"
    scenario_file.write_text('name = "mine"\n[subject]\nbehaviour = "walk.toml"\n'
                             '[mission]\nkind = "follow"\n')
    scenario = load_scenario(str(scenario_file))
    assert scenario.behaviour().at(4.0).y_m == pytest.approx(1.0)
    inline = parse_scenario('[[subject.keyframes]]\nt = 0.0\nx = 5.0\ny = 0.5\nyaw = 3.0\n'
                            'posture = 0.0\n')
    assert inline.behaviour().at(10.0).x_m == pytest.approx(5.0)
