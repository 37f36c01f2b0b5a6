"""`perception compare` and `perception table --runs` on hand-made run manifests."""

from __future__ import annotations

import json

import pytest

from perception.cli import main
from perception.compare import CompareError, compare, read_run


def make_run(root, model, seed, z, x=0.5):
    run = root / f"{model}-s{seed}"
    run.mkdir()
    (run / "manifest.json").write_text(json.dumps({
        "model": model, "seed": seed,
        "metrics": {"test": {"r2": {"x": x, "y": 0.7, "z": z, "phi": None}}}}))
    return str(run)


@pytest.fixture
def families(tmp_path):
    z_a = [0.10, 0.20, 0.30, 0.15, 0.25, 0.05]
    gains = [0.05, 0.01, 0.03, 0.06, 0.02, 0.04]      # B better on every seed
    a = [make_run(tmp_path, "stateless", s + 1, z) for s, z in enumerate(z_a)]
    b = [make_run(tmp_path, "mlp", s + 1, z + g) for s, (z, g) in enumerate(zip(z_a, gains))]
    return a, b


def test_six_pairs_all_better_give_the_exact_minimum_p(families):
    a, b = families
    result = compare([read_run(p) for p in a], [read_run(p) for p in b])
    z = next(r for r in result["outputs"] if r["output"] == "z")
    # Exact two-sided signed-rank test, all 6 differences positive: p = 2 / 2**6.
    assert z["wilcoxon_p"] == pytest.approx(2 / 64)
    assert z["median_difference"] == pytest.approx(0.035)     # median of the gains
    assert z["median_a"] == pytest.approx(0.175) and z["median_b"] == pytest.approx(0.21)
    x = next(r for r in result["outputs"] if r["output"] == "x")
    assert x["wilcoxon_p"] is None and x["median_difference"] == 0.0
    assert result["n_pairs"] == 6 and result["min_possible_p"] == pytest.approx(1 / 32)


def test_runs_pair_by_seed_only(tmp_path, families):
    a, b = families
    with pytest.raises(CompareError, match="seeds without a pair: 6"):
        compare([read_run(p) for p in a], [read_run(p) for p in b[:5]])


def test_cli_json_and_bad_run(tmp_path, families, capsys):
    a, b = families
    assert main(["compare", "--a", *a, "--b", *b, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_pairs"] == 6
    with pytest.raises(SystemExit) as exit_:
        main(["compare", "--a", str(tmp_path), "--b", *b])
    assert exit_.value.code == 2
    assert "no manifest.json" in capsys.readouterr().err


def test_few_pairs_are_flagged(families, capsys):
    a, b = families
    assert main(["compare", "--a", *a[:3], "--b", *b[:3]]) == 0
    assert "needs at least 6 pairs" in capsys.readouterr().out


@pytest.mark.slow
def test_table_adds_the_median_r2_on_z(tmp_path, families, capsys):
    a, b = families
    assert main(["table", "--json", "--runs", *a, *b]) == 0
    rows = {r["architecture"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["baseline (stateless)"]["r2_z"] == pytest.approx(0.175)
    assert rows["multi-layer perceptron"]["r2_z"] == pytest.approx(0.21)
    assert rows["single neuron"]["r2_z"] is None
    assert rows["multi-layer perceptron"]["paper_r2_z"] == 0.24
