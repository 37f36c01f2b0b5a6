"""The camera image of a `Scene`: the room and the articulated person, seen through the
AI-deck pinhole (`sitl.scene.camera`) from any camera pose inside the room, as a 160×160 linear
grey image (float32 radiance; 1.0 = a white surface in full light at unit exposure), which
`CameraModel.capture` turns into the sensor's 8-bit frame.

opencv + numpy on one core, no GPU, no display: about 0.4 ms a frame while the subject
holds still, 0.5 ms while it moves (`bench.render`). What depends on the room or the
body but not on the camera is prepared once per Room and per Body object (found by
identity; `sitl.scene.subject.body` gives the same object for an unchanged pose), so a frame
costs only its camera-dependent work; the output is the same as without the caches.

Projection: world → optical frame (z forward, x right, y down) → pinhole pixels. Everything
is clipped at the near plane z = NEAR_M before projecting, so a primitive partly behind the
camera is cut, never mirrored through it.

Room: the camera is inside a convex box, so each pixel sees exactly one of the six surfaces
and the room can occlude nothing inside it. Each surface is clipped to the near plane and
projected to a convex polygon; its pre-shaded texture is mapped by the plane's homography
(cv2.warpPerspective over the polygon's bounding box) and copied through the polygon's
mask. Lighting is flat per surface: `Room.light_gain` × (ambient + (1 − ambient) ·
max(0, n · light)), baked into the cached texture.

Person: a painter's algorithm, far to near by the distance from the camera to each
primitive's centre (capsule midpoint, box centre, the nearest ellipsoid of the head). It
is right wherever the nearer of two overlapping parts also has the nearer centre, which
holds for the body's compact parts; where parts interpenetrate (thigh tops in the pelvis,
the torso's bottom in it) the overlap takes the colour of the one with the nearer centre,
and since those share a colour or meet at a clothing line, that only moves the line a
little. Exceptions so that the head reads right (the CNN's target and its facing angle
phi):
* the ellipsoids (head and hair) are one item, drawn per pixel by ray casting with a depth
  test between them and Lambert shading of the true normal: face where the head surface is
  nearer, hair where the hair shell is, so the face shows from the front, hair from behind;
* a capsule with an end inside an ellipsoid (the neck, which ends at the head centre) is
  drawn just before it, so the chin is never hidden by the neck.
Capsules are the convex hull of the exact perspective images (conics) of their two end
spheres; boxes draw their visible faces, each with its own Lambert shade; capsules get one
shade from their normal facing the camera. Colours are converted to grey with the Rec. 709
luma weights (the HM01B0 is monochrome; its spectral response is not modelled).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import cv2
import numpy as np

from sitl.rotation import quat_to_matrix
from sitl.scene.camera import DEFAULT_CAMERA, CameraConfig, CameraPose
from sitl.scene.room import Room, SurfaceLook
from sitl.scene.snapshot import Scene
from sitl.scene.subject import RGB, Body

# Frames are small (160×160): OpenCV's thread pool costs more than it saves here, and the
# other cores belong to the perception node or to other workers (3 % of a closed-loop
# flight's time on this 2-core machine). Process-wide, like OpenCV's own setting.
cv2.setNumThreads(1)

NEAR_M = 0.01            # near clipping plane, optical z (m): about the lens-to-nose distance
TEXELS_PER_M = 32.0      # room texture resolution: ≈ 2 px per texel at the closest floor
                         # point in view (1.2 m ahead of a camera 1 m up), ≈ 1 at 3 m
LUMA: RGB = (0.2126, 0.7152, 0.0722)  # Rec. 709 weights, linear RGB → grey
_ELLIPSE_POINTS = 16     # polygon vertices per projected sphere: < 0.4 px error at 20 px radius
_SHIFT = 4               # fixed-point bits for OpenCV polygon vertices (1/16 px)
_ONE = 1 << _SHIFT
_GROUT = 0.08            # tile grout width as a fraction of the tile side
# Directions sampling a sphere, for the rare primitive cut by the near plane.
_golden = math.pi * (3.0 - math.sqrt(5.0))
_SPHERE_DIRS = np.array([(math.sqrt(1 - z * z) * math.cos(_golden * i),
                          math.sqrt(1 - z * z) * math.sin(_golden * i), z)
                         for i, z in enumerate(np.linspace(-1 + 1 / 48, 1 - 1 / 48, 48))])
# Box corners in `Box.corners` order (x outermost) and the four corners of each face in
# cyclic order, for faces +x, +y, +z, −x, −y, −z.
_BOX_SIGNS = np.array([(sx, sy, sz) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                      float)
_BOX_FACES = np.array([(4, 5, 7, 6), (2, 3, 7, 6), (1, 3, 7, 5), (0, 1, 3, 2), (0, 1, 5, 4),
                       (0, 2, 6, 4)])
_CIRCLE = np.linspace(0.0, 2.0 * math.pi, _ELLIPSE_POINTS, endpoint=False)
_COS, _SIN = np.cos(_CIRCLE), np.sin(_CIRCLE)
_Prepared = TypeVar("_Prepared")


def grey(rgb: RGB) -> float:
    """Reflectance seen by the monochrome camera for a linear RGB colour (0..1)."""
    return LUMA[0] * rgb[0] + LUMA[1] * rgb[1] + LUMA[2] * rgb[2]


def surface_pattern(look: SurfaceLook, size_u_m: float, size_v_m: float) -> np.ndarray:
    """Reflectance texture (float32, 0..1, rows along v, columns along u, TEXELS_PER_M) of
    a `size_u_m` × `size_v_m` surface with this look. A pure function of its arguments:
    the pattern comes from `look.texture_seed`."""
    return _pattern(look, size_u_m, size_v_m).copy()


@functools.lru_cache(maxsize=64)
def _pattern(look: SurfaceLook, size_u_m: float, size_v_m: float) -> np.ndarray:
    w = max(2, round(size_u_m * TEXELS_PER_M))
    h = max(2, round(size_v_m * TEXELS_PER_M))
    rng = np.random.default_rng(look.texture_seed)
    u_m = (np.arange(w) + 0.5) / TEXELS_PER_M
    v_m = (np.arange(h) + 0.5) / TEXELS_PER_M
    g, c, s = look.grey, look.texture_contrast, look.texture_scale_m
    if look.texture == "flat":
        pattern = np.full((h, w), g)
    elif look.texture == "noise":
        # Smooth noise of feature size `s`: white noise on an s-spaced grid, upsampled
        # bicubically (per texel when s is below the texel size), std c·g.
        gw, gh = min(w, math.ceil(size_u_m / s) + 1), min(h, math.ceil(size_v_m / s) + 1)
        n = cv2.resize(rng.standard_normal((gh, gw)).astype(np.float32), (w, h),
                       interpolation=cv2.INTER_CUBIC).astype(float)
        pattern = g * (1.0 + c * (n - n.mean()) / max(n.std(), 1e-9))
    elif look.texture == "tiles":
        # Square tiles of side `s` at a random phase, each a little lighter or darker,
        # with grout lines c·g darker than the mean.
        fu = u_m / s + rng.uniform()
        fv = v_m / s + rng.uniform()
        iu, iv = np.floor(fu).astype(int), np.floor(fv).astype(int)
        shade = rng.uniform(-0.3, 0.3, (iv[-1] - iv[0] + 1, iu[-1] - iu[0] + 1))
        pattern = g * (1.0 + c * shade[(iv - iv[0])[:, None], (iu - iu[0])[None, :]])
        grout = ((fv % 1.0) < _GROUT)[:, None] | ((fu % 1.0) < _GROUT)[None, :]
        pattern[grout] = g * (1.0 - c)
    else:  # stripes: bands of width `s` across u, alternately c·g lighter and darker
        band = np.floor(u_m / s + rng.uniform()).astype(int) % 2
        pattern = np.broadcast_to(g * (1.0 + c * (2.0 * band - 1.0)), (h, w))
    return np.clip(pattern, 0.0, 1.0).astype(np.float32)


@dataclass(frozen=True, slots=True)
class _RoomDraw:
    """The room ready to draw: surface corners (6, 4, 3; world, cyclic), shaded textures
    (radiance), and `bases` (6, 3, 3) mapping texture pixel (s, t, 1) to a world point."""

    corners: np.ndarray
    textures: tuple[np.ndarray, ...]
    bases: np.ndarray


@functools.lru_cache(maxsize=32)
def _room(room: Room) -> _RoomDraw:
    corners, textures, bases = [], [], []
    for s in room.surfaces():
        p0, eu, ev = np.array(s.corner), np.array(s.edge_u), np.array(s.edge_v)
        size_u, size_v = float(np.linalg.norm(eu)), float(np.linalg.norm(ev))
        cos_light = float(np.dot(s.normal, room.light_direction))
        texture = _pattern(s.look, size_u, size_v) * np.float32(_shade(room, cos_light))
        h, w = texture.shape
        # Texel (s, t) has its centre at p0 + (s + ½)·eu/w + (t + ½)·ev/h (OpenCV pixel
        # centres at integers).
        bases.append(np.column_stack((eu / w, ev / h, p0 + 0.5 * (eu / w + ev / h))))
        corners.append((p0, p0 + eu, p0 + eu + ev, p0 + ev))
        textures.append(texture.astype(np.float32))
    return _RoomDraw(np.array(corners), tuple(textures), np.array(bases))


class _ByIdentity(Generic[_Prepared]):
    """What `prepare` made of the last few argument tuples, found again by the arguments'
    identity: hashing and comparing a Room or a Body by value costs more than drawing it.
    Each entry holds its arguments, which keeps their ids unique."""

    def __init__(self, prepare: Callable[..., _Prepared], size: int = 32) -> None:
        self._prepare, self._size = prepare, size
        self._entries: dict[tuple[int, ...], tuple[tuple[object, ...], _Prepared]] = {}

    def __call__(self, *args: object) -> _Prepared:
        key = tuple(map(id, args))
        hit = self._entries.get(key)
        if hit is not None:
            return hit[1]
        if len(self._entries) >= self._size:
            self._entries.clear()
        prepared = self._prepare(*args)
        self._entries[key] = (args, prepared)
        return prepared


_room_draw = _ByIdentity(_room)


def _shade(room: Room, cos_light: np.ndarray | float) -> np.ndarray | float:
    """Radiance per unit reflectance of a surface at cos(angle to the light)."""
    return room.light_gain * (room.ambient + (1.0 - room.ambient) * np.maximum(cos_light, 0.0))


def _clip(poly: list[list[float]], axis: int, bound: float, keep_above: bool
          ) -> list[list[float]]:
    """Sutherland–Hodgman: the part of a convex polygon (vertex lists in cyclic order)
    with coordinate `axis` ≥ `bound` (`keep_above`) or ≤ it. Plain floats: for a handful
    of vertices Python beats numpy."""
    out = []
    prev = poly[-1]
    prev_in = (prev[axis] >= bound) == keep_above
    for p in poly:
        p_in = (p[axis] >= bound) == keep_above
        if p_in != prev_in:
            t = (bound - prev[axis]) / (p[axis] - prev[axis])
            out.append([a + t * (b - a) for a, b in zip(prev, p)])
        if p_in:
            out.append(p)
        prev, prev_in = p, p_in
    return out


def _pixels(p: np.ndarray, cfg: CameraConfig) -> np.ndarray:
    """Pinhole pixels of optical-frame points (..., 3) with z > 0 → (..., 2)."""
    return p[..., :2] * (cfg.focal_px / p[..., 2:3]) + (cfg.cx_px, cfg.cy_px)


def _fixed(uv: np.ndarray) -> np.ndarray:
    """Pixel coordinates as OpenCV's fixed-point polygon vertices (int32, _SHIFT bits)."""
    return np.rint(uv * _ONE).astype(np.int32)


