"""PULP-Frontnet and its four vision-state fusion variants (paper Table 1, docs/reference.md §1-2).

Every model maps a grayscale image and, when stateful, a drone-state vector to the
subject's head pose ``(x, y, z, phi)`` in the drone's base frame (metres, metres, metres,
radians)::

    model(image, state) -> N x 4
    image: N x 1 x 96 x 160 float32, raw pixel values in [0, 255]
    state: N x state_size float32 (pitch [rad], or pitch and roll [rad]); None if stateless

Pixels are *not* normalised, as in the released Frontnet code: the batch norm right after
the first convolution absorbs the input scale, and keeping [0, 255] keeps the float model's
input identical to the camera's 8-bit frame (what the int8 GAP8 network consumes).

A model is a shared visual backbone plus a choice of where the state enters:

=============  ===================================================  ===================
name           state enters                                         regressor
=============  ===================================================  ===================
``stateless``  nowhere                                              FC 1920 -> 4
``single``     concatenated to the 1920 visual features             FC (1920+s) -> 4
``fc``         concatenated to the 1920 visual features             FC (1920+s) -> 32,
                                                                    ReLU, FC 32 -> 4
``double``     as s extra image channels, each filled with one      FC 1920 -> 4
               state value (first conv becomes (1+s) -> 32)
``mlp``        through FC s -> 8, ReLU, FC 8 -> 8, ReLU, then       FC 1928 -> 4
               concatenated to the 1920 visual features
=============  ===================================================  ===================

Initialisation is PyTorch's default; seed with ``torch.manual_seed`` before
:func:`build_model` for a reproducible model (this module never seeds).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

IMAGE_SHAPE = (1, 96, 160)
"""Channels, rows, columns of the image input: the CNN's 160x96 window of the camera."""

OUTPUTS = ("x", "y", "z", "phi")
VISUAL_FEATURES = 128 * 3 * 5
"""Length of the flattened output of the last convolutional block (1920)."""

FC_HIDDEN = 32
"""Width of the hidden layer of the ``fc`` variant (paper: a 32-unit FC layer)."""

MLP_WIDTH = 8
"""Width of both layers of the ``mlp`` state branch (paper: two 8-unit FC layers)."""

DROPOUT = 0.5

MODEL_NAMES = ("stateless", "single", "fc", "double", "mlp")


def conv_bn_relu(in_channels: int, out_channels: int, kernel: int, stride: int) -> nn.Sequential:
    """Conv (no bias: the following BN's shift makes it redundant) -> BN -> ReLU.

    "Same" padding (``kernel // 2``), so a stride-2 conv halves rows and columns, rounding up:
    24x40 -> 12x20 -> 6x10 -> 3x5 for the three blocks.
    """
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, kernel, stride=stride, padding=kernel // 2,
                  bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(inplace=True),
    )


class FrontnetBlock(nn.Sequential):
    """Frontnet's "residual" block, which has no skip connection:
    conv 3x3 s2 -> BN -> ReLU -> conv 3x3 s1 -> BN -> ReLU.

    N x C_in x H x W  ->  N x C_out x ceil(H/2) x ceil(W/2)
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__(
            conv_bn_relu(in_channels, out_channels, 3, stride=2),
            conv_bn_relu(out_channels, out_channels, 3, stride=1),
        )


class FrontnetBackbone(nn.Sequential):
    """The convolutional branch of PULP-Frontnet (160x32 configuration, docs/reference.md §2).

    N x C x 96 x 160 -> conv 5x5 s2 -> N x 32 x 48 x 80 -> max-pool 2x2 -> N x 32 x 24 x 40
    -> blocks -> N x 32 x 12 x 20 -> N x 64 x 6 x 10 -> N x 128 x 3 x 5 -> flatten -> N x 1920.
    ``in_channels`` is 1 (the image), or 1 + state_size for the ``double`` variant.
    """

    def __init__(self, in_channels: int = 1) -> None:
        super().__init__(
            conv_bn_relu(in_channels, 32, 5, stride=2),
            nn.MaxPool2d(2),
            FrontnetBlock(32, 32),
            FrontnetBlock(32, 64),
            FrontnetBlock(64, 128),
            nn.Flatten(),
        )


class StateMLP(nn.Sequential):
    """The ``mlp`` variant's state branch: FC s -> 8 -> ReLU -> FC 8 -> 8 -> ReLU.

    N x state_size -> N x 8 state features.
    """

    def __init__(self, state_size: int) -> None:
        super().__init__(
            nn.Linear(state_size, MLP_WIDTH),
            nn.ReLU(inplace=True),
            nn.Linear(MLP_WIDTH, MLP_WIDTH),
            nn.ReLU(inplace=True),
        )


class HiddenRegressor(nn.Sequential):
    """The ``fc`` variant's regressor: FC in -> 32 -> ReLU -> FC 32 -> 4."""

    def __init__(self, in_features: int) -> None:
        super().__init__(
            nn.Linear(in_features, FC_HIDDEN),
            nn.ReLU(inplace=True),
            nn.Linear(FC_HIDDEN, len(OUTPUTS)),
        )


