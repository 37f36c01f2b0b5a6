"""Online augmentation of training batches, and the un-augmented inputs for evaluation.

Everything works on a whole batch at once (torch tensor ops, no per-sample Python loop) and
draws its randomness from one ``torch.Generator`` per batch, seeded from (training seed,
epoch, batch index) by :func:`batch_generator`: a batch's augmentation is a pure function
of those three numbers, so training is deterministic and a resumed run sees exactly the
batches the uninterrupted one would have.

Pitch augmentation (docs/reference.md §2) moves the CNN's 96-row window inside the 160-row frame.
With a pinhole camera of focal length f (92.5 px), a window whose top row is k rows below
the central window's sees, at its centre, the ray atan(k / f) *below* the optical axis:
the view of a camera pitched nose DOWN by atan(k / f). REP-103 counts nose-down pitch as
positive, so the synthetic pitch is ``+atan(k / f)``: a crop HIGHER in the image (k < 0)
shows what is above, a nose-UP (negative) pitch. The labels (head pose in the level base
frame) do not change with the crop; the state a stateful model reads does: real pitch +
synthetic pitch. The issue bounds the synthetic pitch to +-17 deg, which at f = 92.5 px is
+-28 rows (``floor(92.5 tan 17 deg)``; docs/reference.md's "65 offsets for +-17 deg" assumes a
linear 85 deg / 160 rows instead, and the full +-32 rows of slack would be +-19.1 deg here).

A horizontal flip mirrors the world about the camera's x-z plane: y and phi change sign,
and so does roll (when roll is an input); x, z and pitch do not. Labels and state are
always copied first, never flipped in place (the released Frontnet code's bug).

Photometric augmentation, each applied to a sample with its own probability (module
constants in :class:`AugmentConfig`, ranges of docs/reference.md §2 where it gives them, the rest
chosen): vignetting (radial, centred on the full frame's optical centre), exposure x0.7-2.0
with saturation at 255, then gamma 0.4-2.0 (log-uniform, so brightening and darkening are
equally likely) or dynamic-range compression (black and white levels pulled in), 3x3
Gaussian blur, Gaussian sensor noise; the result is clipped to [0, 255] and rounded,
because the deployed network only ever sees 8-bit frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from link.camera_geometry import WINDOW_ROWS


@dataclass(frozen=True)
class AugmentConfig:
    """Probabilities and ranges of the augmentations (module docstring)."""

    max_pitch_deg: float = 17.0          # the issue's +-17 deg of synthetic pitch
    flip_p: float = 0.5                  # docs/reference.md §2
    vignetting_p: float = 0.5            # chosen
    vignetting_max: float = 0.5          # light lost in the corners, at most (chosen)
    exposure_p: float = 0.5              # docs/reference.md §2
    exposure_range: tuple[float, float] = (0.7, 2.0)   # docs/reference.md §2
    tone_p: float = 0.5                  # gamma or dynamic range, half each (chosen)
    gamma_range: tuple[float, float] = (0.4, 2.0)      # docs/reference.md §2
    black_level_max: float = 64.0        # dynamic-range compression: black level 0..64,
    white_level_min: float = 192.0       # white level 192..255 (chosen)
    blur_p: float = 0.5                  # docs/reference.md §2
    noise_p: float = 0.5                 # chosen
    noise_std_max: float = 8.0           # grey levels (chosen; the sensor's read noise is 2)


class Batch(NamedTuple):
    """Model inputs and targets: images N x 1 x 96 x 160 float32 in [0, 255]; labels N x 4
    float32 (x, y, z m, phi rad); state N x state_size float32 rad, or None (stateless)."""

    images: Tensor
    labels: Tensor
    state: Tensor | None


def batch_generator(seed: int, epoch: int, batch: int) -> torch.Generator:
    """The generator of batch ``batch`` of epoch ``epoch`` of a run seeded ``seed``."""
    words = np.random.SeedSequence([seed, epoch, batch]).generate_state(2, np.uint32)
    return torch.Generator().manual_seed(int(words[0]) << 32 | int(words[1]))


def max_shift_rows(max_pitch_deg: float, focal_px: float) -> int:
    """Largest window shift (rows) whose synthetic pitch stays within ``max_pitch_deg``."""
    return math.floor(focal_px * math.tan(math.radians(max_pitch_deg)) + 1e-9)


def synthetic_pitch(shift_rows: np.ndarray, focal_px: float) -> np.ndarray:
    """Pitch [rad, REP-103: + nose down] seen by a window ``shift_rows`` below the central
    one (negative: above it)."""
    return np.arctan(np.asarray(shift_rows, dtype=np.float64) / focal_px)


def crop_rows(frames: np.ndarray, top: np.ndarray) -> np.ndarray:
    """N x 96 x W windows (a copy) of N x H x W frames, window i starting at row top[i]."""
    rows = np.asarray(top, dtype=np.int64)[:, None] + np.arange(WINDOW_ROWS)
    return frames[np.arange(len(frames))[:, None], rows]


def model_state(state: np.ndarray, state_size: int) -> np.ndarray | None:
    """The model's state input from the dataset's N x 2 (pitch, roll): N x state_size
    float32 (a copy), or None for a stateless model (state_size 0)."""
    if state_size == 0:
        return None
    if not 1 <= state_size <= state.shape[1]:
        raise ValueError(f"state_size must be 0..{state.shape[1]}, got {state_size}")
    return np.array(state[:, :state_size], dtype=np.float32)


def central_batch(frames: np.ndarray, labels: np.ndarray, state: np.ndarray,
                  window_offset: np.ndarray, state_size: int) -> Batch:
    """Un-augmented inputs: the central window and the real state (evaluation)."""
    images = torch.from_numpy(crop_rows(frames, window_offset)).float().unsqueeze(1)
    s = model_state(state, state_size)
    return Batch(images, torch.tensor(labels, dtype=torch.float32),
                 None if s is None else torch.from_numpy(s))


def _wrap(angle: Tensor) -> Tensor:
    """Angles [rad] wrapped to (-pi, pi]."""
    return math.pi - torch.remainder(math.pi - angle, 2 * math.pi)


def flip_targets(labels: Tensor, state: Tensor | None, flipped: Tensor) -> tuple[Tensor,
                                                                                   Tensor | None]:
    """Labels N x 4 and state N x s of horizontally mirrored samples (``flipped`` N bool):
    new tensors with y and phi negated (phi re-wrapped), and roll (state column 1) if the
    state has one. The inputs are left untouched."""
    sign = 1.0 - 2.0 * flipped.to(labels.dtype)
    labels = labels.clone()
    labels[:, 1] *= sign
    labels[:, 3] = _wrap(labels[:, 3] * sign)
    if state is not None:
        state = state.clone()
        if state.shape[1] >= 2:
            state[:, 1] *= sign
    return labels, state


_BLUR = torch.tensor([1.0, 2.0, 1.0]) / 4.0
_BLUR_KERNEL = (_BLUR[:, None] * _BLUR[None, :]).view(1, 1, 3, 3)


def augment_batch(frames: np.ndarray, labels: np.ndarray, state: np.ndarray,
                  window_offset: np.ndarray, state_size: int, focal_px: float,
                  generator: torch.Generator, config: AugmentConfig = AugmentConfig()) -> Batch:
    """One augmented training batch.

    Args:
        frames: uint8 N x 160 x 160 full frames; labels N x 4; state N x 2 (pitch, roll
            rad); window_offset N (top row of each central window). None is modified.
        state_size: 0 (stateless), 1 (pitch) or 2 (pitch, roll).
        focal_px: the frames' focal length (pitch-crop geometry).
        generator: the batch's random source (:func:`batch_generator`).
    """
    n, height = frames.shape[:2]
    u = torch.rand(n, 12, generator=generator, dtype=torch.float64)

    # Pitch crop: a uniform shift within +-max_pitch_deg and within the frame.
    offset = np.asarray(window_offset, dtype=np.int64)
    limit = max_shift_rows(config.max_pitch_deg, focal_px)
    low = -np.minimum(limit, offset)
    high = np.minimum(limit, height - WINDOW_ROWS - offset)
    shift = np.minimum(low + np.floor(u[:, 0].numpy() * (high - low + 1)).astype(np.int64), high)
    top = offset + shift
    images = torch.from_numpy(crop_rows(frames, top)).float()

    targets = torch.tensor(labels, dtype=torch.float32)
    s = model_state(state, state_size)
    inputs = None
    if s is not None:
        s[:, 0] += synthetic_pitch(shift, focal_px).astype(np.float32)
        inputs = torch.from_numpy(s)

    flipped = u[:, 1] < config.flip_p
    images = torch.where(flipped[:, None, None], images.flip(-1), images)
    targets, inputs = flip_targets(targets, inputs, flipped)

    # Vignetting and exposure are both a per-pixel gain: one multiply.
    cy = cx = (height - 1) / 2.0
    dv = torch.from_numpy(top[:, None] + np.arange(WINDOW_ROWS) - cy).float()[:, :, None]
    du = (torch.arange(frames.shape[2], dtype=torch.float32) - cx)[None, None, :]
    radius2 = (dv ** 2 + du ** 2) / (cx ** 2 + cy ** 2)
    strength = torch.where(u[:, 2] < config.vignetting_p, u[:, 3] * config.vignetting_max, 0.0)
    lo, hi = config.exposure_range
    exposure = torch.where(u[:, 4] < config.exposure_p, lo + (hi - lo) * u[:, 5], 1.0)
    gain = exposure.float()[:, None, None] * (1.0 - strength.float()[:, None, None] * radius2)
    images = (images * gain).clamp_(0.0, 255.0)

    tone = u[:, 6] < config.tone_p
    gamma = tone & (u[:, 7] < 0.5)
    if gamma.any():
        g_lo, g_hi = (math.log(v) for v in config.gamma_range)
        exponent = torch.exp(g_lo + (g_hi - g_lo) * u[gamma, 8]).float()[:, None, None]
        images[gamma] = 255.0 * (images[gamma] / 255.0) ** exponent
    compress = tone & ~gamma
    black = torch.where(compress, u[:, 9] * config.black_level_max, 0.0).float()
    white = torch.where(compress, 255.0 - u[:, 10] * (255.0 - config.white_level_min),
                        255.0).float()
    images = black[:, None, None] + images * ((white - black) / 255.0)[:, None, None]

    blurred = u[:, 11] < config.blur_p
    if blurred.any():
        padded = F.pad(images[blurred].unsqueeze(1), (1, 1, 1, 1), mode="replicate")
        images[blurred] = F.conv2d(padded, _BLUR_KERNEL).squeeze(1)

    # Noise draws come after all the uniforms, from the same generator: a fixed order.
    noise_u = torch.rand(n, 2, generator=generator)
    noisy = noise_u[:, 0] < config.noise_p
    if noisy.any():
        std = (noise_u[noisy, 1] * config.noise_std_max)[:, None, None]
        images[noisy] += std * torch.randn(int(noisy.sum()), *images.shape[1:],
                                           generator=generator)
    images = images.clamp_(0.0, 255.0).round_().unsqueeze(1)
    return Batch(images, targets, inputs)
