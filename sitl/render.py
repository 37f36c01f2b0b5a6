"""The camera image of a `Scene`: the room and the articulated person, seen through the
AI-deck pinhole (`sitl.camera`) from any camera pose inside the room, as a 160×160 linear
grey image (float32 radiance; 1.0 = a white surface in full light at unit exposure), which
`CameraModel.capture` turns into the sensor's 8-bit frame.

opencv + numpy on one core, no GPU, no display: about 0.5 ms a frame (`sitl.render_bench`).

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
from dataclasses import dataclass

import cv2
import numpy as np

from sitl.camera import DEFAULT_CAMERA, CameraConfig, CameraPose
from sitl.room import Room, SurfaceLook
from sitl.rotation import quat_to_matrix
from sitl.scene import Scene
from sitl.subject import RGB, Body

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


# The last rooms drawn, by identity: hashing and comparing a Room by value for the
# lru_cache costs more than drawing a wall. Holding the Room keeps its id unique.
_ROOMS_BY_ID: dict[int, tuple[Room, _RoomDraw]] = {}


def _room_draw(room: Room) -> _RoomDraw:
    hit = _ROOMS_BY_ID.get(id(room))
    if hit is not None and hit[0] is room:
        return hit[1]
    if len(_ROOMS_BY_ID) >= 32:
        _ROOMS_BY_ID.clear()
    prepared = _room(room)
    _ROOMS_BY_ID[id(room)] = (room, prepared)
    return prepared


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
    # and shape E, half-extents √E00, √E11 (normalised image coordinates).
    z = c[:, 2]
    w = z * z - shapes[:, 2, 2]
    mu = (z[:, None] * c[:, :2] - shapes[:, :2, 2]) / w[:, None]
    half = np.sqrt(np.maximum((shapes[:, (0, 1), (0, 1)] - c[:, :2] ** 2) / w[:, None]
                              + mu * mu, 0.0))
    lo = ((mu - half) * f + (cx, cy)).min(axis=0).tolist()
    hi = ((mu + half) * f + (cx, cy)).max(axis=0).tolist()
    h_img, w_img = out.shape
    x0, x1 = max(0, math.floor(lo[0])), min(w_img, math.ceil(hi[0]) + 1)
    y0, y1 = max(0, math.floor(lo[1])), min(h_img, math.ceil(hi[1]) + 1)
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


def _draw_body(out: np.ndarray, body: Body, room: Room, pose: CameraPose,
               cfg: CameraConfig) -> None:
    """Painter's algorithm over the body's primitives (see the module docstring)."""
    cam, rot = pose.position, pose.rotation
    cam_t = tuple(cam.tolist())
    light = np.array(room.light_direction)
    light_cam = light @ rot
    items: list[tuple[float, int, int]] = []   # (distance, kind, index), drawn far to near
    caps, boxes, ell = body.capsules, body.boxes, body.ellipsoids
    n = len(caps)
    if n:
        ends = np.array([k.a for k in caps] + [k.b for k in caps])  # a: rows < n, b: ≥ n

    # Ellipsoids (head, hair): one item, at the distance of the nearest centre.
    if ell:
        e_world = np.array([e.centre for e in ell])
        e_axes = np.array([quat_to_matrix(e.orientation) for e in ell])  # world ← own
        e_radii = np.array([e.radii for e in ell])
        e_cam_axes = rot.T @ e_axes                                        # optical ← own
        head = _Ellipsoids(
            (e_world - cam) @ rot,
            (e_cam_axes * e_radii[:, None, :] ** 2) @ e_cam_axes.transpose(0, 2, 1),
            e_cam_axes.transpose(0, 2, 1) / e_radii[:, :, None],
            np.array([grey(e.rgb) for e in ell]))
        # Which points lie inside which ellipsoid: the camera, then the capsule ends.
        probes = np.vstack((cam, ends)) if n else cam[None]
        inside = ((((probes[None] - e_world[:, None]) @ e_axes) / e_radii[:, None, :]) ** 2
                  ).sum(axis=-1) < 1.0                                    # (N, 1 + 2n)
        camera_inside = bool(inside[:, 0].any())
        head_dist = min(math.dist(cam_t, e.centre) for e in ell)
        items.append((head_dist, 0, 0))

    if n:
        radii = np.array([k.radius_a for k in caps] + [k.radius_b for k in caps])
        ends_cam = (ends - cam) @ rot
        front = ends_cam[:, 2] - radii > NEAR_M
        polys = _sphere_polygons(ends_cam, radii, front, cfg)
        outlines = np.concatenate((polys[:n], polys[n:]), axis=1)   # both ends' points
        both_front = (front[:n] & front[n:]).tolist()
        # One shade per capsule, from its normal facing the camera (the direction to the
        # camera less its component along the axis).
        axis = ends[n:] - ends[:n]
        to_cam = cam - 0.5 * (ends[:n] + ends[n:])
        normal = to_cam - ((to_cam * axis).sum(axis=1) / (axis * axis).sum(axis=1))[:, None] * axis
        # Seen along its axis, a capsule shows the end cap, which faces the camera.
        normal = np.where((normal * normal).sum(axis=1, keepdims=True) > 1e-12, normal, to_cam)
        cos_l = normal @ light / np.sqrt((normal * normal).sum(axis=1))
        cap_value = (np.array([grey(k.rgb) for k in caps]) * _shade(room, cos_l)).tolist()
        cap_dist = np.sqrt((to_cam * to_cam).sum(axis=1))
        if ell:
            # A capsule ending inside an ellipsoid (the neck in the head) sorts just
            # behind the head.
            attached = inside[:, 1:].any(axis=0)
            cap_dist = np.where(attached[:n] | attached[n:], head_dist + 1e-6, cap_dist)
        items += [(d, 1, i) for i, d in enumerate(cap_dist.tolist())]

    # Boxes: corners, and each face seen when the camera is beyond its plane.
    if boxes:
        b_centres = np.array([o.centre for o in boxes])
        b_half = 0.5 * np.array([o.size for o in boxes])
        b_axes = np.array([quat_to_matrix(o.orientation) for o in boxes])   # world ← own
        corners = (b_centres[:, None, :]
                   + (_BOX_SIGNS * b_half[:, None, :]) @ b_axes.transpose(0, 2, 1))
        corners_cam = (corners - cam) @ rot
        in_front = corners_cam[:, :, 2:] > NEAR_M
        box_front = in_front.all(axis=(1, 2)).tolist()
        faces = np.ascontiguousarray(
            _fixed(_pixels(np.where(in_front, corners_cam, 1.0), cfg))[:, _BOX_FACES])
        cam_own = ((cam - b_centres)[:, None, :] @ b_axes)[:, 0]
        # Faces +x, +y, +z, −x, −y, −z, as in _BOX_FACES.
        visible = np.concatenate((cam_own > b_half, cam_own < -b_half), axis=1).tolist()
        light_own = light @ b_axes
        face_value = (np.array([grey(o.rgb) for o in boxes])[:, None]
                      * _shade(room, np.concatenate((light_own, -light_own), axis=1))).tolist()
        items += [(math.dist(cam_t, o.centre), 2, i) for i, o in enumerate(boxes)]

    items.sort(reverse=True)
    for _, kind, i in items:
        if kind == 0:
            if camera_inside:
                continue  # inside the head: nothing of it is seen from within
            if (head.centres[:, 2] - np.sqrt(head.shapes[:, 2, 2]) > NEAR_M).all():
                _draw_head(out, head, light_cam, room, cfg)
            else:
                # Cut by the near plane: flat-shaded hulls, as if facing the camera.
                for j in range(len(ell)):
                    pts = ((_SPHERE_DIRS * e_radii[j]) @ e_axes[j].T + e_world[j] - cam) @ rot
                    _fill_clipped(out, pts, float(head.albedo[j] * _shade(room, -light_cam[2])),
                                  cfg)
        elif kind == 1:
            if both_front[i]:
                cv2.fillConvexPoly(out, cv2.convexHull(outlines[i]), cap_value[i],
                                   cv2.LINE_8, _SHIFT)
            else:
                pts = np.concatenate((ends_cam[i] + _SPHERE_DIRS * radii[i],
                                      ends_cam[i + n] + _SPHERE_DIRS * radii[i + n]))
                _fill_clipped(out, pts, cap_value[i], cfg)
        elif box_front[i]:
            for face in range(6):
                if visible[i][face]:
                    cv2.fillConvexPoly(out, faces[i, face], face_value[i][face], cv2.LINE_8,
                                       _SHIFT)
        else:
            _fill_clipped(out, corners_cam[i], sum(face_value[i]) / 6.0, cfg)


def render(scene: Scene, pose: CameraPose, config: CameraConfig = DEFAULT_CAMERA) -> np.ndarray:
    """Linear grey image (float32, height × width of `config`) of `scene` seen from a
    camera at `pose` (world; from `camera_pose`), which must lie inside the room."""
    out = np.zeros((config.height_px, config.width_px), np.float32)
    _draw_room(out, scene.room, pose, config)
    _draw_body(out, scene.body, scene.room, pose, config)
    return out