def _draw_room(out: np.ndarray, room: Room, pose: CameraPose, cfg: CameraConfig) -> None:
    h_img, w_img = out.shape
    f, cx, cy = cfg.focal_px, cfg.cx_px, cfg.cy_px
    prepared = _room_draw(room)
    corners = ((prepared.corners - pose.position) @ pose.rotation).tolist()
    # Texture pixel → homogeneous image pixel: K · R_cw · (basis · (s, t, 1) − C).
    k_rcw = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]) @ pose.rotation.T
    homographies = k_rcw @ prepared.bases
    homographies[:, :, 2] -= k_rcw @ pose.position
    for corners_cam, texture, hom in zip(corners, prepared.textures, homographies):
        poly = _clip(corners_cam, 2, NEAR_M, True)
        if len(poly) < 3:
            continue
        uv = [[f * x / z + cx, f * y / z + cy] for x, y, z in poly]
        us, vs = [p[0] for p in uv], [p[1] for p in uv]
        if min(us) < -w_img or max(us) > 2 * w_img or min(vs) < -h_img or max(vs) > 2 * h_img:
            # Cut far-off vertices (near-plane points project thousands of pixels out) to
            # just around the image: OpenCV's polygon fill slows with the polygon's size.
            for axis, bound, above in ((0, -1.0, True), (0, w_img, False),
                                       (1, -1.0, True), (1, h_img, False)):
                uv = _clip(uv, axis, bound, above)
                if len(uv) < 3:
                    break
            if len(uv) < 3:
                continue
            us, vs = [p[0] for p in uv], [p[1] for p in uv]
        x0, x1 = max(0, math.floor(min(us))), min(w_img, math.ceil(max(us)) + 1)
        y0, y1 = max(0, math.floor(min(vs))), min(h_img, math.ceil(max(vs)) + 1)
        if x0 >= x1 or y0 >= y1:
            continue
        hom[0] -= x0 * hom[2]   # into the bounding box's pixels
        hom[1] -= y0 * hom[2]
        size = (x1 - x0, y1 - y0)
        # Pixels whose ray meets the plane behind the camera get texture too (the
        # homography mirrors them); the polygon's mask keeps only the true ones.
        warped = cv2.warpPerspective(texture, hom, size, flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE)
        mask = np.zeros((size[1], size[0]), np.uint8)
        vertices = np.array([(round((u - x0) * _ONE), round((v - y0) * _ONE))
                             for u, v in uv], np.int32)
        cv2.fillConvexPoly(mask, vertices, 1, cv2.LINE_8, _SHIFT)
        cv2.copyTo(warped, mask, out[y0:y1, x0:x1])


