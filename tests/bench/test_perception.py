"""``perception bench``: the rows and keys it reports (a smoke run with tiny repeats; no
timing is asserted), its speed-up arithmetic and its repeat bookkeeping."""

import math

import pytest

from bench.perception import GAP8_MS, REPEATS, BenchRow, run_bench, time_interleaved
from perception import cli, cli_parser

ROW_KEYS = {"name", "value", "unit", "anchor", "anchor_value", "speedup", "vs_eager", "repeats"}


@pytest.mark.slow
def test_smoke_run_reports_every_row_with_its_anchor():
    result = run_bench(1, block=1, train_epochs=1, train_batches=1, models=("stateless",),
                       dataset_samples=34, dataset_repeats=1)
    rows = {r["name"]: r for r in result["rows"]}
    assert set(rows) == {
        "renderer, follow at 1.5 m", "renderer, follow at 6 m",
        "inference stateless, stock eager torch float", "inference stateless, runtime float",
        "inference stateless, runtime int8", "dataset generation, 34 samples, 1 worker",
        "training mlp, batch 64 with augmentation, 2 threads"}
    for row in rows.values():
        assert set(row) == ROW_KEYS
        assert math.isfinite(row["value"]) and row["value"] > 0
    assert rows["inference stateless, runtime int8"]["anchor_value"] == GAP8_MS
    eager = rows["inference stateless, stock eager torch float"]
    int8 = rows["inference stateless, runtime int8"]
    assert eager["vs_eager"] is None
    assert int8["vs_eager"] == pytest.approx(eager["value"] / int8["value"])
    assert set(result["machine"]) == {"cpus", "torch", "quantized_engine"}


def test_speedup_is_how_many_times_faster_than_the_anchor():
    assert BenchRow("t", 0.5, "ms/frame", "GAP8", 20.8, 3).speedup == pytest.approx(41.6)
    assert BenchRow("r", 135.0, "images/s", "ref", 270.0, 3).speedup == pytest.approx(0.5)
    assert BenchRow("d", 3000.0, "samples/s", "target", 2000.0, 3).speedup == pytest.approx(1.5)


def test_interleaved_timing_runs_one_untimed_block_then_the_repeats():
    calls = {"a": 0, "b": 0}

    def count(key):
        def call():
            calls[key] += 1
        return call

    medians = time_interleaved({"a": count("a"), "b": count("b")}, repeats=3, block=5)
    assert calls == {"a": 20, "b": 20}
    assert set(medians) == {"a", "b"} and all(v >= 0 for v in medians.values())


def test_cli_help_defaults_and_bad_repeats(capsys):
    assert cli_parser.BENCH_REPEATS == REPEATS
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["bench", "--repeats", "0"])
    assert exit_info.value.code == 2
    assert "must be positive" in capsys.readouterr().err
