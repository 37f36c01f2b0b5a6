"""The primitives a posed subject is made of (`Capsule`, `Box`, `Ellipsoid`) and the posed
`Body` that holds them with the head truth: what scene/subject.py's forward kinematics
produces and what the renderers and the scene markers draw. Kept apart from the kinematics
so that drawing code needs only these plain shapes, not how a posture places them.

Frame: ``world`` (docs/design.md), right-handed, z up; lengths in metres; orientations
(w, x, y, z) unit quaternions from the primitive's own axes into ``world``; colours linear
RGB in 0..1.
"""

from __future__ import annotations

from dataclasses import dataclass

from scene.rotation import quat_to_matrix
from scene.truth import Quat, Vec3

RGB = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Capsule:
    """Tapered capsule: convex hull of the sphere (a, radius_a) and the sphere (b, radius_b).
    Limbs point from the proximal joint a to the distal one b. World frame, m."""

    name: str
    a: Vec3
    b: Vec3
    radius_a: float
    radius_b: float
    rgb: RGB


@dataclass(frozen=True, slots=True)
class Box:
    """Box of edge lengths `size` along its own axes, centred on `centre`; `orientation`
    (w, x, y, z) rotates box axes into world. World frame, m."""

    name: str
    centre: Vec3
    size: Vec3
    orientation: Quat
    rgb: RGB

    def corners(self) -> tuple[Vec3, ...]:
        """The 8 corners in world, m (box-axis signs in binary order −−−, −−+, …, +++)."""
        r = quat_to_matrix(self.orientation)
        hx, hy, hz = self.size[0] / 2, self.size[1] / 2, self.size[2] / 2
        cx, cy, cz = self.centre
        out = []
        for sx in (-hx, hx):
            for sy in (-hy, hy):
                for sz in (-hz, hz):
                    out.append((cx + r[0][0] * sx + r[0][1] * sy + r[0][2] * sz,
                                cy + r[1][0] * sx + r[1][1] * sy + r[1][2] * sz,
                                cz + r[2][0] * sx + r[2][1] * sy + r[2][2] * sz))
        return tuple(out)


@dataclass(frozen=True, slots=True)
class Ellipsoid:
    """Ellipsoid of semi-axes `radii` along its own axes; `orientation` (w, x, y, z)
    rotates them into world. For the head, own x is the facing direction. World, m."""

    name: str
    centre: Vec3
    radii: Vec3
    orientation: Quat
    rgb: RGB


@dataclass(frozen=True, slots=True)
class Body:
    """The posed body in world: every primitive a renderer draws, and the head truth."""

    ellipsoids: tuple[Ellipsoid, ...]   # head, hair, eyes, nose
    boxes: tuple[Box, ...]              # torso, pelvis, shirt front, feet
    capsules: tuple[Capsule, ...]       # neck, arms, hands, legs
    head_position: Vec3                 # head centre, world (m)
    head_yaw: float                     # facing yaw, world (rad)
