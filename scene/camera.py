"""The AI-deck camera (Himax HM01B0, docs/reference.md §3): where it sits on the drone, the pinhole
that maps world points to pixels, and the sensor that turns the renderer's linear image
into the 8-bit frame the GAP8 reads, plus the CNN's 160×96 window.

Frames (docs/design.md): ``world`` z up; ``body`` x forward, y left, z up; the camera's optical
frame has z along the optical axis, x to the image right, y to the image bottom. Pixel
coordinates (u, v) follow OpenCV: u to the right, v down, integers at pixel centres, so the
centre of a 160-pixel row is u = 79.5. Metres, radians inside; the config takes degrees
where a person types them.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from link.camera_geometry import FOCAL_PX, FRAME_PX, WINDOW_ROWS
from scene.kernels import sensor
from scene.rotation import quat_to_matrix
from scene.truth import Quat, Vec3

# Rotation taking optical-frame vectors into body with a level mount: optical z (forward)
# is body x, optical x (right) is body −y, optical y (down) is body −z. Columns are the
# optical axes written in body.
_BODY_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0],
                               [-1.0, 0.0, 0.0],
                               [0.0, -1.0, 0.0]])


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Camera intrinsics, mount and sensor; a TOML table overrides fields by name."""

    width_px: int = FRAME_PX
    height_px: int = FRAME_PX
    focal_px: float = FOCAL_PX
    # Principal point (px). Nominally the frame centre: the calibrated one, binned and
    # cropped, ≈ (79.1, 76.3), is specific to one unit, and a centred one keeps the
    # horizontal flip augmentation exact (a mirrored image is then a mirrored world).
    cx_px: float = (FRAME_PX - 1) / 2
    cy_px: float = (FRAME_PX - 1) / 2
    window_rows: int = WINDOW_ROWS
    window_offset_rows: int | None = None   # first row of the window; None = central
    mount_position_m: Vec3 = (0.03, 0.0, 0.01)  # optical centre in body (m): on the deck's nose
    # Pitch of the optical axis above body x (deg, positive looks up). Real units show a few
    # degrees of mounting offset; 0 nominal (docs/reference.md §3).
    mount_tilt_deg: float = 0.0
    exposure: float = 1.0           # scales the scene radiance before the sensor (relative)
    gain: float = 1.0               # analogue gain: scales signal and read noise alike
    read_noise_grey: float = 2.0    # read-noise std, grey levels at unity gain (a choice)
    vignetting: float = 0.3         # fraction of light lost in the image corners, 0..1
    blur_sigma_px: float = 0.5      # lens blur, Gaussian std (px); 0 = none. The AI-deck's
                                    # images are soft; 0.5 px is a choice, not a measurement
    motion_blur_px: float = 0.0     # linear motion blur length (px); 0 = none
    motion_blur_angle_deg: float = 0.0  # its direction in the image, from +u toward +v

    def __post_init__(self) -> None:
        if self.width_px < 1 or self.height_px < 1:
            raise ValueError(f"frame size must be positive, got {self.width_px}×{self.height_px}")
        if self.focal_px <= 0.0:
            raise ValueError(f"focal_px must be > 0, got {self.focal_px}")
        if not 1 <= self.window_rows <= self.height_px:
            raise ValueError(f"window_rows must be in [1, {self.height_px}], "
                             f"got {self.window_rows}")
        if self.window_offset_rows is not None and not (
                0 <= self.window_offset_rows <= self.height_px - self.window_rows):
            raise ValueError(f"window_offset_rows must be in [0, "
                             f"{self.height_px - self.window_rows}], "
                             f"got {self.window_offset_rows}")
        if not -90.0 < self.mount_tilt_deg < 90.0:
            raise ValueError(f"mount_tilt_deg must be in (-90, 90), got {self.mount_tilt_deg}")
        for name in ("exposure", "gain"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("read_noise_grey", "blur_sigma_px", "motion_blur_px"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.vignetting < 1.0:
            raise ValueError(f"vignetting must be in [0, 1), got {self.vignetting}")

    @property
    def window_offset(self) -> int:
        """First row of the CNN window: the configured one, else the central one."""
        if self.window_offset_rows is not None:
            return self.window_offset_rows
        return (self.height_px - self.window_rows) // 2


DEFAULT_CAMERA = CameraConfig()


class CameraPose(NamedTuple):
    """Optical centre in world (m, shape (3,)) and the rotation taking optical-frame
    vectors into world (shape (3, 3); columns: image right, image down, optical axis)."""

    position: np.ndarray
    rotation: np.ndarray


def camera_pose(drone_position: Vec3, drone_quaternion: Quat,
                config: CameraConfig = DEFAULT_CAMERA) -> CameraPose:
    """The camera's pose in world for a drone at `drone_position` (world, m) with attitude
    `drone_quaternion` (w, x, y, z; body → world)."""
    r_world_body = np.array(quat_to_matrix(drone_quaternion))
    position = np.asarray(drone_position, float) + r_world_body @ np.asarray(
        config.mount_position_m, float)
    return CameraPose(position, r_world_body @ _mount_tilt(config) @ _BODY_FROM_OPTICAL)


def camera_poses(drone_positions: np.ndarray, drone_quaternions: np.ndarray,
                 config: CameraConfig = DEFAULT_CAMERA) -> list[CameraPose]:
    """`camera_pose` of n drones (positions (n, 3), quaternions (n, 4)) at once: the same
    products, stacked (numpy's matmul makes each one as for a single matrix), so the same
    poses bit for bit (tests/scene/test_render.py)."""
    w, x, y, z = np.asarray(drone_quaternions, float).T
    # quat_to_matrix's arithmetic, element by element over the arrays: (3, 3, n) → (n, 3, 3).
    r_world_body = np.ascontiguousarray(np.moveaxis(np.array(quat_to_matrix((w, x, y, z))),
                                                    2, 0))
    positions = np.asarray(drone_positions, float) + r_world_body @ np.asarray(
        config.mount_position_m, float)
    rotations = r_world_body @ _mount_tilt(config) @ _BODY_FROM_OPTICAL
    return [CameraPose(p, r) for p, r in zip(positions, rotations)]


def _mount_tilt(config: CameraConfig) -> np.ndarray:
    """Looking up by the tilt is a rotation about body +y by −tilt (positive pitch about
    +y puts x down, REP-103)."""
    t = math.radians(-config.mount_tilt_deg)
    return np.array([[math.cos(t), 0.0, math.sin(t)],
                     [0.0, 1.0, 0.0],
                     [-math.sin(t), 0.0, math.cos(t)]])


def to_optical(points_world: np.ndarray, pose: CameraPose) -> np.ndarray:
    """World points (m, shape (..., 3)) in the optical frame (m, same shape)."""
    return (np.asarray(points_world, float) - pose.position) @ pose.rotation


def project(points_world: np.ndarray, pose: CameraPose,
            config: CameraConfig = DEFAULT_CAMERA) -> np.ndarray:
    """Pinhole pixels (u, v) of world points (m, shape (..., 3) → (..., 2)). Points not in
    front of the camera (optical z ≤ 0) have no image and come back as NaN."""
    p = to_optical(points_world, pose)
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = np.where(z > 0.0, 1.0 / z, np.nan)
    return np.stack((config.focal_px * p[..., 0] * inv_z + config.cx_px,
                     config.focal_px * p[..., 1] * inv_z + config.cy_px), axis=-1)


def window(frame: np.ndarray, offset_rows: int | None = None,
           config: CameraConfig = DEFAULT_CAMERA) -> np.ndarray:
    """The CNN's window (`config.window_rows` rows, full width; a view) of a frame, from
    row `offset_rows` (default: the config's, central unless set). Random offsets give the
    pitch augmentation: each row is atan(1/focal_px) ≈ 0.62° of pitch."""
    offset = config.window_offset if offset_rows is None else offset_rows
    if frame.shape[:2] != (config.height_px, config.width_px):
        raise ValueError(f"frame must be {config.height_px}×{config.width_px}, "
                         f"got {frame.shape[0]}×{frame.shape[1]}")
    if not 0 <= offset <= config.height_px - config.window_rows:
        raise ValueError(f"offset_rows must be in [0, {config.height_px - config.window_rows}], "
                         f"got {offset}")
    return frame[offset:offset + config.window_rows]


class CameraModel:
    """The sensor: turns a linear radiance image (float, 1.0 = full scale at unit exposure
    and gain) into the 8-bit frame. Optics first (lens and motion blur, vignetting), then
    exposure, read noise, gain, clipping to 0..255 and rounding."""

    def __init__(self, config: CameraConfig = DEFAULT_CAMERA) -> None:
        self.config = config
        h, w = config.height_px, config.width_px
        v, u = np.mgrid[0:h, 0:w]
        # Quadratic fall-off in the distance from the principal point, reaching
        # 1 − vignetting at the farthest corner: a smooth stand-in for cos⁴ plus the lens's
        # mechanical vignetting, with one knob.
        r2 = (u - config.cx_px) ** 2 + (v - config.cy_px) ** 2
        # Grey levels per unit radiance before the gain: full scale × vignetting × exposure.
        self._grey_per_radiance = (255.0 * config.exposure
                                   * (1.0 - config.vignetting * r2 / r2.max())).astype(np.float32)
        self._motion_kernel = _line_kernel(config.motion_blur_px, config.motion_blur_angle_deg)
        self._blur_taps = _gaussian_taps(config.blur_sigma_px)
        # Read noise in grey levels for each 16-bit random index (see _normal_quantiles).
        self._noise_table = (_normal_quantiles() * np.float32(config.read_noise_grey)
                             if config.read_noise_grey > 0.0 else np.empty(0, np.float32))
        self._gain = np.float32(config.gain)

    def capture(self, image_linear: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The uint8 frame (height × width) for a linear image of the same size (left
        unchanged); the read noise is drawn from `rng`: 16-bit indices into the noise
        table, four from each 64-bit word of ``rng.bit_generator.random_raw`` (low bits
        first), one per pixel in row-major order."""
        c = self.config
        if image_linear.shape != (c.height_px, c.width_px):
            raise ValueError(f"image must be {c.height_px}×{c.width_px}, "
                             f"got {image_linear.shape}")
        img = np.ascontiguousarray(image_linear, np.float32)
        pixels = img.size
        noise_index = (rng.bit_generator.random_raw(-(-pixels // 4)).view(np.uint16)[:pixels]
                       if len(self._noise_table) else _NO_NOISE)
        frame = np.empty(img.shape, np.uint8)
        if self._motion_kernel is None:
            sensor.capture(img, self._blur_taps, self._grey_per_radiance, noise_index,
                           self._noise_table, self._gain, frame)
            return frame
        blurred = np.empty_like(img)
        if len(self._blur_taps) > 1:
            sensor.blur(img, self._blur_taps, blurred)
        else:
            blurred[...] = img
        # The streak stays with OpenCV: a rare option (off by default), and filter2D's
        # general kernel is as fast as a compiled loop would be.
        streaked = cv2.filter2D(blurred, -1, self._motion_kernel, borderType=cv2.BORDER_REPLICATE)
        sensor.expose(streaked, self._grey_per_radiance, noise_index, self._noise_table,
                      self._gain, frame)
        return frame


_NO_NOISE = np.empty(0, np.uint16)


def _gaussian_taps(sigma_px: float) -> np.ndarray:
    """The lens blur's kernel, as cv2.GaussianBlur(img, (0, 0), sigma_px) builds it for a
    float32 image (getGaussianKernel): cvRound(8σ + 1) | 1 taps of exp(−x²/(2σ²)),
    normalised in double precision, then float32; empty for no blur."""
    if sigma_px <= 0.0:
        return np.empty(0, np.float32)
    size = int(np.rint(8.0 * sigma_px + 1.0)) | 1
    x = np.arange(size) - (size - 1) * 0.5
    taps = np.exp(-0.5 / (sigma_px * sigma_px) * x * x)
    return (taps * (1.0 / taps.sum())).astype(np.float32)


@functools.cache
def _normal_quantiles() -> np.ndarray:
    """Standard normal quantiles at the midpoints of 2¹⁶ equal-probability bins (float32).
    Indexed by 16 random bits they give Gaussian noise three times faster than
    `Generator.standard_normal` (which took half the capture time), with a variance within
    0.2 % of 1 and tails cut at 4.3 σ: ample for sensor noise."""
    # Imported here, not with the module: the flight side never draws noise.
    from scipy.special import ndtri

    return ndtri((np.arange(1 << 16) + 0.5) / (1 << 16)).astype(np.float32)


def _line_kernel(length_px: float, angle_deg: float) -> np.ndarray | None:
    """Normalised kernel of a straight streak `length_px` long at `angle_deg` (from +u
    toward +v), or None for no blur: points every 1/8 px along it, splatted bilinearly."""
    if length_px <= 0.0:
        return None
    half = math.ceil(length_px / 2)
    a = math.radians(angle_deg)
    s = np.linspace(-length_px / 2, length_px / 2, max(2, round(8 * length_px) + 1))
    u, v = half + s * math.cos(a), half + s * math.sin(a)
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - u0, v - v0
    k = np.zeros((2 * half + 2, 2 * half + 2))
    for du, dv, wgt in ((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)),
                        (0, 1, (1 - fu) * fv), (1, 1, fu * fv)):
        np.add.at(k, (v0 + dv, u0 + du), wgt)
    k = k[:2 * half + 1, :2 * half + 1]  # the extra row and column get weight 0 (to rounding)
    return (k / k.sum()).astype(np.float32)
