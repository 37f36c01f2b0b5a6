"""Parameter, memory and MAC counts measured on the modules themselves (paper Table 1).

MACs are counted by forward hooks on every ``nn.Conv2d`` and ``nn.Linear`` during one
forward pass, so they follow whatever the modules really compute:

- convolution: output elements x (in_channels / groups) x kernel rows x kernel columns;
- linear: output elements x in_features.

Bias additions, batch norm, ReLU, pooling and concatenation are not MACs. With this
convention the baseline is docs/reference.md §2's 14,138,880 MACs and the MLP variant's delta the
paper's +104 (8 + 64 + 32). The same convention makes the ``fc`` variant's MAC delta
53,920, not the 53,952 of its parameters (docs/reference.md §1 gives 53,952 for both): its 32
hidden biases are parameters but no multiplications. Both read as the paper's "+54 k".

Memory is the paper's: one byte per parameter (int8). Batch-norm parameters are not
counted: the deployed int8 network folds each BN into its convolution's requantisation, and
without them the baseline is 303,396 B, 1.1 % from the paper's 300.0 k (304,356 B with them,
1.5 %). No fusion variant adds or removes a BN, so the deltas are the same either way.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from perception.node.models import MODEL_NAMES, Frontnet, build_model

_BATCH_NORMS = (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d)


def count_parameters(model: nn.Module, *, include_bn: bool = True) -> int:
    """Number of parameters; buffers such as BN running statistics are not weights.
    ``include_bn=False`` leaves out the affine weight and bias of every BN."""
    skipped = set()
    if not include_bn:
        skipped = {id(p) for m in model.modules() if isinstance(m, _BATCH_NORMS)
                   for p in m.parameters(recurse=False)}
    return sum(p.numel() for p in model.parameters() if id(p) not in skipped)


def memory_bytes(model: nn.Module) -> int:
    """Weight memory of the int8 model in bytes: one per parameter, BN folded (module doc)."""
    return count_parameters(model, include_bn=False)


def _layer_macs(module: nn.Module, output: Tensor, batch: int) -> int:
    per_sample_outputs = output.numel() // batch
    if isinstance(module, nn.Conv2d):
        kh, kw = module.kernel_size
        return per_sample_outputs * (module.in_channels // module.groups) * kh * kw
    return per_sample_outputs * module.in_features


def count_macs(model: nn.Module, *inputs: Tensor | None) -> int:
    """MACs per sample of one forward pass ``model(*inputs)``; the first input's leading
    dimension is the batch. The model runs in eval mode under ``no_grad`` (so BN running
    statistics are not touched) and gets its training mode back; the hooks are removed."""
    batch = inputs[0].shape[0]
    total = 0

    def hook(module: nn.Module, _args: tuple, output: Tensor) -> None:
        nonlocal total
        total += _layer_macs(module, output, batch)

    handles = [m.register_forward_hook(hook) for m in model.modules()
               if isinstance(m, (nn.Conv2d, nn.Linear))]
    was_training = model.training
    try:
        model.eval()
        with torch.no_grad():
            model(*inputs)
    finally:
        model.train(was_training)
        for handle in handles:
            handle.remove()
    return total


@dataclass(frozen=True)
class Cost:
    """What one model costs: parameters with and without BN, int8 memory [B], MACs per frame."""

    params_with_bn: int
    params_without_bn: int
    memory_bytes: int
    macs: int


def model_cost(model: Frontnet) -> Cost:
    """The :class:`Cost` of a Frontnet variant, measured on one zero frame."""
    return Cost(
        params_with_bn=count_parameters(model, include_bn=True),
        params_without_bn=count_parameters(model, include_bn=False),
        memory_bytes=memory_bytes(model),
        macs=count_macs(model, *model.example_inputs()),
    )


@dataclass(frozen=True)
class PaperFigure:
    """A number as the paper prints it: ``value`` known to ``resolution`` (54 k: 54000, 1000)."""

    value: int
    resolution: int

    def matches(self, measured: int) -> bool:
        """Whether ``measured`` reads as this figure at the paper's precision."""
        return round(measured / self.resolution) * self.resolution == self.value