class Frontnet(nn.Module):
    """PULP-Frontnet with an optional state input.

    Args:
        name: one of :data:`MODEL_NAMES`, kept for checkpoints and reports.
        state_size: length of the state vector; 0 for a model without state input.
        backbone: visual branch, N x C x 96 x 160 -> N x 1920.
        regressor: N x (1920 + state features) -> N x 4.
        state_branch: N x state_size -> N x state features, concatenated to the visual
            features (``nn.Identity`` for the raw state); None if the state does not
            enter there.
        state_as_channels: append the state to the image as constant planes (``double``).
    """

    def __init__(self, name: str, state_size: int, backbone: nn.Module, regressor: nn.Module,
                 state_branch: nn.Module | None = None, state_as_channels: bool = False) -> None:
        super().__init__()
        self.name = name
        self.state_size = state_size
        self.state_as_channels = state_as_channels
        self.backbone = backbone
        # Dropout acts on the visual features only: dropping half of a one- or two-element
        # state would blind the model to the very input the fusion adds.
        self.dropout = nn.Dropout(DROPOUT)
        self.state_branch = state_branch
        self.regressor = regressor

    def forward(self, image: Tensor, state: Tensor | None = None) -> Tensor:
        """image N x 1 x 96 x 160 in [0, 255]; state N x state_size (ignored when stateless)
        -> N x 4 (x, y, z [m], phi [rad])."""
        if image.dim() != 4 or tuple(image.shape[1:]) != IMAGE_SHAPE:
            raise ValueError(f"{self.name}: image must be N x {' x '.join(map(str, IMAGE_SHAPE))}"
                             f", got {' x '.join(map(str, image.shape))}")
        if self.state_size:
            self._check_state(image, state)
        if self.state_as_channels:
            planes = state[:, :, None, None].expand(-1, -1, *IMAGE_SHAPE[1:])
            image = torch.cat((image, planes.to(image.dtype)), dim=1)
        features = self.dropout(self.backbone(image))
        if self.state_branch is not None:
            features = torch.cat((features, self.state_branch(state.to(features.dtype))), dim=1)
        return self.regressor(features)

    def _check_state(self, image: Tensor, state: Tensor | None) -> None:
        if state is None:
            raise ValueError(f"{self.name}: a stateful model needs a state of shape "
                             f"N x {self.state_size}, got None")
        if state.dim() != 2 or state.shape != (image.shape[0], self.state_size):
            raise ValueError(f"{self.name}: state must be {image.shape[0]} x {self.state_size}"
                             f", got {' x '.join(map(str, state.shape))}")

    def example_inputs(self, batch: int = 1) -> tuple[Tensor, Tensor | None]:
        """Zero image and state of the right shapes (for MAC counting and tracing)."""
        image = torch.zeros(batch, *IMAGE_SHAPE)
        return image, torch.zeros(batch, self.state_size) if self.state_size else None


def build_model(name: str, state_size: int = 1) -> Frontnet:
    """A fresh, randomly initialised model ``name`` (see :data:`MODEL_NAMES`).

    ``state_size`` is 1 for pitch (the paper's D2H case) or 2 for pitch and roll (D2D);
    the stateless model ignores it and reports ``state_size == 0``.
    """
    if name not in MODEL_NAMES:
        raise ValueError(f"unknown model {name!r}; choose one of {', '.join(MODEL_NAMES)}")
    if isinstance(state_size, bool) or not isinstance(state_size, int) or state_size < 1:
        raise ValueError(f"state_size must be a positive integer, got {state_size!r}")
    outputs = len(OUTPUTS)
    if name == "stateless":
        return Frontnet(name, 0, FrontnetBackbone(), nn.Linear(VISUAL_FEATURES, outputs))
    if name == "single":
        return Frontnet(name, state_size, FrontnetBackbone(),
                        nn.Linear(VISUAL_FEATURES + state_size, outputs), nn.Identity())
    if name == "fc":
        return Frontnet(name, state_size, FrontnetBackbone(),
                        HiddenRegressor(VISUAL_FEATURES + state_size), nn.Identity())
    if name == "double":
        return Frontnet(name, state_size, FrontnetBackbone(1 + state_size),
                        nn.Linear(VISUAL_FEATURES, outputs), state_as_channels=True)
    return Frontnet(name, state_size, FrontnetBackbone(),
                    nn.Linear(VISUAL_FEATURES + MLP_WIDTH, outputs), StateMLP(state_size))
