"""Rotations as plain float tuples: quaternions (w, x, y, z) and row-major matrices.

Euler angles are ZYX (yaw about world z up, then pitch about y, then roll about x) with
body x forward, y left, z up (REP-103): a positive pitch puts the nose down.
"""

from __future__ import annotations

import math

from scene.truth import Quat, Vec3


def quat_from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    """(w, x, y, z) of Rz(yaw)·Ry(pitch)·Rx(roll): rotates body vectors into world."""
    cr, sr = math.cos(roll / 2.0), math.sin(roll / 2.0)
    cp, sp = math.cos(pitch / 2.0), math.sin(pitch / 2.0)
    cy, sy = math.cos(yaw / 2.0), math.sin(yaw / 2.0)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def yaw_quat(yaw: float) -> Quat:
    """A pure rotation about world z (rad)."""
    return (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))


def quat_to_matrix(q: Quat) -> tuple[Vec3, Vec3, Vec3]:
    """Rotation matrix (rows) of a unit quaternion (w, x, y, z), in the unit form; the
    estimators' `flight.estimator.quaternion.body_to_world` is the firmware's form, kept
    apart on purpose (its docstring says why)."""
    w, x, y, z = q
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def tilt(q: Quat) -> float:
    """Angle between body z and world z (rad)."""
    _, x, y, _ = q
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))
