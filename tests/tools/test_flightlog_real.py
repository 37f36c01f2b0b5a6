"""The ``flightlog`` tools on one short real flight (the truth-fed oracle GAP8, so its MAE
is ~0): its topics, MAE, plot, tlog and CSV exports."""

from __future__ import annotations

import base64
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from link.parser import FrameParser
from log.reader import read_messages
from tests.tools.flightlog_helpers import (
    mavutil_messages,
    png_size,
    read_csv,
    run_json,
)
from tools.flightlog import tlog
from tools.flightlog_cli import FIGURE_PX


@pytest.fixture(scope="module")
def real_flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 s of the kneel flight with the CNN output enabled at 1.5 s (following starts once
    the drone hovers, ~2 s); the oracle GAP8's predictions are the truth (float32)."""
    from sitl.flightspec import FlightSpec
    from sitl.scenario import load_scenario
    from sitl.world import World

    scenario = load_scenario("kneel")
    scenario = replace(scenario, duration_s=3.0,
                       mission=replace(scenario.mission, cnn_enable_s=1.5))
    path = tmp_path_factory.mktemp("flight") / "kneel.mcap"
    World(FlightSpec(scenario), path).run()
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
    decoded = mavutil_messages(out, monkeypatch)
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
    rows = read_csv(tmp_path / "truth.csv")
    assert len(rows) == len(logged)  # the 100 Hz grid is the truth log's own clock
    for row in rows:
        p = logged[int(row["t_ns"])]["pose"]["position"]
        assert [float(row[f"/truth/drone.pose.position.{a}"]) for a in "xyz"] == [
            p["x"], p["y"], p["z"]]
    frames = read_csv(tmp_path / "perception.csv")
    errors = [abs(float(r["z"]) - float(r["truth_z"])) for r in frames]
    assert len(frames) == report["csv"]["rows"]["perception.csv"] and max(errors) < 1e-6