# The only typed-in numbers: the paper's Table 1 (docs/reference.md §1), pitch as the one state
# input. The baseline row holds absolute values (300.0 k B, 14.00 M MAC), the others deltas.
PAPER_BASELINE = (PaperFigure(300_000, 100), PaperFigure(14_000_000, 10_000))
PAPER_DELTAS = {
    "single": (PaperFigure(4, 1), PaperFigure(4, 1)),
    "fc": (PaperFigure(54_000, 1_000), PaperFigure(54_000, 1_000)),
    "double": (PaperFigure(800, 1), PaperFigure(3_000_000, 1_000_000)),
    "mlp": (PaperFigure(120, 1), PaperFigure(104, 1)),
}
PAPER_STATE_SIZE = 1
#: The paper's Table 1 R² on z (offline D2H test set), beside which ``perception table
#: --runs`` puts ours.
PAPER_R2_Z = {"stateless": -0.58, "single": 0.20, "fc": 0.20, "double": 0.11, "mlp": 0.24}
BASELINE_TOLERANCE = 0.02
"""The acceptance bound on the baseline: within 2 % of the paper's 300.0 k B and 14.00 M MAC."""

ARCHITECTURES = {
    "stateless": "baseline (stateless)",
    "single": "single neuron",
    "fc": "fully connected",
    "double": "double input",
    "mlp": "multi-layer perceptron",
}


@dataclass(frozen=True)
class Table1Row:
    """One row of Table 1 as measured, with the paper's figures beside it. The baseline's
    deltas are 0 and its paper figures absolute; every other row's paper figures are deltas."""

    name: str
    architecture: str
    cost: Cost
    delta_params: int
    delta_macs: int
    paper_params: PaperFigure
    paper_macs: PaperFigure

    @property
    def is_baseline(self) -> bool:
        return self.name == "stateless"

    def ratios(self) -> tuple[float, float]:
        """Measured / paper memory and MACs (baseline: absolute; other rows: deltas)."""
        params, macs = ((self.cost.memory_bytes, self.cost.macs) if self.is_baseline
                        else (self.delta_params, self.delta_macs))
        return params / self.paper_params.value, macs / self.paper_macs.value

    def matches(self) -> tuple[bool, bool]:
        """Baseline: within :data:`BASELINE_TOLERANCE`; deltas: equal at the paper's precision."""
        if self.is_baseline:
            params, macs = self.ratios()
            return abs(params - 1) <= BASELINE_TOLERANCE, abs(macs - 1) <= BASELINE_TOLERANCE
        return (self.paper_params.matches(self.delta_params),
                self.paper_macs.matches(self.delta_macs))

    def to_json(self) -> dict[str, int | str]:
        paper_delta = (0, 0) if self.is_baseline else (self.paper_params.value,
                                                       self.paper_macs.value)
        return {
            "architecture": self.architecture,
            "params": self.cost.memory_bytes,
            "macs": self.cost.macs,
            "delta_params": self.delta_params,
            "delta_macs": self.delta_macs,
            "paper_delta_params": paper_delta[0],
            "paper_delta_macs": paper_delta[1],
        }


def table1(state_size: int = PAPER_STATE_SIZE) -> list[Table1Row]:
    """Table 1 rebuilt from freshly built modules, one row per :data:`MODEL_NAMES` entry.
    Params are int8 memory bytes (:func:`memory_bytes`); the paper's figures are for
    ``state_size == 1``."""
    costs = {name: model_cost(build_model(name, state_size)) for name in MODEL_NAMES}
    base = costs["stateless"]
    return [
        Table1Row(name, ARCHITECTURES[name], cost,
                  cost.memory_bytes - base.memory_bytes, cost.macs - base.macs,
                  *PAPER_DELTAS.get(name, PAPER_BASELINE))
        for name, cost in costs.items()
    ]
