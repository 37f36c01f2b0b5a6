"""The CNN's target: the subject's head in the drone's ``base`` frame.

``base`` (docs/design.md) has its origin at the camera and the drone's yaw, but is level: the
frame Frontnet's outputs (x, y, z, phi) are given in (docs/reference.md §1). The world's
truth log, the truth-fed oracle GAP8 and the dataset generator all label with this one
function, so a label in training means what it means in flight.
"""

from __future__ import annotations

import math

from sitl.rotation import quat_to_matrix
from sitl.truth import DroneTruth, Vec3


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
