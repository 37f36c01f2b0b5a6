"""Camera logging (``[log] camera_every``, ``--camera-log``): the log keeps every Nth
frame, or all, or none, and what it keeps never changes the flight."""

from __future__ import annotations

from dataclasses import replace

import pytest

from log.reader import open_log
from sitl.cli import main
from sitl.flightspec import FlightSpec
from sitl.scenario import LogSetup, load_scenario
from sitl.world import World
from tools.digest import log_digest


def _fly(tmp_path, every: int):
    scenario = load_scenario("kneel")
    scenario = replace(scenario, duration_s=3.0, log=replace(scenario.log, camera_every=every))
    out = tmp_path / f"every{every}.mcap"
    World(FlightSpec(scenario, "stateful"), out).run()
    log = open_log(out)
    frames = [t for _, t, _ in log.messages("/camera/image")]
    return frames, log_digest(log)


@pytest.mark.slow
@pytest.mark.process
def test_every_nth_frame_is_logged_and_the_flight_is_the_same(tmp_path):
    all_frames, all_digest = _fly(tmp_path, 1)
    tenth, tenth_digest = _fly(tmp_path, 10)
    none, none_digest = _fly(tmp_path, 0)
    assert len(all_frames) > 100            # 47.6 frames/s
    assert tenth == all_frames[::10]        # the first frame, then every 10th
    assert none == [] and "/camera/image" not in none_digest
    for digest in (tenth_digest, none_digest):
        assert {t: h for t, h in digest.items() if t not in ("*", "/camera/image")} == {
            t: h for t, h in all_digest.items() if t not in ("*", "/camera/image")}


def test_the_default_keeps_every_tenth_frame():
    assert LogSetup().camera_every == 10
    with pytest.raises(ValueError, match="camera_every"):
        LogSetup(camera_every=-1)


@pytest.mark.parametrize("value", ["0", "-3", "some", "1.5"])
def test_a_bad_camera_log_is_one_line_and_exit_2(value, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--camera-log", value])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--camera-log" in err


def test_a_campaign_passes_its_camera_logging_to_every_flight():
    from sitl.campaign import GridFlight

    spec = GridFlight("kneel", "stateful", 2, 0)
    assert spec.scenario_config(None).log.camera_every == LogSetup().camera_every
    assert spec.scenario_config(None, 0).log.camera_every == 0