def _fill_clipped(out: np.ndarray, points_cam: np.ndarray, value: float,
                  cfg: CameraConfig) -> None:
    """Fill the image of the convex hull of `points_cam` (optical frame) cut at the near
    plane: the points in front, plus where the segments from them to the points behind
    cross the plane (those lie inside the hull, since it is convex)."""
    front = points_cam[:, 2] > NEAR_M
    if not front.any():
        return
    ahead, behind = points_cam[front], points_cam[~front]
    if len(behind):
        t = (NEAR_M - ahead[:, None, 2]) / (behind[None, :, 2] - ahead[:, None, 2])
        cut = ahead[:, None, :] + t[..., None] * (behind[None, :, :] - ahead[:, None, :])
        ahead = np.concatenate((ahead, cut.reshape(-1, 3)))
    hull = cv2.convexHull(_fixed(_pixels(ahead, cfg)).reshape(-1, 1, 2))
    cv2.fillConvexPoly(out, hull, value, cv2.LINE_8, _SHIFT)


def _sphere_polygons(c: np.ndarray, r: np.ndarray, ok: np.ndarray,
                     cfg: CameraConfig) -> np.ndarray:
    """Exact perspective images of spheres (centres c (N, 3) optical frame, radii r (N,))
    as fixed-point polygons (N, _ELLIPSE_POINTS, 2); rows not `ok` (z − r ≤ NEAR_M) are
    finite garbage.

    The silhouette cone of a sphere meets the image plane in the ellipse with centre
    f·z·(x, y)/w and shape E = (f·r/w)²·(w·I + p pᵀ), p = (x, y), w = z² − r² (from the
    dual conic K (r²I − c cᵀ) Kᵀ); its boundary is centre + L (cos, sin), L Lᵀ = E
    (Cholesky)."""
    x, y, z = c[:, 0], c[:, 1], c[:, 2]
    w = np.where(ok, z * z - r * r, 1.0)
    s = (cfg.focal_px * _ONE) * r / w      # fixed point from here on
    wx = w + x * x
    l11 = (s * np.sqrt(wx))[:, None]
    l21 = (s * x * y / np.sqrt(wx))[:, None]
    l22 = (s * np.sqrt(w * (wx + y * y) / wx))[:, None]
    k = (cfg.focal_px * _ONE) * z / w
    out = np.empty((len(c), _ELLIPSE_POINTS, 2))
    out[:, :, 0] = (k * x + cfg.cx_px * _ONE)[:, None] + l11 * _COS
    out[:, :, 1] = (k * y + cfg.cy_px * _ONE)[:, None] + l21 * _COS + l22 * _SIN
    return np.rint(out).astype(np.int32)


