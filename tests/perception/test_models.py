"""PULP-Frontnet and its fusion variants: shapes, the exact counts of Table 1, the hook
MAC counter against hand arithmetic, use of the state, and ``perception table``.

Expected counts are worked out from the layer shapes in docs/reference.md §2 (not read off the code):
- convs (no bias): 5*5*1*32 + 9*(32*32 + 32*32 + 32*64 + 64*64 + 64*128 + 128*128) = 295,712;
  FC 1920*4 + 4 = 7,684; total 303,396; BN adds 2 * (32 + 2*32 + 2*64 + 2*128) = 960.
- MACs: 48*80*32*25 + 12*20*32*(32*9 + 32*9) + 6*10*64*(32*9 + 64*9)
  + 3*5*128*(64*9 + 128*9) + 1920*4 = 14,138,880.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from perception import cli
from perception.macs import (
    count_macs,
    count_parameters,
    memory_bytes,
    model_cost,
    table1,
)
from perception.node.models import MODEL_NAMES, build_model

ROOT = Path(__file__).resolve().parents[2]
STATEFUL = [name for name in MODEL_NAMES if name != "stateless"]


def delta(name: str, s: int) -> tuple[int, int]:
    """(params, MACs) a variant adds to the baseline for a state of size s, by hand.

    single: s more weights in the last FC. fc: FC (1920+s)->32 with bias and FC 32->4 with
    bias replace FC 1920->4 with bias; its MACs count weights only, so 32 fewer than the
    params (the 32 hidden biases). double: s more input channels of the 5x5 conv, applied
    at 48*80 output positions. mlp: FC s->8 and 8->8 with biases, plus 8 more inputs of the
    last FC.
    """
    return {
        "single": (4 * s, 4 * s),
        "fc": ((1920 + s) * 32 + 32 + 32 * 4 + 4 - (1920 * 4 + 4),
               (1920 + s) * 32 + 32 * 4 - 1920 * 4),
        "double": (25 * 32 * s, 25 * 32 * s * 48 * 80),
        "mlp": (8 * s + 8 + 8 * 8 + 8 + 8 * 4, 8 * s + 8 * 8 + 8 * 4),
    }[name]


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


# --- shapes -------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("state_size", [1, 2])
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_output_shape(name, state_size):
    model = build_model(name, state_size).eval()
    image = torch.rand(3, 1, 96, 160) * 255
    state = torch.randn(3, state_size) if name != "stateless" else None
    assert model(image, state).shape == (3, 4)


def test_backbone_feature_maps_match_the_reference():
    shapes = []
    backbone = build_model("stateless").backbone
    for stage in list(backbone)[:-1]:  # all but the flatten
        stage.register_forward_hook(lambda _m, _i, out: shapes.append(tuple(out.shape[1:])))
    assert backbone(torch.zeros(1, 1, 96, 160)).shape == (1, 1920)
    assert shapes == [(32, 48, 80), (32, 24, 40), (32, 12, 20), (64, 6, 10), (128, 3, 5)]


def test_convs_have_no_bias():
    convs = [m for m in build_model("mlp").modules() if isinstance(m, nn.Conv2d)]
    assert len(convs) == 7 and all(conv.bias is None for conv in convs)


# --- counts -------------------------------------------------------------------------------

def test_baseline_counts():
    model = build_model("stateless")
    assert count_parameters(model, include_bn=True) == 304_356
    assert count_parameters(model, include_bn=False) == 303_396 == memory_bytes(model)
    assert count_macs(model, *model.example_inputs()) == 14_138_880


@pytest.mark.slow
@pytest.mark.parametrize("state_size", [1, 2])
@pytest.mark.parametrize("name", STATEFUL)
def test_fusion_deltas(name, state_size):
    base = model_cost(build_model("stateless"))
    cost = model_cost(build_model(name, state_size))
    assert (cost.memory_bytes - base.memory_bytes, cost.macs - base.macs) == delta(name, state_size)
    # No variant adds a BN, so counting BN or not leaves the deltas alone.
    assert cost.params_with_bn - cost.params_without_bn == 960


def test_pitch_deltas_are_the_papers():
    """Table 1 with pitch: exact where the paper is exact, and the fc MACs are 53,920, not
    the 53,952 params: hidden-layer biases are not multiplications (the same convention
    that gives the MLP its +104 MACs rather than +120)."""
    assert {n: delta(n, 1) for n in STATEFUL} == {
        "single": (4, 4), "fc": (53_952, 53_920), "double": (800, 3_072_000), "mlp": (120, 104)}


def test_hook_counter_on_a_hand_computed_net():
    net = nn.Sequential(
        nn.Conv2d(2, 4, 3),                      # 2x6x7 -> 4x4x5: 80 outputs * 2*3*3 = 1440
        nn.ReLU(),
        nn.Conv2d(4, 4, 3, padding=1, groups=2),  # 4x4x5: 80 outputs * (4/2)*3*3 = 1440
        nn.BatchNorm2d(4),                       # not a MAC
        nn.Flatten(),
        nn.Linear(80, 5),                        # 5 * 80 = 400
        nn.Linear(5, 3, bias=False),             # 3 * 5 = 15
    )
    before = {k: v.clone() for k, v in net.state_dict().items()}
    assert count_macs(net, torch.randn(3, 2, 6, 7)) == 1440 + 1440 + 400 + 15  # per sample
    assert count_parameters(net) == (2*4*9 + 4) + (2*4*9 + 4) + 8 + (80*5 + 5) + 15
    assert count_parameters(net, include_bn=False) == count_parameters(net) - 8
    # The counter leaves no hooks behind, keeps training mode and the BN statistics.
    assert net.training and not any(m._forward_hooks for m in net.modules())
    assert all(torch.equal(v, before[k]) for k, v in net.state_dict().items())


# --- behaviour ----------------------------------------------------------------------------

@pytest.mark.parametrize("state_size", [1, 2])
@pytest.mark.parametrize("name", STATEFUL)
def test_stateful_models_use_the_state(name, state_size):
    model = build_model(name, state_size).eval()
    image = torch.rand(2, 1, 96, 160) * 255
    with torch.no_grad():
        low = model(image, torch.full((2, state_size), -0.3))
        high = model(image, torch.full((2, state_size), 0.3))
    assert not torch.allclose(low, high)


def test_stateless_ignores_the_state():
    model = build_model("stateless").eval()
    image = torch.rand(2, 1, 96, 160) * 255
    with torch.no_grad():
        assert torch.equal(model(image, None), model(image, torch.full((2, 1), 0.3)))


@pytest.mark.parametrize("name", STATEFUL)
def test_stateful_model_without_state_is_a_clear_error(name):
    model = build_model(name)
    with pytest.raises(ValueError, match="needs a state"):
        model(torch.zeros(1, 1, 96, 160), None)
    with pytest.raises(ValueError, match="state must be 1 x 1"):
        model(torch.zeros(1, 1, 96, 160), torch.zeros(1, 2))


def test_bad_image_and_bad_arguments():
    with pytest.raises(ValueError, match="image must be N x 1 x 96 x 160"):
        build_model("stateless")(torch.zeros(1, 1, 96, 96))
    with pytest.raises(ValueError, match="unknown model"):
        build_model("resnet")
    with pytest.raises(ValueError, match="state_size"):
        build_model("mlp", 0)


def test_initialisation_follows_the_callers_seed():
    torch.manual_seed(7)
    a = build_model("mlp").state_dict()
    torch.manual_seed(7)
    b = build_model("mlp").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


# --- perception table ---------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.process
def test_table_json_keys_and_values():
    result = subprocess.run([sys.executable, "-m", "perception.cli", "table", "--json"],
                            capture_output=True, text=True, timeout=120, cwd=ROOT, check=False)
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)
    assert [set(r) for r in rows] == [{"architecture", "params", "macs", "delta_params",
                                       "delta_macs", "paper_delta_params",
                                       "paper_delta_macs"}] * 5
    by_arch = {r["architecture"]: r for r in rows}
    base = by_arch["baseline (stateless)"]
    assert (base["params"], base["macs"]) == (303_396, 14_138_880)
    assert abs(base["params"] / 300_000 - 1) < 0.02 and abs(base["macs"] / 14_000_000 - 1) < 0.02
    got = {a: (r["delta_params"], r["delta_macs"], r["paper_delta_params"], r["paper_delta_macs"])
           for a, r in by_arch.items()}
    assert got == {
        "baseline (stateless)": (0, 0, 0, 0),
        "single neuron": (4, 4, 4, 4),
        "fully connected": (53_952, 53_920, 54_000, 54_000),
        "double input": (800, 3_072_000, 800, 3_000_000),
        "multi-layer perceptron": (120, 104, 120, 104),
    }


def test_every_row_matches_the_paper():
    assert all(all(row.matches()) for row in table1(1))


def test_table_text_and_state_size(capsys):
    assert cli.main(["table", "--state-size", "2"]) == 0
    out = capsys.readouterr().out
    assert "state size 2" in out and "+6,144,000" in out  # double input, two state planes


@pytest.mark.parametrize("argv", [["--help"], ["table", "--help"]])
def test_help(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 0 and "usage: perception" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [[], ["bogus"], ["table", "--state-size", "0"],
                                  ["table", "--state-size", "two"], ["table", "--frobnicate"]])
def test_bad_input_is_one_line_and_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.startswith("perception") and err.count("\n") == 1
