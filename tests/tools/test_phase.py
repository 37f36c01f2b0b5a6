"""/mission/phase in the flight-log tools: the CNN enable is the first ``follow`` phase, a
crash is a ``crashed`` phase; logs without the topic (older logs) are read by their
/events text, and a log with it never is."""

from __future__ import annotations

from pathlib import Path

import pytest

from log import foxglove, schemas
from log.reader import open_log
from tests.tools.flightlog_helpers import (
    MS,
    Q0,
    flight_meta,
    prediction,
    run_json,
    truth,
    write_log,
)
from tools.flightlog import hold
from tools.flightlog.events import PHASE_TOPIC, Timeline
from tools.flightlog.meta import read_meta


@pytest.fixture
def phase_topic(monkeypatch: pytest.MonkeyPatch) -> None:
    """/mission/phase in the writer's topic table, where this checkout's schemas lack it
    (the reader does not look at the schema)."""
    if PHASE_TOPIC not in schemas.TOPICS:
        monkeypatch.setitem(schemas.TOPICS, PHASE_TOPIC, "statefly.PoseTruth")


def phase(t_ns: int, name: str, detail: str = "") -> tuple[str, int, dict]:
    return (PHASE_TOPIC, t_ns, {"t_ns": t_ns, "phase": name, "detail": detail,
                                "source": "sitl"})


def event(t_ns: int, text: str) -> tuple[str, int, dict]:
    return ("/events", t_ns, foxglove.log_line(t_ns, schemas.LogLevel.INFO, text, "stm32"))


def frames(errors_before: float, errors_after: float, switch_ns: int) -> list:
    """Ten frames 21 ms apart; every prediction off by ``errors_before`` before
    ``switch_ns`` (capture time) and by ``errors_after`` from it on."""
    messages = []
    for i in range(10):
        capture = (i + 1) * 21 * MS
        error = errors_before if capture < switch_ns else errors_after
        pose = (2.0, 0.1, 0.4, 0.2)
        messages.append(("/perception/truth", capture, truth(capture, pose)))
        messages.append(("/perception/prediction", capture + 30 * MS,
                         prediction(capture, tuple(p + error for p in pose))))
    return messages


def test_the_first_follow_phase_is_t0_and_the_text_is_not_read(tmp_path: Path, capsys,
                                                               phase_topic) -> None:
    # The follow phase starts at 100 ms (frames from 105 ms: 6 of 10); an /events line
    # that says "follow enabled" at 30 ms, and the plan's 0 s, must both be ignored.
    messages = frames(1.0, 0.2, 100 * MS) + [
        phase(0, "idle"), phase(10 * MS, "takeoff"), phase(100 * MS, "follow"),
        phase(150 * MS, "hold"), phase(170 * MS, "follow"),
        event(30 * MS, "follow enabled (CNN output enabled)")]
    log = write_log(tmp_path / "p.mcap", flight_meta("stateful", cnn_enable_s=0.0), messages)
    flight = run_json(capsys, "mae", str(log))["flights"][0]
    assert flight["n"] == 6 and flight["mae"]["z"] == pytest.approx(0.2)
    info = run_json(capsys, "info", str(log))
    assert info["cnn_enabled_ns"] == 100 * MS
    assert [p["phase"] for p in info["phases"]] == ["idle", "takeoff", "follow", "hold",
                                                    "follow"]


def test_an_older_log_falls_back_to_the_follow_enabled_event(tmp_path: Path, capsys) -> None:
    messages = frames(1.0, 0.2, 100 * MS) + [event(100 * MS, "follow enabled (CNN output "
                                                             "enabled)")]
    log = write_log(tmp_path / "old.mcap", flight_meta("stateful", cnn_enable_s=0.0),
                    messages)
    assert run_json(capsys, "mae", str(log))["flights"][0]["n"] == 6
    assert run_json(capsys, "info", str(log))["phases"] == []


def test_a_log_with_phases_but_no_follow_uses_the_planned_enable(tmp_path: Path, capsys,
                                                                 phase_topic) -> None:
    messages = frames(1.0, 0.2, 63 * MS) + [phase(0, "idle"), phase(10 * MS, "hover")]
    log = write_log(tmp_path / "h.mcap", flight_meta("stateful", cnn_enable_s=0.063),
                    messages)
    assert run_json(capsys, "mae", str(log))["flights"][0]["n"] == 8


def _hover_in_front(path: Path, extra: list) -> Path:
    """The drone on the paper's target (head at (6, 0, 1.5) facing −x) for 5 s."""
    messages = list(extra)
    head, drone, facing_minus_x = (6.0, 0.0, 1.5), (4.7, 0.0, 1.5), (0.0, 0.0, 0.0, 1.0)
    for i in range(501):
        t_ns = i * 10 * MS
        messages.append(("/truth/drone", t_ns, foxglove.pose_in_frame(t_ns, "world", drone, Q0)))
        messages.append(("/truth/subject", t_ns, foxglove.pose_in_frame(
            t_ns, "world", head, facing_minus_x)))
    return write_log(path, flight_meta("stateful", "stand", cnn_enable_s=1.0), messages)


def test_a_crash_is_the_crashed_phase(tmp_path: Path, phase_topic) -> None:
    crash_text = event(4000 * MS, "world: the drone hit the person")
    cases = {
        "phase.mcap": ([phase(0, "idle"), phase(1000 * MS, "follow"),
                        phase(4000 * MS, "crashed", "world: the drone hit the person")], True),
        # A log with the topic is never judged by its text: no crashed phase, no crash.
        "text_only.mcap": ([phase(0, "idle"), phase(1000 * MS, "follow"), crash_text], False),
        # An older log (no topic) is: the world's wording.
        "older.mcap": ([event(1000 * MS, "follow enabled"), crash_text], True),
        "older_ok.mcap": ([event(1000 * MS, "follow enabled")], False),
    }
    for name, (extra, crashed) in cases.items():
        path = _hover_in_front(tmp_path / name, extra)
        f = hold.flight_hold(open_log(path), str(path))
        assert (f.crashed, f.holds) == (crashed, not crashed), name
        assert f.duration_s == pytest.approx(4.0), name  # t = 0 at 1 s in every case


def test_phase_times_come_from_t_ns_else_a_timestamp_else_the_log_time(tmp_path: Path) -> None:
    timeline = Timeline()
    timeline.add(PHASE_TOPIC, 900, {"phase": "follow", "detail": "",
                                    "timestamp": {"sec": 0, "nsec": 700}})
    timeline.add(PHASE_TOPIC, 800, {"phase": "follow", "detail": "", "t_ns": 750})
    timeline.add(PHASE_TOPIC, 600, {"phase": "crashed", "detail": "tipped over"})
    meta = read_meta(open_log(write_log(tmp_path / "m.mcap", flight_meta("stateful"), [])))
    assert [p.t_ns for p in timeline.phases] == [700, 750, 600]
    assert timeline.enable_ns(meta) == 700 and timeline.crashed and timeline.structured