@functools.lru_cache(maxsize=4)
def _rays(cfg: CameraConfig) -> np.ndarray:
    """Ray through each pixel centre in the optical frame, (dx, dy, 1): (3, height, width)."""
    v, u = np.mgrid[0:cfg.height_px, 0:cfg.width_px]
    return np.stack(((u - cfg.cx_px) / cfg.focal_px, (v - cfg.cy_px) / cfg.focal_px,
                     np.ones(u.shape)))


@dataclass(frozen=True, slots=True)
class _Ellipsoids:
    """The body's ellipsoids in the optical frame: centres (N, 3); shape matrices S
    (N, 3, 3; the solid is (x − c)ᵀ S⁻¹ (x − c) ≤ 1); `unit` (N, 3, 3) =
    diag(1/radii)·Rᵀ, taking offsets from the centre into the ellipsoid's unit-sphere
    coordinates; grey albedo (N,)."""

    centres: np.ndarray
    shapes: np.ndarray
    unit: np.ndarray
    albedo: np.ndarray


def _draw_head(out: np.ndarray, e: _Ellipsoids, light_cam: np.ndarray, room: Room,
               cfg: CameraConfig) -> None:
    """Ray-cast a group of ellipsoids wholly beyond the near plane, the camera outside
    each: the nearest surface wins per pixel, Lambert-shaded by its true normal."""
    f, cx, cy = cfg.focal_px, cfg.cx_px, cfg.cy_px
    c, shapes, m = e.centres, e.shapes, e.unit
    # Image bounding boxes from the dual conic K (S − c cᵀ) Kᵀ: image ellipse centre mu
    # and shape E, half-extents √E00, √E11 (normalised image coordinates). Plain floats:
    # for two ellipsoids Python beats numpy.
    lo_u = lo_v = math.inf
    hi_u = hi_v = -math.inf
    for (x, y, z), s in zip(c.tolist(), shapes.tolist()):
        w = z * z - s[2][2]
        mu_x, mu_y = (z * x - s[0][2]) / w, (z * y - s[1][2]) / w
        half_x = math.sqrt(max((s[0][0] - x * x) / w + mu_x * mu_x, 0.0))
        half_y = math.sqrt(max((s[1][1] - y * y) / w + mu_y * mu_y, 0.0))
        lo_u, hi_u = min(lo_u, (mu_x - half_x) * f + cx), max(hi_u, (mu_x + half_x) * f + cx)
        lo_v, hi_v = min(lo_v, (mu_y - half_y) * f + cy), max(hi_v, (mu_y + half_y) * f + cy)
    h_img, w_img = out.shape
    x0, x1 = max(0, math.floor(lo_u)), min(w_img, math.ceil(hi_u) + 1)
    y0, y1 = max(0, math.floor(lo_v)), min(h_img, math.ceil(hi_v) + 1)
    if x0 >= x1 or y0 >= y1:
        return
    # In unit-sphere coordinates the camera is at o and the ray of direction d (z = 1, so
    # the hit parameter t is the depth) runs along d' = M d: |o + t d'|² = 1.
    d = m @ _rays(cfg)[:, y0:y1, x0:x1].reshape(3, -1)          # (N, 3, P)
    o = -(m @ c[:, :, None])                                      # (N, 3, 1)
    a = (d * d).sum(axis=1)
    b = (o.transpose(0, 2, 1) @ d)[:, 0]
    disc = b * b - a * ((o * o).sum(axis=(1, 2)) - 1.0)[:, None]
    hit = disc > 0.0
    t = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0.0))) / a, 0.0)
    p = o + t[:, None] * d                       # hit point on the unit sphere
    # World normal ∝ Mᵀ p; Lambert with the light, both in the optical frame.
    n = m.transpose(0, 2, 1) @ p
    cos_l = ((m @ light_cam)[:, None, :] @ p)[:, 0] / np.sqrt((n * n).sum(axis=1))
    value = e.albedo[:, None] * _shade(room, cos_l)
    depth = np.where(hit, t, np.inf)
    best, best_depth = value[0], depth[0]
    for k in range(1, len(c)):
        nearer = depth[k] < best_depth
        best = np.where(nearer, value[k], best)
        best_depth = np.where(nearer, depth[k], best_depth)
    size = (y1 - y0, x1 - x0)
    np.copyto(out[y0:y1, x0:x1], best.reshape(size), where=np.isfinite(best_depth).reshape(size))


