"""``python -m bench.estimator``: the rows it reports (a smoke run; no timing is asserted)."""

import math

import pytest

from bench.estimator import format_table, main, run_bench


def test_every_case_is_timed_on_both_sides():
    rows = run_bench(repeats=1, block=3)
    assert [r["case"] for r in rows] == ["predict", "flow update (2 scalar updates)",
                                         "ToF update (1 scalar update)"]
    for r in rows:
        assert r["ours_us"] > 0 and r["filterpy_us"] > 0
        assert math.isclose(r["speedup"], r["filterpy_us"] / r["ours_us"])
    assert "filterpy µs" in format_table(rows, 1)


def test_bad_repeats_is_a_usage_error(monkeypatch, capsys):
    monkeypatch.setattr("sys.argv", ["bench.estimator", "--repeats", "0"])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 2 and "must be positive" in capsys.readouterr().err
