"""Int8 PULP-Frontnet, as the GAP8 runs it: post-training static quantisation (``perception
quantize``).

What is 8-bit and what stays float follows the paper's deployment (its "In-field
deployment: D2H" subsection: "all convolutional layers are quantized to 8-bit integers";
the state MLP runs in soft-float "right after the main branch"):

- int8: the whole convolutional backbone. Each conv with its batch norm folded in and its
  ReLU fused; weights int8, symmetric, one scale per output channel; activations uint8, one
  scale and zero point per tensor, from a histogram observer over calibration frames
  (torch's default ``onednn`` qconfig: full 8-bit range). The input is the camera's 8-bit
  frame itself: quantised with scale 1 and zero point 0, which is exact for pixel values
  0..255 (what the GAP8's first layer consumes). The max pool works on the uint8 tensor.
- float: everything after the backbone: the state branch (``StateMLP``), and the regressor
  that reads the dequantised 1920 visual features (and, in the ``mlp`` model, the state
  features). The regressor is float in every model, so that stateless and stateful int8
  models differ only by the state path; it is 0.05 % of the MACs.

The paper fine-tunes the int8 model for 10 epochs (quantisation-aware training); here
post-training quantisation already costs less than 0.001 R² on every output of the shipped
models (their ``manifest_int8.json``), far inside the issue's :data:`R2_TOLERANCE`, so there
is no fine-tuning.

The ``double`` variant cannot be quantised this way: its state enters the first convolution
as extra image planes, which would put the state through the int8 input quantiser.

Calibration: ``CALIBRATION_SAMPLES`` training-split samples drawn with
``numpy.random.default_rng(seed)``, central window and real state (what the drone sees in
flight), in index order, batches of ``CALIBRATION_BATCH``. With a fixed thread count the
int8 file is a function of the float model, the dataset and the seed.

File format (``model_int8.pt``): a ``torch.save`` of ``{"format": INT8_FORMAT, "model": name,
"state_size": s, "engine": QUANT_ENGINE, "state_dict": ...}`` (int8 weights as quantised
tensors), loadable with ``torch.load(weights_only=True)``; :func:`load_int8` rebuilds the
module and loads it. The manifest (``manifest_int8.json``) records the command, the float
model's sha256, the calibration, float and int8 metrics on the test split, and the file's
sha256.

The quantised modules come from ``torch.ao.quantization`` eager mode, on the ``onednn``
engine's int8 kernels. torch 2.13 marks that namespace, and quantised tensors themselves,
deprecated in favour of torchao, whose static int8 path for convolutions runs through
``torch.compile`` (a C++ toolchain and tens of seconds of compilation at start-up); until
the pinned torch drops them they are the fastest batch-1 int8 path here, and their warnings
are silenced where we call them (:func:`quiet_deprecation`).
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.ao.quantization import (
    DeQuantStub,
    QConfig,
    QuantStub,
    convert,
    fuse_modules,
    get_default_qconfig,
    prepare,
)
from torch.ao.quantization.observer import FixedQParamsObserver
from tqdm import tqdm

from perception.augment import central_batch
from perception.data import OUTPUTS, Dataset, sha256_file
from perception.model_file import (
    ModelFileError,
    load_model,
    model_identity,
    read_model_file,
)
from perception.models import Frontnet, build_model

INT8_FORMAT = "statefly-frontnet-int8/1"
INT8_FILE = "model_int8.pt"
INT8_MANIFEST = "manifest_int8.json"
QUANT_ENGINE = "onednn"
CALIBRATION_SAMPLES = 1024
CALIBRATION_BATCH = 128
R2_TOLERANCE = 0.02
"""Largest loss of R² on any output, int8 against float, that post-training quantisation
may cost (the issue's bound)."""

# The camera's 8-bit pixels as a quint8 tensor, unchanged: scale 1, zero point 0.
_PIXELS = FixedQParamsObserver.with_args(scale=1.0, zero_point=0, dtype=torch.quint8,
                                         quant_min=0, quant_max=255)


class Int8Backbone(nn.Sequential):
    """The int8 visual branch: quantise the [0, 255] image (exact), the fused backbone,
    dequantise the N x 1920 features to float."""

    def __init__(self, backbone: nn.Module) -> None:
        super().__init__(QuantStub(), backbone, DeQuantStub())


_DEPRECATIONS = ("torch.ao.quantization is deprecated",
                 "torch.quantize_per_tensor, torch.quantize_per_channel and other quantized",
                 "TypedStorage is deprecated",
                 "Default qconfig of oneDNN backend with reduce_range of false")
"""Starts of the warnings torch 2.13 gives for eager-mode quantisation, quantised tensors,
and loading them (module docstring). The last one, at every import on a CPU without VNNI,
warns that 8-bit activations without reduce_range may saturate; the int8 models' R² is
measured within 0.001 of float (README), so it says nothing here, and it used to stand in
the place of the real reason when a node failed."""


@contextlib.contextmanager
def quiet_deprecation():
    """Silence :data:`_DEPRECATIONS`: torch repeats them on every prepare, convert, load and
    first int8 call; the module docstring says it once."""
    with warnings.catch_warnings():
        for message in _DEPRECATIONS:
            warnings.filterwarnings("ignore", message=message)
        yield


def _default_qconfig() -> QConfig:
    with quiet_deprecation():
        return get_default_qconfig(QUANT_ENGINE)


# The structure that a saved state dict is loaded into: its observers never see data, so
# fixed placeholder activation scales (replaced by the loaded ones) instead of warnings.
_SKELETON = QConfig(activation=_PIXELS, weight=_default_qconfig().weight)


def use_engine() -> None:
    """Select the quantised engine the int8 models are packed for; ModelFileError if this
    torch lacks it."""
    # Process-wide: the int8 weights are packed for the engine current at convert and load.
    if QUANT_ENGINE not in torch.backends.quantized.supported_engines:
        raise ModelFileError(f"int8 models need torch's {QUANT_ENGINE} quantised engine; this "
                             f"torch has {', '.join(torch.backends.quantized.supported_engines)}")
    torch.backends.quantized.engine = QUANT_ENGINE


def _conv_bn_relu_groups(backbone: nn.Module) -> list[list[str]]:
    """Names of every (Conv2d, BatchNorm2d, ReLU) triple in ``backbone``, for fusing."""
    return [[f"{name}.0", f"{name}.1", f"{name}.2"]
            for name, module in backbone.named_modules()
            if isinstance(module, nn.Sequential) and len(module) == 3
            and [type(m) for m in module] == [nn.Conv2d, nn.BatchNorm2d, nn.ReLU]]


def prepare_int8(model: Frontnet, qconfig: QConfig | None = None) -> Frontnet:
    """A copy of the float ``model`` (eval mode) with its backbone fused and observed by
    ``qconfig`` (default: the engine's), ready for calibration; the state branch and the
    regressor are left float."""
    if model.state_as_channels:
        raise ValueError(f"{model.name}: the state enters the first convolution as image "
                         f"planes; it cannot stay float in an int8 backbone")
    use_engine()
    model = copy.deepcopy(model).eval()
    backbone = model.backbone
    fuse_modules(backbone, _conv_bn_relu_groups(backbone), inplace=True)
    model.backbone = Int8Backbone(backbone)
    # qconfig on the backbone only: prepare() leaves modules without one in float.
    model.backbone.qconfig = qconfig or _default_qconfig()
    model.backbone[0].qconfig = QConfig(activation=_PIXELS, weight=None)
    with quiet_deprecation():
        prepare(model, inplace=True)
    return model


def convert_int8(prepared: Frontnet) -> Frontnet:
    """The int8 model from a calibrated :func:`prepare_int8` model (in place; eval mode)."""
    use_engine()
    with quiet_deprecation():
        return convert(prepared.eval(), inplace=True)


@torch.no_grad()
def quantise(model: Frontnet, images: torch.Tensor, state: torch.Tensor | None,
             batch_size: int = CALIBRATION_BATCH, progress: bool = False) -> Frontnet:
    """The int8 version of the float ``model``, calibrated on ``images`` (N x 1 x 96 x 160,
    [0, 255]) with ``state`` (N x state_size rad, None when stateless), in order."""
    prepared = prepare_int8(model)
    starts = range(0, len(images), batch_size)
    for start in tqdm(starts, desc="calibration", unit="batch", disable=not progress,
                      file=sys.stderr):
        stop = start + batch_size
        prepared(images[start:stop], None if state is None else state[start:stop])
    return convert_int8(prepared)


def calibration_indices(dataset: Dataset, samples: int, seed: int) -> np.ndarray:
    """``samples`` training-split indices (ascending) drawn without replacement by ``seed``
    (all of the split if it is smaller)."""
    train = dataset.split("train")
    take = min(samples, len(train))
    return np.sort(np.random.default_rng(seed).choice(train, take, replace=False))


def save_int8(model: Frontnet, path: Path) -> None:
    """Write the int8 ``model`` to ``path`` atomically (module docstring)."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": INT8_FORMAT, "model": model.name, "state_size": model.state_size,
                "engine": QUANT_ENGINE, "state_dict": model.state_dict()}, tmp)
    os.replace(tmp, path)


def load_int8(path: str | os.PathLike) -> Frontnet:
    """The int8 model saved at ``path`` (a model_int8.pt), in eval mode."""
    path = Path(path)
    with quiet_deprecation():
        blob = read_model_file(path, INT8_FORMAT, "int8 model")
    name, state_size = model_identity(path, blob)
    if name == "double":
        raise ModelFileError(f"{path}: no int8 form of model {name!r}")
    skeleton = convert_int8(prepare_int8(build_model(name, state_size or 1), _SKELETON))
    try:
        with quiet_deprecation():
            skeleton.load_state_dict(blob["state_dict"])
    except (RuntimeError, KeyError) as exc:
        raise ModelFileError(f"{path}: weights do not fit an int8 {name} model "
                             f"({str(exc).splitlines()[0]})") from None
    return skeleton.eval()


@dataclass(frozen=True)
class QuantizeConfig:
    """One ``perception quantize`` run: float model file, dataset (train split calibrates,
    test split evaluates), output directory, seed and calibration size."""

    model: Path
    data: Path
    out: Path
    seed: int
    samples: int = CALIBRATION_SAMPLES


def _summary(metrics: dict) -> dict:
    return {"r2": metrics["r2"], "mae": metrics["mae"], "n": metrics["n"]}


def quantize_run(config: QuantizeConfig, dataset: Dataset, *, command: list[str] | None = None,
                 progress: bool = True) -> dict:
    """Quantise ``config.model``, write OUT/model_int8.pt and OUT/manifest_int8.json, and
    return the manifest (float and int8 metrics on the test split)."""
    model = load_model(config.model)
    if model.state_as_channels:
        raise ModelFileError(f"{config.model}: a {model.name} model has no int8 form (its "
                             f"state enters the first convolution)")
    indices = calibration_indices(dataset, config.samples, config.seed)
    batch = central_batch(dataset.frames(indices), dataset.labels[indices],
                          dataset.state[indices], dataset.window_offset[indices],
                          model.state_size)
    int8 = quantise(model, batch.images, batch.state, progress=progress)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    save_int8(int8, out / INT8_FILE)
    # The offline evaluation (and the scoring it shares with the flights) is not the
    # node's: imported here, so that serving an int8 model loads none of it.
    from perception.evaluate import evaluate

    float_metrics = _summary(evaluate(model, dataset, "test"))
    int8_metrics = _summary(evaluate(int8, dataset, "test"))
    loss = {o: (None if float_metrics["r2"][o] is None
                else float_metrics["r2"][o] - int8_metrics["r2"][o]) for o in OUTPUTS}
    worst = max((v for v in loss.values() if v is not None), default=0.0)
    manifest = {
        "command": command,
        "model": model.name,
        "state_size": model.state_size,
        "float_model": {"path": str(config.model), "sha256": sha256_file(Path(config.model))},
        "calibration": {"data_path": str(config.data),
                        "data_version": dataset.manifest["data_version"],
                        "manifest_sha256": dataset.checksum, "split": "train",
                        "samples": int(len(indices)), "seed": config.seed,
                        "inputs": "central window, real state"},
        "quantisation": {
            "method": "post-training static", "engine": QUANT_ENGINE,
            "weights": "int8, symmetric, per output channel",
            "activations": "uint8, per tensor, histogram observer",
            "input": "uint8 pixels as captured (scale 1, zero point 0)",
            "int8": [name for name, m in int8.named_modules()
                     if type(m).__module__.startswith("torch.ao.nn.intrinsic.quantized")],
            "float": [name for name, m in int8.named_modules()
                      if type(m) is nn.Linear]},
        "metrics": {"split": "test", "float": float_metrics, "int8": int8_metrics,
                    "r2_loss": loss, "max_r2_loss": worst, "tolerance": R2_TOLERANCE,
                    "within_tolerance": bool(worst <= R2_TOLERANCE)},
        "model_int8_sha256": sha256_file(out / INT8_FILE),
        "torch_version": torch.__version__,
    }
    tmp = out / (INT8_MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    os.replace(tmp, out / INT8_MANIFEST)
    return manifest
