"""The room the flight happens in: a floor, four walls and a ceiling, each an axis-aligned
rectangle with an appearance the camera renderer draws and can randomise.

Frame (docs/design.md): ``world``, z up, origin on the floor below the drone's take-off point,
x along the drone's initial heading. The default room is 10 × 8 × 3 m with 2 m behind the
take-off point, so the subject's start at (6, 0), about 6 m ahead as in the paper's in-field
tests, stands 2 m in front of the far wall. Metres throughout; grey levels are reflectances
in 0..1 for the monochrome camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from scene.truth import Vec3

Texture = Literal["flat", "noise", "tiles", "stripes"]
TEXTURES: tuple[Texture, ...] = ("flat", "noise", "tiles", "stripes")
# Sun-like light from above and a little ahead-left; z completes the unit vector.
_DEFAULT_LIGHT: Vec3 = (0.3, 0.2, math.sqrt(1.0 - 0.3**2 - 0.2**2))
SURFACE_NAMES: tuple[str, ...] = ("floor", "ceiling", "wall_x_min", "wall_x_max",
                                  "wall_y_min", "wall_y_max")


@dataclass(frozen=True, slots=True)
class SurfaceLook:
    """How one room surface looks. The renderer owns what each texture means; these only
    pick and parametrise it, so that the same values always give the same image."""

    grey: float = 0.5               # mean reflectance, 0 black … 1 white
    texture: Texture = "noise"
    texture_seed: int = 0           # seeds the renderer's texture pattern
    texture_scale_m: float = 0.25   # feature size of the pattern on the surface (m)
    texture_contrast: float = 0.2   # pattern amplitude as a fraction of `grey`, 0..1

    def __post_init__(self) -> None:
        if not 0.0 <= self.grey <= 1.0:
            raise ValueError(f"grey must be in [0, 1], got {self.grey}")
        if self.texture not in TEXTURES:
            raise ValueError(f"texture must be one of {', '.join(TEXTURES)}, "
                             f"got {self.texture!r}")
        if self.texture_scale_m <= 0.0:
            raise ValueError(f"texture_scale_m must be > 0, got {self.texture_scale_m}")
        if not 0.0 <= self.texture_contrast <= 1.0:
            raise ValueError(f"texture_contrast must be in [0, 1], got {self.texture_contrast}")


@dataclass(frozen=True, slots=True)
class RoomSurface:
    """One rectangle of the room in world: the points corner + a·edge_u + b·edge_v for
    a, b in [0, 1]; `normal` is the unit normal pointing into the room."""

    name: str
    corner: Vec3
    edge_u: Vec3
    edge_v: Vec3
    normal: Vec3
    look: SurfaceLook


def _default_walls() -> tuple[SurfaceLook, SurfaceLook, SurfaceLook, SurfaceLook]:
    return tuple(SurfaceLook(grey=0.65, texture="noise", texture_seed=i + 2,
                             texture_scale_m=0.4, texture_contrast=0.15) for i in range(4))


@dataclass(frozen=True, slots=True)
class Room:
    """A box-shaped room in world. `origin_x_m`, `origin_y_m` are the world coordinates
    of its corner with the smallest x and y; the take-off point (0, 0) must be inside."""

    size_x_m: float = 10.0
    size_y_m: float = 8.0
    height_m: float = 3.0
    origin_x_m: float = -2.0
    origin_y_m: float = -4.0
    floor: SurfaceLook = SurfaceLook(grey=0.35, texture="tiles", texture_seed=0,
                                     texture_scale_m=0.5, texture_contrast=0.25)
    ceiling: SurfaceLook = SurfaceLook(grey=0.8, texture="flat", texture_seed=1)
    # Order: x_min (behind the take-off point), x_max (behind the subject), y_min, y_max.
    walls: tuple[SurfaceLook, SurfaceLook, SurfaceLook, SurfaceLook] = field(
        default_factory=_default_walls)
    ambient: float = 0.6            # share of the light that is diffuse, 0..1
    light_direction: Vec3 = _DEFAULT_LIGHT  # unit, world, from the scene toward the light
    light_gain: float = 1.0         # overall brightness multiplier (exposure)

    def __post_init__(self) -> None:
        for name in ("size_x_m", "size_y_m", "height_m"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not (self.origin_x_m < 0.0 < self.origin_x_m + self.size_x_m
                and self.origin_y_m < 0.0 < self.origin_y_m + self.size_y_m):
            raise ValueError("origin_x_m/origin_y_m: the take-off point (0, 0) must lie "
                             "inside the room")
        if len(self.walls) != 4:
            raise ValueError(f"walls: four looks needed, got {len(self.walls)}")
        if not 0.0 <= self.ambient <= 1.0:
            raise ValueError(f"ambient must be in [0, 1], got {self.ambient}")
        if abs(math.hypot(*self.light_direction) - 1.0) > 1e-3:
            raise ValueError(f"light_direction must be a unit vector, got {self.light_direction}")
        if self.light_gain <= 0.0:
            raise ValueError(f"light_gain must be > 0, got {self.light_gain}")

    def contains(self, x_m: float, y_m: float) -> bool:
        """Whether the floor point (x, y) in world lies inside the room."""
        return (self.origin_x_m <= x_m <= self.origin_x_m + self.size_x_m
                and self.origin_y_m <= y_m <= self.origin_y_m + self.size_y_m)

    def surfaces(self) -> tuple[RoomSurface, ...]:
        """Floor, ceiling and the four walls (order of SURFACE_NAMES), world frame."""
        x0, y0, sx, sy, h = (self.origin_x_m, self.origin_y_m, self.size_x_m,
                             self.size_y_m, self.height_m)
        x1, y1 = x0 + sx, y0 + sy
        wx, wy, wz = (sx, 0.0, 0.0), (0.0, sy, 0.0), (0.0, 0.0, h)
        return (
            RoomSurface("floor", (x0, y0, 0.0), wx, wy, (0.0, 0.0, 1.0), self.floor),
            RoomSurface("ceiling", (x0, y0, h), wx, wy, (0.0, 0.0, -1.0), self.ceiling),
            RoomSurface("wall_x_min", (x0, y0, 0.0), wy, wz, (1.0, 0.0, 0.0), self.walls[0]),
            RoomSurface("wall_x_max", (x1, y0, 0.0), wy, wz, (-1.0, 0.0, 0.0), self.walls[1]),
            RoomSurface("wall_y_min", (x0, y0, 0.0), wx, wz, (0.0, 1.0, 0.0), self.walls[2]),
            RoomSurface("wall_y_max", (x0, y1, 0.0), wx, wz, (0.0, -1.0, 0.0), self.walls[3]),
        )

    def with_random_look(self, rng: np.random.Generator) -> Room:
        """The same geometry with appearance and lighting drawn from `rng` (for dataset
        variety: the paper's training set spans many rooms and lights). Ranges keep the
        floor darker than the walls and the ceiling lightest, as in most indoor spaces."""
        def look(grey_range: tuple[float, float]) -> SurfaceLook:
            return SurfaceLook(grey=float(rng.uniform(*grey_range)),
                               texture=TEXTURES[int(rng.integers(len(TEXTURES)))],
                               texture_seed=int(rng.integers(2**31)),
                               texture_scale_m=float(rng.uniform(0.05, 0.8)),
                               texture_contrast=float(rng.uniform(0.0, 0.4)))

        floor = look((0.15, 0.6))
        ceiling = look((0.6, 0.95))
        walls = (look((0.35, 0.9)), look((0.35, 0.9)), look((0.35, 0.9)), look((0.35, 0.9)))
        azimuth = float(rng.uniform(-math.pi, math.pi))
        elevation = float(rng.uniform(math.radians(30.0), math.radians(85.0)))
        light = (math.cos(elevation) * math.cos(azimuth),
                 math.cos(elevation) * math.sin(azimuth), math.sin(elevation))
        return replace(self, floor=floor, ceiling=ceiling, walls=walls,
                       ambient=float(rng.uniform(0.35, 0.9)), light_direction=light,
                       light_gain=float(rng.uniform(0.6, 1.4)))
