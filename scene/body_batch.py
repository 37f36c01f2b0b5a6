"""Many subjects posed at once, straight into the renderer's arrays (`render.BodyDraw`):
for the dataset generator, which poses a new body for every frame it draws.

`scene.subject.body` builds one `Body` of frozen dataclasses per pose, which the
renderer then turns into arrays; here the posture's local body (the same cached
`subject._local_body`) becomes arrays once, and the facing yaw and floor position are
applied to all the poses together with numpy. The arithmetic is `subject._pose_body`'s,
operation for operation (IEEE double, the same order; the cosines and sines from `math`),
so the arrays are bit for bit those of ``render``'s own preparation of ``body(spec,
pose)`` (tests/scene/test_body_batch.py). World frame, metres, radians.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from scene.render import BodyDraw
from scene.subject import SubjectPose, SubjectSpec, _local_body


@functools.lru_cache(maxsize=1024)
def _local_arrays(spec: SubjectSpec, posture: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The local body of `subject._local_body` as the kernel's rows (`BodyDraw` layout,
    subject frame), and its head height (m). Cached alike: postures 0 and 1 recur."""
    local = _local_body(spec, posture)
    capsules = np.array([(*a, *b, ra, rb, *rgb) for _, a, b, ra, rb, rgb in local.capsules],
                        float)
    ellipsoids = np.array([(*c, *r, *q, *rgb) for _, c, r, q, rgb in local.ellipsoids], float)
    boxes = np.array([(*c, *size, *q, *rgb) for _, c, size, q, rgb in local.boxes], float)
    return capsules, ellipsoids, boxes, local.head_z


def head_heights(specs: Sequence[SubjectSpec], postures: Sequence[float]) -> np.ndarray:
    """Head centre heights above the floor (m, shape (n,)) of each spec in its posture,
    as `subject.head_pose` gives them."""
    return np.array([_local_arrays(s, p)[3] for s, p in zip(specs, postures)])


@dataclass(frozen=True, slots=True)
class PosedBodies:
    """n bodies in world, in the kernel's layout: capsules (n, k, 11), ellipsoids (n, e,
    13), boxes (n, m, 13), and the head centres (n, 3; m). All subjects have the same
    parts (every `SubjectSpec` does)."""

    capsules: np.ndarray
    ellipsoids: np.ndarray
    boxes: np.ndarray
    head_position: np.ndarray

    def draw(self, i: int) -> BodyDraw:
        """Body i as `render.draw_into` takes it (views)."""
        return BodyDraw(self.capsules[i], self.ellipsoids[i], self.boxes[i])


def _turn_points(rows: np.ndarray, first: int, x0: np.ndarray, y0: np.ndarray,
                 c: np.ndarray, s: np.ndarray) -> None:
    """Points at columns first..first+2 of rows (n, k, ·), subject frame → world, in
    place: `subject._pose_body`'s pt(), x0 + c·x − s·y, y0 + s·x + c·y."""
    x, y = rows[:, :, first].copy(), rows[:, :, first + 1]
    rows[:, :, first] = x0 + c * x - s * y
    rows[:, :, first + 1] = y0 + s * x + c * y


def _turn_quats(rows: np.ndarray, first: int, qw: np.ndarray, qz: np.ndarray) -> None:
    """Quaternions at columns first..first+3, in place: the yaw's ⊗ q (`_pose_body`'s
    rot())."""
    w, x, y, z = (rows[:, :, first + j].copy() for j in range(4))
    rows[:, :, first] = qw * w - qz * z
    rows[:, :, first + 1] = qw * x - qz * y
    rows[:, :, first + 2] = qw * y + qz * x
    rows[:, :, first + 3] = qw * z + qz * w


def pose_bodies(specs: Sequence[SubjectSpec], poses: Sequence[SubjectPose]) -> PosedBodies:
    """The bodies of specs[i] in poses[i] (world), as `render` draws ``body(spec, pose)``."""
    local = [_local_arrays(spec, pose.posture) for spec, pose in zip(specs, poses)]
    capsules, ellipsoids, boxes = (np.array([parts[k] for parts in local]) for k in range(3))
    yaw = [pose.yaw_rad for pose in poses]
    # (n, 1): one value per body, broadcast over its parts.
    x0, y0 = (np.array([[getattr(p, f)] for p in poses]) for f in ("x_m", "y_m"))
    c, s = (np.array([[fn(a)] for a in yaw]) for fn in (math.cos, math.sin))
    qw, qz = (np.array([[fn(a / 2)] for a in yaw]) for fn in (math.cos, math.sin))
    _turn_points(capsules, 0, x0, y0, c, s)
    _turn_points(capsules, 3, x0, y0, c, s)
    for rows in (ellipsoids, boxes):
        _turn_points(rows, 0, x0, y0, c, s)
        _turn_quats(rows, 6, qw, qz)
    head = np.column_stack((x0[:, 0], y0[:, 0], [parts[3] for parts in local]))
    return PosedBodies(capsules, ellipsoids, boxes, head)
