"""Whole frames against golden frames: nine varied views (follow views near and far, a
side view up close, kneeling from above, a back view in a random-look room, the near plane
cutting the face and the hands, the room alone from a corner and from the floor), their
linear images and the sensor's 8-bit frames for a fixed noise seed, as the OpenCV renderer
of commit 0b3eb20 drew them (tests/data/golden_frames.npz, written by running this file:
``python -m tests.scene.test_render_golden``).

Tolerances. The compiled renderer fills the same pixels as OpenCV did (its polygon fill
is OpenCV's, tests/scene/test_render_kernels.py), so differences can only come from float
rounding: the texture interpolation (OpenCV's float32 against the kernel's double with
float32 weights; 1e-7 measured) and the order of sums in the geometry. The linear image
may differ by 1e-6: at most 4e-4 grey levels before the sensor rounds (255 × exposure
and gain ≤ 1.3), which changes a pixel's 8-bit value only where it lies within 4e-4 of a
rounding boundary, 0.08 % of pixels if the fractions spread evenly. So the captured
frames may differ by one grey level in at most 0.1 % of the pixels (26 of 25,600; at the
change none differed, and the noise is drawn as before).
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from scene.camera import (
    DEFAULT_CAMERA,
    CameraConfig,
    CameraModel,
    CameraPose,
    camera_pose,
)
from scene.render import render
from scene.room import Room
from scene.rotation import quat_from_euler
from scene.snapshot import Scene
from scene.subject import SubjectPose, body, builtin_subject, head_pose

GOLDEN = Path(__file__).parents[1] / "data" / "golden_frames.npz"
# A sensor as the dataset draws one (perception.dataset: exposure, gain, noise, blur).
DATASET_CAMERA = replace(DEFAULT_CAMERA, exposure=0.85, gain=1.2, read_noise_grey=3.5,
                         blur_sigma_px=0.75)
NOISE_SEED = 20250101


def _view(subject_id: int, subject_yaw: float, posture: float, distance_m: float,
          bearing_rad: float, height_m: float, euler: tuple[float, float, float],
          room: Room, config: CameraConfig) -> tuple[Scene, CameraPose, CameraConfig]:
    """The subject at (6, 0) facing `subject_yaw`; the drone `distance_m` from the
    subject's floor point at world bearing `bearing_rad` from it, `height_m` up, attitude
    `euler` (roll, pitch, yaw; rad, REP-103)."""
    spec = builtin_subject(subject_id)
    pose = SubjectPose(6.0, 0.0, subject_yaw, posture)
    drone = (6.0 + distance_m * math.cos(bearing_rad), distance_m * math.sin(bearing_rad),
             height_m)
    return (Scene(0.0, room, spec, pose, body(spec, pose)),
            camera_pose(drone, quat_from_euler(*euler), config), config)


def golden_views() -> dict[str, tuple[Scene, CameraPose, CameraConfig]]:
    """The eight golden views by name."""
    looks = Room().with_random_look(np.random.default_rng(3))
    other = Room(size_x_m=12.0, size_y_m=9.0, height_m=2.6, origin_x_m=-3.0,
                 origin_y_m=-4.5).with_random_look(np.random.default_rng(11))
    head_z = head_pose(builtin_subject(2), SubjectPose(6.0, 0.0, 0.0, 0.0))[0][2]
    return {
        "follow_1.5m": _view(2, math.pi, 0.0, 1.5, math.pi, head_z, (0.0, 0.0, 0.0),
                             Room(), DEFAULT_CAMERA),
        "follow_6m_jittered": _view(2, math.pi, 0.0, 6.0, math.pi, head_z,
                                    (0.05, -0.04, 0.03), Room(), DEFAULT_CAMERA),
        "side_0.7m": _view(1, math.pi / 2, 0.0, 0.7, math.pi + 0.2, 1.35,
                           (0.0, 0.08, 0.2), Room(), DEFAULT_CAMERA),
        "kneeling_from_above": _view(3, math.pi - 0.5, 1.0, 1.3, math.pi, 1.7,
                                     (-0.06, 0.45, 0.0), looks, DATASET_CAMERA),
        "half_kneel_back": _view(2, 0.3, 0.5, 2.2, math.pi - 0.3, 1.1,
                                 (0.04, -0.1, -0.3), other, DATASET_CAMERA),
        "near_plane_face": _view(2, math.pi, 0.0, 0.12, math.pi, head_z,
                                 (0.0, 0.0, 0.0), Room(), DEFAULT_CAMERA),
        "near_plane_hands": _view(1, math.pi, 0.0, 0.3, math.pi + 0.5, 1.0,
                                  (0.0, 0.35, 0.4), looks, DATASET_CAMERA),
        "room_corner_up": _view(2, 0.0, 0.0, 8.5, math.pi - 0.35, 0.3,
                                (0.1, -0.6, 0.0), other, DEFAULT_CAMERA),
        "room_floor": _view(2, 0.0, 0.0, 5.0, math.pi, 0.06, (0.0, 0.5, 2.0), Room(),
                            DATASET_CAMERA),
    }


def render_views() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Linear image and captured frame (noise from NOISE_SEED + the view's index) of each
    golden view."""
    out = {}
    for i, (name, (scene, pose, config)) in enumerate(golden_views().items()):
        linear = render(scene, pose, config)
        frame = CameraModel(config).capture(linear, np.random.default_rng(NOISE_SEED + i))
        out[name] = (linear, frame)
    return out


def test_frames_match_the_golden_frames():
    golden = np.load(GOLDEN)
    for name, (linear, frame) in render_views().items():
        np.testing.assert_allclose(linear, golden[f"{name}/linear"], rtol=0, atol=1e-6,
                                   err_msg=name)
        diff = np.abs(frame.astype(int) - golden[f"{name}/frame"])
        assert diff.max() <= 1 and (diff > 0).mean() <= 1e-3, name


def _write() -> None:
    arrays = {}
    for name, (linear, frame) in render_views().items():
        arrays[f"{name}/linear"], arrays[f"{name}/frame"] = linear, frame
    GOLDEN.parent.mkdir(exist_ok=True)
    np.savez_compressed(GOLDEN, **arrays)
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size / 1024:.0f} KiB)", file=sys.stderr)


if __name__ == "__main__":
    _write()
