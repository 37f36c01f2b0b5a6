"""``sitl campaign``: the seed rule, a tiny campaign on the local pool and on Ray, resuming,
and failures reported per flight."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from log.reader import open_log, read_metadata
from sitl.campaign import (
    MANIFEST_NAME,
    CampaignGrid,
    CampaignOptions,
    FlightRunner,
    GridFlight,
    RunnerSettings,
    flight_seed,
    run_campaign,
)
from sitl.cli import main

ROOT = Path(__file__).resolve().parents[2]
#: 2 flights × 2 workers, the truth-fed GAP8, 6 s each (the follow phase starts at 4 s).
TINY = ("--subjects", "kneel", "--models", "oracle", "--subject-ids", "1", "--flights", "2",
        "--duration", "6", "--workers", "2")
TINY_GRID = CampaignGrid(scenarios=("kneel",), models=("oracle",), subject_ids=(1,), flights=2,
                         duration_s=6.0)
#: kneel = 2 in the seed's millions, subject 1 in its thousands, the flight index last.
TINY_SEEDS = [2_001_000, 2_001_001]


def campaign(out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sitl.cli", "campaign", *TINY, *args,
                           "--out", str(out), "--json"], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)


def manifest(out: Path) -> dict:
    return json.loads((out / MANIFEST_NAME).read_text())


def log_times(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in out.glob("*.mcap")}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, dict]:
    """The tiny campaign flown once on the local pool: its folder and its report."""
    out = tmp_path_factory.mktemp("local") / "tiny"
    result = campaign(out)
    assert result.returncode == 0, result.stderr
    return out, json.loads(result.stdout)


def test_seeds_follow_the_documented_rule_and_pair_the_models():
    specs = CampaignGrid().specs()
    assert len(specs) == 60   # 2 scenarios × 2 models × 3 subjects × 5 flights
    assert flight_seed("kneel", 3, 4) == 2_003_004 and flight_seed("stand", 1, 0) == 1_001_000
    by_condition: dict[tuple, dict[str, int]] = {}
    for spec in specs:
        condition = (spec.scenario, spec.subject_id, spec.flight)
        by_condition.setdefault(condition, {})[spec.model] = spec.seed
    assert len(by_condition) == 30
    # The stateful and stateless flight of a pair share their seed; no two pairs do.
    assert all(seeds["stateful"] == seeds["stateless"] for seeds in by_condition.values())
    assert len({seeds["stateful"] for seeds in by_condition.values()}) == 30
    assert len({spec.log_name for spec in specs}) == 60
    assert specs[0].log_name == "stand_stateful_subject1_flight0_s1001000.mcap"


@pytest.mark.slow
@pytest.mark.process
def test_tiny_local_campaign_writes_logs_and_manifest(tiny):
    out, report = tiny
    assert (report["flights"], report["ok"], report["failed"], report["ran"]) == (2, 2, 0, 2)
    data = manifest(out)
    assert data["grid"] == TINY_GRID.to_dict() and data["campaign"] == "tiny"
    assert [e["seed"] for e in data["flights"]] == TINY_SEEDS
    for k, entry in enumerate(data["flights"]):
        log = out / entry["log"]
        assert entry["status"] == "ok" and entry["log_bytes"] == log.stat().st_size
        assert entry["summary"]["seed"] == TINY_SEEDS[k]
        meta = read_metadata(log)
        assert (meta["campaign"], meta["flight"], meta["model"], meta["seed"]) == (
            "tiny", str(k), "oracle", str(TINY_SEEDS[k]))
        summary = open_log(log).summary()
        assert not summary.recovered and summary.message_count == entry["summary"]["messages"]
    # The group's row is the mean over its flights, output by output.
    summaries = [e["summary"] for e in data["flights"]]
    assert report["groups"] == [{
        "scenario": "kneel", "model": "oracle", "flights": 2,
        "mae": {k: pytest.approx((summaries[0]["mae"][k] + summaries[1]["mae"][k]) / 2)
                for k in ("x", "y", "z", "phi")},
        "final_horizontal_error_m": pytest.approx(sum(
            s["final_horizontal_error_m"] for s in summaries) / 2)}]


@pytest.mark.slow
@pytest.mark.process
def test_rerun_skips_every_done_flight(tiny):
    out, _ = tiny
    before, times = manifest(out), log_times(out)
    result = campaign(out)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert (report["ran"], report["skipped"], report["ok"]) == (0, 2, 2)
    assert log_times(out) == times and manifest(out)["flights"] == before["flights"]


@pytest.mark.slow
@pytest.mark.process
def test_another_grid_in_the_same_folder_is_a_clear_error(tiny, capsys):
    out, _ = tiny
    code = main(["campaign", *TINY, "--flights", "3", "--out", str(out)])   # the last wins
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith("sitl: error: ") and "flights 2 there, 3 here" in err[0]


@pytest.mark.slow
@pytest.mark.process
def test_a_failing_flight_is_reported_and_the_others_complete(tmp_path):
    out = tmp_path / "broken"
    out.mkdir()
    blocked = out / "kneel_oracle_subject1_flight1_s2001001.mcap"
    blocked.mkdir()   # the log cannot be written where a folder stands
    result = campaign(out)
    assert result.returncode == 1, result.stderr
    report = json.loads(result.stdout)
    assert (report["ok"], report["failed"]) == (1, 1)
    assert report["failures"][0]["flight"] == blocked.stem
    assert "IsADirectoryError" in report["failures"][0]["error"]
    entries = manifest(out)["flights"]
    assert [e["status"] for e in entries] == ["ok", "failed"]
    # Fixed, the rerun flies the failed flight only.
    blocked.rmdir()
    times = log_times(out)
    result = campaign(out)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["ran"] == 1
    assert log_times(out)[entries[0]["log"]] == times[entries[0]["log"]]
    assert [e["status"] for e in manifest(out)["flights"]] == ["ok", "ok"]


@pytest.mark.slow
def test_a_runner_keeps_one_node_for_both_models_and_replaces_a_failed_one(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_text("not a model")
    runner = FlightRunner(RunnerSettings(str(tmp_path), "t", 1.0, False), start_node=True)
    try:
        first = runner.node.pid
        results = [runner.fly(GridFlight("kneel", m, 1, 0)) for m in ("stateful", "stateless")]
        assert [(r.status, r.summary["model"]) for r in results] == [
            ("ok", "stateful"), ("ok", "stateless")]
        assert all(r.summary["frames"] > 0 for r in results)   # the node answered
        assert runner.node.pid == first and runner.node.alive
        bad = runner.fly(GridFlight("kneel", str(junk), 1, 0))
        assert bad.status == "failed" and bad.error.startswith("perception node: ")
        assert runner.node is None
        after = runner.fly(GridFlight("kneel", "stateful", 1, 1))
        assert after.status == "ok" and runner.node.pid != first
    finally:
        runner.close()
    assert runner.node is None


@pytest.mark.process
@pytest.mark.parametrize("args, fragment", [
    (["--subjects", "sit"], "--subjects: unknown scenario 'sit'"),
    (["--models", "oracle,nothere.pt"], "nothere.pt: no such model"),
    (["--subject-ids", "1,x"], "--subject-ids: expected a comma-separated list of int"),
    (["--models", "oracle", "--address", "127.0.0.1:6379"], "--address needs --executor ray"),
])
def test_bad_input_is_a_one_line_error(tmp_path, capsys, args, fragment):
    code = main(["campaign", *args, "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and fragment in err[0], err
    assert not (tmp_path / "c").exists()


@pytest.mark.slow
@pytest.mark.process
@pytest.mark.ray
def test_ray_campaign_gives_the_same_logs(tiny, tmp_path):
    ray = pytest.importorskip("ray")
    out = tmp_path / "tiny"   # the same campaign name: the same log metadata
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    try:
        report = run_campaign(CampaignOptions(TINY_GRID, out, executor="ray", workers=2),
                              progress=False)
    finally:
        ray.shutdown()
    assert (report.ok, report.failed, report.ran) == (2, 0, 2)
    local_out, _ = tiny
    for entry in manifest(out)["flights"]:
        # Lockstep flights are deterministic: the same flight gives the same bytes anywhere.
        assert (out / entry["log"]).read_bytes() == (local_out / entry["log"]).read_bytes()
