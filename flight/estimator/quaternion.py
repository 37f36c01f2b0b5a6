"""Quaternion arithmetic of the estimators, on plain float tuples (w, x, y, z), in the
firmware's form (kalman_core.c): the rotation matrix has the w² + x² − y² − z² diagonal,
which for a quaternion of norm n is n² times a rotation (never a shear), as between two
normalisations. Frames: ``body`` x forward, y left, z up; ``world`` z up (docs/design.md).

The simulator's own rotations (`scene.rotation`) use the unit-quaternion form
1 − 2(y² + z²); the two agree to rounding for unit quaternions but not bit for bit, and
each side's flights are pinned by its own form, so the two are kept apart on purpose.

``flight.estimator.ekf_kernels`` repeats these formulas, compiled, for the EKF (a compiled
kernel can only inline functions of its own module); its tests hold the two to the same
bits.
"""

from __future__ import annotations

import math

from flight.messages import Quat, Vec3

#: kalman_core.c EPS: keeps the rotation axis defined at zero rotation.
_EPS = 1e-6


def body_to_world(q: Quat) -> tuple[Vec3, Vec3, Vec3]:
    """Rows of the body→world rotation matrix of the unit quaternion q = (w, x, y, z)."""
    w, x, y, z = q
    return ((w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z))


def rotate_by(q: Quat, vx: float, vy: float, vz: float) -> Quat:
    """q ⊗ exp(v/2), normalised: q turned by the body-axis rotation vector v (rad)."""
    angle = math.sqrt(vx * vx + vy * vy + vz * vz) + _EPS
    ca = math.cos(angle / 2.0)
    sa = math.sin(angle / 2.0) / angle
    dw, dx, dy, dz = ca, sa * vx, sa * vy, sa * vz
    w, x, y, z = q
    return normalised((w * dw - x * dx - y * dy - z * dz,
                       w * dx + x * dw + y * dz - z * dy,
                       w * dy - x * dz + y * dw + z * dx,
                       w * dz + x * dy - y * dx + z * dw))


def normalised(q: Quat) -> Quat:
    w, x, y, z = q
    norm = math.sqrt(w * w + x * x + y * y + z * z) + _EPS
    return (w / norm, x / norm, y / norm, z / norm)


def euler_from_quaternion(q: Quat) -> Vec3:
    """(roll, pitch, yaw) in rad, ZYX (REP-103: positive pitch = nose down), of q."""
    w, x, y, z = q
    sin_pitch = max(-1.0, min(1.0, -2.0 * (x * z - w * y)))
    return (math.atan2(2.0 * (y * z + w * x), w * w - x * x - y * y + z * z),
            math.asin(sin_pitch),
            math.atan2(2.0 * (x * y + w * z), w * w + x * x - y * y - z * z))