@dataclass(frozen=True, slots=True)
class _Capsules:
    """A body's n capsules, camera-independent (world): ends (2n, 3; a in rows < n, b in
    rows ≥ n) and their radii (2n,), axes b − a (n, 3) and their squared lengths (n,),
    midpoints (n, 3), grey albedo (n,), and whether an end lies inside an ellipsoid (n,
    bool; such a capsule, the neck, sorts just behind the head)."""

    ends: np.ndarray
    radii: np.ndarray
    axes: np.ndarray
    axes_sq: np.ndarray
    mids: np.ndarray
    albedo: np.ndarray
    attached: np.ndarray


@dataclass(frozen=True, slots=True)
class _Heads:
    """A body's N ellipsoids, camera-independent (world): centres (N, 3, and as tuples),
    axes (N, 3, 3; world ← own), radii (N, 3), grey albedo (N,), and a distance from each
    centre beyond which no point is inside it (m, a little over the largest semi-axis)."""

    centres: np.ndarray
    centre_tuples: tuple[tuple[float, float, float], ...]
    axes: np.ndarray
    radii: np.ndarray
    albedo: np.ndarray
    reach: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class _Boxes:
    """A body's M boxes, camera-independent (world): centres (M, 3, and as tuples), half
    sizes twice over (M, 6: x, y, z, x, y, z), axes (M, 3, 3; world ← own), corners (M, 8,
    3; `_BOX_SIGNS` order) and each face's radiance in the room's light (M lists of 6,
    `_BOX_FACES` order)."""

    centres: np.ndarray
    centre_tuples: tuple[tuple[float, float, float], ...]
    half_twice: np.ndarray
    axes: np.ndarray
    corners: np.ndarray
    face_values: list[list[float]]


