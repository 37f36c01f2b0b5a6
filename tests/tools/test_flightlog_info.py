"""``flightlog info``, the recovery of a cut log, bad input (one line, exit 2), and the
Foxglove layout's references to the log's topics and fields."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from log import foxglove, schemas
from log.schemas import SCHEMAS, TOPICS
from tests.tools.flightlog_helpers import (
    MS,
    Q0,
    REPO,
    constant_error_flight,
    flight_meta,
    prediction,
    run_cli,
    run_json,
    truth,
    write_log,
)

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
