"""The CNN's target: the subject's head in the drone's ``base`` frame.

``base`` (docs/design.md) has its origin at the camera and the drone's yaw, but is level: the
frame Frontnet's outputs (x, y, z, phi) are given in (docs/reference.md §1). The world's
truth log, the truth-fed oracle GAP8 and the dataset generator all label with this one
function, so a label in training means what it means in flight.
"""

from __future__ import annotations

import math

import numpy as np

from scene.rotation import quat_to_matrix
from scene.truth import DroneTruth, Vec3


def base_pose(truth: DroneTruth, camera_offset: Vec3, head: Vec3, head_yaw: float
              ) -> tuple[float, float, float, float]:
    """The head (x, y, z, phi) in ``base``: origin at the camera, the drone's yaw, level;
    phi = 0 when the subject faces the drone."""
    r = quat_to_matrix(truth.quaternion)
    cam = tuple(p + row[0] * camera_offset[0] + row[1] * camera_offset[1] + row[2] * camera_offset[2]
                for p, row in zip(truth.position, r))
    yaw = truth.euler[2]
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy, dz = head[0] - cam[0], head[1] - cam[1], head[2] - cam[2]
    return (c * dx + s * dy, -s * dx + c * dy, dz, math.remainder(head_yaw - yaw - math.pi, math.tau))


def base_poses(positions: np.ndarray, quaternions: np.ndarray, yaws: np.ndarray,
               camera_offset: Vec3, heads: np.ndarray, head_yaws: np.ndarray) -> np.ndarray:
    """`base_pose` of n drones (positions (n, 3), world, m; quaternions (n, 4); yaws (n,),
    rad, their Euler yaws) and heads (n, 3; head_yaws (n,)) at once, as (n, 4): its
    arithmetic element by element (cosines, sines and remainders from `math`), so its
    values bit for bit."""
    w, x, y, z = np.asarray(quaternions, float).T
    r = quat_to_matrix((w, x, y, z))
    p = np.asarray(positions, float).T
    cam = [p[i] + row[0] * camera_offset[0] + row[1] * camera_offset[1]
           + row[2] * camera_offset[2] for i, row in enumerate(r)]
    yaw_list = np.asarray(yaws, float).tolist()
    c = np.array([math.cos(a) for a in yaw_list])
    s = np.array([math.sin(a) for a in yaw_list])
    head = np.asarray(heads, float).T
    dx, dy, dz = head[0] - cam[0], head[1] - cam[1], head[2] - cam[2]
    phi = [math.remainder(h - a - math.pi, math.tau)
           for h, a in zip(np.asarray(head_yaws, float).tolist(), yaw_list)]
    return np.column_stack((c * dx + s * dy, -s * dx + c * dy, dz, phi))