@dataclass(frozen=True, slots=True)
class _BodyDraw:
    """What `_draw_body` needs of a body that does not depend on the camera, in one room's
    light (world): made once per Body and Room, since `sitl.scene.subject.body` gives the same
    Body object for as long as the subject holds still. None for an absent kind."""

    light: np.ndarray            # the room's light direction (3,)
    capsules: _Capsules | None
    heads: _Heads | None
    boxes: _Boxes | None


def _prepare_body(body: Body, room: Room) -> _BodyDraw:
    """The `_BodyDraw` of a body in a room (the arrays `_draw_body` once built per frame)."""
    light = np.array(room.light_direction)
    caps, ell = body.capsules, body.ellipsoids
    capsules = heads = boxes = None
    n = len(caps)
    if ell:
        heads = _Heads(np.array([e.centre for e in ell]), tuple(e.centre for e in ell),
                       np.array([quat_to_matrix(e.orientation) for e in ell]),
                       np.array([e.radii for e in ell]), np.array([grey(e.rgb) for e in ell]),
                       tuple(1.001 * max(e.radii) for e in ell))
    if n:
        ends = np.array([k.a for k in caps] + [k.b for k in caps])
        radii = np.array([k.radius_a for k in caps] + [k.radius_b for k in caps])
        attached = np.zeros(n, bool)
        if ell:
            inside = _inside(ends, heads).any(axis=0)
            attached = inside[:n] | inside[n:]
        axes = ends[n:] - ends[:n]
        capsules = _Capsules(ends, radii, axes, (axes * axes).sum(axis=1),
                             0.5 * (ends[:n] + ends[n:]), np.array([grey(k.rgb) for k in caps]),
                             attached)
    if body.boxes:
        b_centres = np.array([o.centre for o in body.boxes])
        b_half = 0.5 * np.array([o.size for o in body.boxes])
        b_axes = np.array([quat_to_matrix(o.orientation) for o in body.boxes])
        corners = (b_centres[:, None, :]
                   + (_BOX_SIGNS * b_half[:, None, :]) @ b_axes.transpose(0, 2, 1))
        light_own = light @ b_axes
        face_values = (np.array([grey(o.rgb) for o in body.boxes])[:, None]
                       * _shade(room, np.concatenate((light_own, -light_own), axis=1))).tolist()
        boxes = _Boxes(b_centres, tuple(o.centre for o in body.boxes),
                       np.concatenate((b_half, b_half), axis=1), b_axes, corners, face_values)
    return _BodyDraw(light, capsules, heads, boxes)


