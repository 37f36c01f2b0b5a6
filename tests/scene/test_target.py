"""scene.target: the head in the drone's base frame, one drone at a time and many."""

import math

import numpy as np
import pytest

from scene.rotation import quat_from_euler
from scene.target import base_pose, base_poses
from scene.truth import DroneTruth

ZERO3 = (0.0, 0.0, 0.0)
MOUNT = (0.03, 0.0, 0.01)


def _truth(position, euler) -> DroneTruth:
    return DroneTruth(0, tuple(position), ZERO3, quat_from_euler(*euler), tuple(euler), ZERO3,
                      (0.0, 0.0, 9.81), (0.0, 0.0, 0.0, 0.0), False)


def test_level_drone_facing_a_subject_who_faces_it():
    # Drone at the origin heading +x, camera 3 cm ahead and 1 cm up; the subject faces -x.
    x, y, z, phi = base_pose(_truth(ZERO3, ZERO3), MOUNT, (2.0, 0.0, 1.5), math.pi)
    assert (x, y, z) == pytest.approx((1.97, 0.0, 1.49))
    assert phi == pytest.approx(0.0, abs=1e-12)


def test_base_poses_are_base_pose_bit_for_bit():
    rng = np.random.default_rng(3)
    n = 500
    euler = rng.uniform(-1.0, 1.0, (n, 3)) * (0.2, 0.4, 3.2)
    positions, heads = rng.uniform(-7.0, 7.0, (2, n, 3))
    head_yaws = rng.uniform(-7.0, 7.0, n)
    quats = np.array([quat_from_euler(*e) for e in euler.tolist()])
    got = base_poses(positions, quats, euler[:, 2], MOUNT, heads, head_yaws)
    expected = np.array([base_pose(_truth(p, e), MOUNT, tuple(h), float(a))
                         for p, e, h, a in zip(positions, euler.tolist(), heads, head_yaws)])
    assert got.shape == (n, 4) and got.tobytes() == expected.tobytes()