_body_draw = _ByIdentity(_prepare_body)


def _inside(points: np.ndarray, heads: _Heads) -> np.ndarray:
    """Whether world points (P, 3) lie inside each ellipsoid: (N, P) bool."""
    return ((((points[None] - heads.centres[:, None]) @ heads.axes) / heads.radii[:, None, :])
            ** 2).sum(axis=-1) < 1.0


def _draw_body(out: np.ndarray, body: Body, room: Room, pose: CameraPose,
               cfg: CameraConfig) -> None:
    """Painter's algorithm over the body's primitives (see the module docstring)."""
    prep = _body_draw(body, room)
    cam, rot = pose.position, pose.rotation
    cam_t = tuple(cam.tolist())
    light = prep.light
    light_cam = light @ rot
    items: list[tuple[float, int, int]] = []   # (distance, kind, index), drawn far to near

    # Ellipsoids (head, hair): one item, at the distance of the nearest centre.
    e = prep.heads
    if e is not None:
        e_cam_axes = rot.T @ e.axes                                        # optical ← own
        head = _Ellipsoids(
            (e.centres - cam) @ rot,
            (e_cam_axes * e.radii[:, None, :] ** 2) @ e_cam_axes.transpose(0, 2, 1),
            e_cam_axes.transpose(0, 2, 1) / e.radii[:, :, None],
            e.albedo)
        dists = [math.dist(cam_t, c) for c in e.centre_tuples]
        head_dist = min(dists)
        # The exact test only where the camera may be inside: within an ellipsoid's
        # largest semi-axis (and a margin for rounding) of its centre.
        camera_inside = (any(d < r for d, r in zip(dists, e.reach))
                         and bool(_inside(cam[None], e).any()))
        items.append((head_dist, 0, 0))

    k = prep.capsules
    if k is not None:
        n = len(k.albedo)
        ends_cam = (k.ends - cam) @ rot
        front = ends_cam[:, 2] - k.radii > NEAR_M
        polys = _sphere_polygons(ends_cam, k.radii, front, cfg)
        outlines = np.concatenate((polys[:n], polys[n:]), axis=1)   # both ends' points
        both_front = (front[:n] & front[n:]).tolist()
        # One shade per capsule, from its normal facing the camera (the direction to the
        # camera less its component along the axis).
        to_cam = cam - k.mids
        normal = to_cam - ((to_cam * k.axes).sum(axis=1) / k.axes_sq)[:, None] * k.axes
        normal_sq = (normal * normal).sum(axis=1)
        to_cam_sq = (to_cam * to_cam).sum(axis=1)
        # Seen along its axis, a capsule shows the end cap, which faces the camera.
        along = ~(normal_sq > 1e-12)    # NaN too: a capsule of zero length
        if along.any():
            normal = np.where(along[:, None], to_cam, normal)
            normal_sq = np.where(along, to_cam_sq, normal_sq)
        cos_l = normal @ light / np.sqrt(normal_sq)
        cap_value = (k.albedo * _shade(room, cos_l)).tolist()
        cap_dist = np.sqrt(to_cam_sq)
        if e is not None:
            # A capsule ending inside an ellipsoid (the neck in the head) sorts just
            # behind the head.
            cap_dist = np.where(k.attached, head_dist + 1e-6, cap_dist)
        items += [(d, 1, i) for i, d in enumerate(cap_dist.tolist())]

    # Boxes: corners, and each face seen when the camera is beyond its plane.
    b = prep.boxes
    if b is not None:
        corners_cam = (b.corners - cam) @ rot
        in_front = corners_cam[:, :, 2:] > NEAR_M
        box_front = in_front.all(axis=(1, 2)).tolist()
        # Corners behind the near plane get finite garbage: such boxes are not drawn by face.
        projectable = corners_cam if all(box_front) else np.where(in_front, corners_cam, 1.0)
        # Contiguous: OpenCV takes each face's (4, 2) vertices only from contiguous memory,
        # which the fancy index does not promise.
        faces = np.ascontiguousarray(_fixed(_pixels(projectable, cfg))[:, _BOX_FACES])
        cam_own = ((cam - b.centres)[:, None, :] @ b.axes)[:, 0]
        # Faces +x, +y, +z, −x, −y, −z, as in _BOX_FACES: −x > h is x < −h.
        visible = (np.concatenate((cam_own, -cam_own), axis=1) > b.half_twice).tolist()
        items += [(math.dist(cam_t, c), 2, i) for i, c in enumerate(b.centre_tuples)]

    items.sort(reverse=True)
    for _, kind, i in items:
        if kind == 0:
            if camera_inside:
                continue  # inside the head: nothing of it is seen from within
            if all(z - math.sqrt(s) > NEAR_M
                   for z, s in zip(head.centres[:, 2].tolist(), head.shapes[:, 2, 2].tolist())):
                _draw_head(out, head, light_cam, room, cfg)
            else:
                # Cut by the near plane: flat-shaded hulls, as if facing the camera.
                for j in range(len(e.albedo)):
                    pts = ((_SPHERE_DIRS * e.radii[j]) @ e.axes[j].T + e.centres[j] - cam) @ rot
                    _fill_clipped(out, pts, float(head.albedo[j] * _shade(room, -light_cam[2])),
                                  cfg)
        elif kind == 1:
            if both_front[i]:
                cv2.fillConvexPoly(out, cv2.convexHull(outlines[i]), cap_value[i],
                                   cv2.LINE_8, _SHIFT)
            else:
                pts = np.concatenate((ends_cam[i] + _SPHERE_DIRS * k.radii[i],
                                      ends_cam[i + n] + _SPHERE_DIRS * k.radii[i + n]))
                _fill_clipped(out, pts, cap_value[i], cfg)
        elif box_front[i]:
            for face in range(6):
                if visible[i][face]:
                    cv2.fillConvexPoly(out, faces[i, face], b.face_values[i][face],
                                       cv2.LINE_8, _SHIFT)
        else:
            _fill_clipped(out, corners_cam[i], sum(b.face_values[i]) / 6.0, cfg)


def render(scene: Scene, pose: CameraPose, config: CameraConfig = DEFAULT_CAMERA) -> np.ndarray:
    """Linear grey image (float32, height × width of `config`) of `scene` seen from a
    camera at `pose` (world; from `camera_pose`), which must lie inside the room."""
    out = np.zeros((config.height_px, config.width_px), np.float32)
    _draw_room(out, scene.room, pose, config)
    _draw_body(out, scene.body, scene.room, pose, config)
    return out
