"""The articulated body, compiled (numba, `scene.kernels.jit`): the painter's
algorithm over capsules, boxes and the ray-cast ellipsoids of the head that
``scene.render`` describes, one call per frame (`draw_body`).
"""

from __future__ import annotations

import math

import numpy as np

from scene.kernels.jit import kernel
from scene.kernels.raster import (
    NEAR_M,
    ONE,
    fill_clipped,
    fill_convex,
    fill_points,
    fixed_point,
)

_ELLIPSE_POINTS = 16     # polygon vertices per projected sphere: < 0.4 px error at 20 px radius
_CIRCLE = np.linspace(0.0, 2.0 * math.pi, _ELLIPSE_POINTS, endpoint=False)
_COS, _SIN = np.cos(_CIRCLE), np.sin(_CIRCLE)
# Directions sampling a sphere, for the rare primitive cut by the near plane.
_golden = math.pi * (3.0 - math.sqrt(5.0))
SPHERE_DIRS = np.array([(math.sqrt(1 - z * z) * math.cos(_golden * i),
                         math.sqrt(1 - z * z) * math.sin(_golden * i), z)
                        for i, z in enumerate(np.linspace(-1 + 1 / 48, 1 - 1 / 48, 48))])
# Box corners (x outermost) and the four corners of each face in cyclic order, for faces
# +x, +y, +z, −x, −y, −z.
_BOX_SIGNS = np.array([(sx, sy, sz) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                      float)
_BOX_FACES = np.array([(4, 5, 7, 6), (2, 3, 7, 6), (1, 3, 7, 5), (0, 1, 3, 2), (0, 1, 5, 4),
                       (0, 2, 6, 4)])
LUMA = (0.2126, 0.7152, 0.0722)  # Rec. 709 weights, linear RGB → grey


@kernel
def _rotations(rows, first):
    """Rotation matrices (k, 3, 3) of the unit quaternions (w, x, y, z) in columns
    first..first+3 of `rows` (k × ...), as scene.rotation.quat_to_matrix has them."""
    out = np.empty((len(rows), 3, 3))
    for k in range(len(rows)):
        w, x, y, z = rows[k, first], rows[k, first + 1], rows[k, first + 2], rows[k, first + 3]
        out[k, 0, 0], out[k, 0, 1], out[k, 0, 2] = (1 - 2 * (y * y + z * z), 2 * (x * y - w * z),
                                                    2 * (x * z + w * y))
        out[k, 1, 0], out[k, 1, 1], out[k, 1, 2] = (2 * (x * y + w * z), 1 - 2 * (x * x + z * z),
                                                    2 * (y * z - w * x))
        out[k, 2, 0], out[k, 2, 1], out[k, 2, 2] = (2 * (x * z - w * y), 2 * (y * z + w * x),
                                                    1 - 2 * (x * x + y * y))
    return out


@kernel
def _grey(rgb):
    return LUMA[0] * rgb[0] + LUMA[1] * rgb[1] + LUMA[2] * rgb[2]


@kernel
def _shade(light, cos_light):
    """Radiance per unit reflectance at cos(angle to the light); light = (gain, ambient)."""
    return light[0] * (light[1] + (1.0 - light[1]) * max(cos_light, 0.0))


@kernel
def _to_optical(p, cam, rot, out):
    """World point p (3,) into the optical frame, in out (3,)."""
    for j in range(3):
        out[j] = ((p[0] - cam[0]) * rot[0, j] + (p[1] - cam[1]) * rot[1, j]
                  + (p[2] - cam[2]) * rot[2, j])


@kernel
def _inside(p, centre, axes, radii):
    """Whether the world point p lies inside the ellipsoid."""
    s = 0.0
    for j in range(3):
        own = ((p[0] - centre[0]) * axes[0, j] + (p[1] - centre[1]) * axes[1, j]
               + (p[2] - centre[2]) * axes[2, j]) / radii[j]
        s += own * own
    return s < 1.0


@kernel
def _distance(a, b):
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


@kernel
def _sphere_outline(c, r, f, cx, cy, px, py, first):
    """The exact perspective image of the sphere (centre c, optical frame, radius r; wholly
    beyond the near plane) as _ELLIPSE_POINTS fixed-point vertices from px[first], py[first].

    The silhouette cone meets the image plane in the ellipse with centre f·z·(x, y)/w and
    shape E = (f·r/w)²·(w·I + p pᵀ), p = (x, y), w = z² − r² (from the dual conic
    K (r²I − c cᵀ) Kᵀ); its boundary is centre + L (cos, sin), L Lᵀ = E (Cholesky)."""
    x, y, z = c[0], c[1], c[2]
    w = z * z - r * r
    s = (f * ONE) * r / w
    wx = w + x * x
    l11 = s * math.sqrt(wx)
    l21 = s * x * y / math.sqrt(wx)
    l22 = s * math.sqrt(w * (wx + y * y) / wx)
    k = (f * ONE) * z / w
    u0, v0 = k * x + cx * ONE, k * y + cy * ONE
    for j in range(_ELLIPSE_POINTS):
        px[first + j] = np.int64(np.rint(u0 + l11 * _COS[j]))
        py[first + j] = np.int64(np.rint(v0 + l21 * _COS[j] + l22 * _SIN[j]))


@kernel
def _ellipsoids(ells, ell_axes, cam, rot, light_cam):
    """The ellipsoids (N × 13, see draw_body) as the ray caster needs them, optical frame:
    centres (N, 3), shape matrices S (N, 3, 3; the solid is (x − c)ᵀ S⁻¹ (x − c) ≤ 1), M
    (N, 3, 3) = diag(1/radii)·Rᵀ (offsets from the centre into unit-sphere coordinates),
    and M · light (N, 3)."""
    count = len(ells)
    centres, shapes = np.empty((count, 3)), np.empty((count, 3, 3))
    unit, unit_light = np.empty((count, 3, 3)), np.empty((count, 3))
    for e in range(count):
        axes = ell_axes[e]
        radii = ells[e, 3:6]
        _to_optical(ells[e, :3], cam, rot, centres[e])
        own = np.empty((3, 3))   # optical ← own
        for i in range(3):
            for j in range(3):
                own[i, j] = rot[0, i] * axes[0, j] + rot[1, i] * axes[1, j] + rot[2, i] * axes[2, j]
        for i in range(3):
            for j in range(3):
                shapes[e, i, j] = (own[i, 0] * radii[0] ** 2 * own[j, 0]
                                   + own[i, 1] * radii[1] ** 2 * own[j, 1]
                                   + own[i, 2] * radii[2] ** 2 * own[j, 2])
                unit[e, i, j] = own[j, i] / radii[i]
        for i in range(3):
            unit_light[e, i] = (unit[e, i, 0] * light_cam[0] + unit[e, i, 1] * light_cam[1]
                                + unit[e, i, 2] * light_cam[2])
    return centres, shapes, unit, unit_light


@kernel
def _head_box(centres, shapes, f, cx, cy, w_img, h_img):
    """Pixel bounding box (x0, x1, y0, y1) of the images of the ellipsoids, from the dual
    conics K (S − c cᵀ) Kᵀ: image ellipse centre mu and half-extents √E00, √E11."""
    lo_u = lo_v = math.inf
    hi_u = hi_v = -math.inf
    for e in range(len(centres)):
        x, y, z = centres[e, 0], centres[e, 1], centres[e, 2]
        s = shapes[e]
        w = z * z - s[2, 2]
        mu_x, mu_y = (z * x - s[0, 2]) / w, (z * y - s[1, 2]) / w
        half_x = math.sqrt(max((s[0, 0] - x * x) / w + mu_x * mu_x, 0.0))
        half_y = math.sqrt(max((s[1, 1] - y * y) / w + mu_y * mu_y, 0.0))
        lo_u, hi_u = min(lo_u, (mu_x - half_x) * f + cx), max(hi_u, (mu_x + half_x) * f + cx)
        lo_v, hi_v = min(lo_v, (mu_y - half_y) * f + cy), max(hi_v, (mu_y + half_y) * f + cy)
    return (max(0, math.floor(lo_u)), min(w_img, math.ceil(hi_u) + 1),
            max(0, math.floor(lo_v)), min(h_img, math.ceil(hi_v) + 1))


@kernel
def _draw_head(out, centres, shapes, unit, unit_light, albedo, light, f, cx, cy):
    """Ray-cast a group of ellipsoids wholly beyond the near plane, the camera outside
    each: the nearest surface wins per pixel, Lambert-shaded by its true normal. In
    unit-sphere coordinates the camera is at o = −M c and the pixel's ray (x, y, 1) runs
    along d = M (x, y, 1) (so the hit parameter t is the depth): |o + t d|² = 1."""
    h_img, w_img = out.shape
    x0, x1, y0, y1 = _head_box(centres, shapes, f, cx, cy, w_img, h_img)
    count = len(centres)
    o, oo = np.empty((count, 3)), np.empty(count)
    for e in range(count):
        for i in range(3):
            o[e, i] = -(unit[e, i, 0] * centres[e, 0] + unit[e, i, 1] * centres[e, 1]
                        + unit[e, i, 2] * centres[e, 2])
        oo[e] = o[e, 0] * o[e, 0] + o[e, 1] * o[e, 1] + o[e, 2] * o[e, 2] - 1.0
    d, p = np.empty(3), np.empty(3)
    for v in range(y0, y1):
        ry = (v - cy) / f
        for u in range(x0, x1):
            rx = (u - cx) / f
            best, best_depth = 0.0, math.inf
            for e in range(count):
                m = unit[e]
                for i in range(3):
                    d[i] = m[i, 0] * rx + m[i, 1] * ry + m[i, 2]
                a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                b = o[e, 0] * d[0] + o[e, 1] * d[1] + o[e, 2] * d[2]
                disc = b * b - a * oo[e]
                if not disc > 0.0 or not (-b - math.sqrt(disc)) / a < best_depth:
                    continue
                best_depth = (-b - math.sqrt(disc)) / a
                for i in range(3):
                    p[i] = o[e, i] + best_depth * d[i]
                # World normal ∝ Mᵀ p; Lambert with the light, both in the optical frame.
                n_sq = 0.0
                for j in range(3):
                    n_j = m[0, j] * p[0] + m[1, j] * p[1] + m[2, j] * p[2]
                    n_sq += n_j * n_j
                cos_l = (unit_light[e, 0] * p[0] + unit_light[e, 1] * p[1]
                         + unit_light[e, 2] * p[2]) / math.sqrt(n_sq)
                best = albedo[e] * _shade(light, cos_l)
            if best_depth < math.inf:
                out[v, u] = best


@kernel
def _capsule_value(a, b, albedo, cam, light_dir, light):
    """A capsule's radiance: one shade, from its normal facing the camera (the direction
    to the camera less its component along the axis), and its distance from the camera
    (to its midpoint)."""
    t0, t1, t2 = (cam[0] - 0.5 * (a[0] + b[0]), cam[1] - 0.5 * (a[1] + b[1]),
                  cam[2] - 0.5 * (a[2] + b[2]))
    a0, a1, a2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    along = (t0 * a0 + t1 * a1 + t2 * a2) / (a0 * a0 + a1 * a1 + a2 * a2)
    n0, n1, n2 = t0 - along * a0, t1 - along * a1, t2 - along * a2
    normal_sq = n0 * n0 + n1 * n1 + n2 * n2
    to_cam_sq = t0 * t0 + t1 * t1 + t2 * t2
    if not normal_sq > 1e-12:   # seen along its axis (or of zero length): the end cap
        n0, n1, n2, normal_sq = t0, t1, t2, to_cam_sq
    cos_l = (n0 * light_dir[0] + n1 * light_dir[1] + n2 * light_dir[2]) / math.sqrt(normal_sq)
    return albedo * _shade(light, cos_l), math.sqrt(to_cam_sq)


@kernel
def _draw_capsule(out, cap, cam, rot, value, f, cx, cy):
    """One capsule (a row of draw_body's caps): the convex hull of its end spheres'
    images, or of sampled sphere points where the near plane cuts it."""
    a, b = np.empty(3), np.empty(3)
    _to_optical(cap[0:3], cam, rot, a)
    _to_optical(cap[3:6], cam, rot, b)
    ra, rb = cap[6], cap[7]
    if a[2] - ra > NEAR_M and b[2] - rb > NEAR_M:
        px, py = np.empty(2 * _ELLIPSE_POINTS, np.int64), np.empty(2 * _ELLIPSE_POINTS, np.int64)
        _sphere_outline(a, ra, f, cx, cy, px, py, 0)
        _sphere_outline(b, rb, f, cx, cy, px, py, _ELLIPSE_POINTS)
        fill_points(out, px, py, 2 * _ELLIPSE_POINTS, value)
    else:
        n = len(SPHERE_DIRS)
        pts = np.empty((2 * n, 3))
        for k in range(n):
            for j in range(3):
                pts[k, j] = a[j] + SPHERE_DIRS[k, j] * ra
                pts[n + k, j] = b[j] + SPHERE_DIRS[k, j] * rb
        fill_clipped(out, pts, value, f, cx, cy)


@kernel
def _draw_box(out, box, axes, cam, rot, light_dir, light, f, cx, cy):
    """One box (a row of draw_body's boxes): each face seen from the camera (the camera
    beyond its plane) with its own Lambert shade, or, where the near plane cuts the box,
    the hull of its corners in the mean shade."""
    half = 0.5 * box[3:6]
    grey = _grey(box[10:13])
    corners = np.empty((8, 3))
    world = np.empty(3)
    front = True
    for k in range(8):
        for i in range(3):
            world[i] = box[i] + ((_BOX_SIGNS[k, 0] * half[0]) * axes[i, 0]
                                 + (_BOX_SIGNS[k, 1] * half[1]) * axes[i, 1]
                                 + (_BOX_SIGNS[k, 2] * half[2]) * axes[i, 2])
        _to_optical(world, cam, rot, corners[k])
        front = front and corners[k, 2] > NEAR_M
    values = np.empty(6)
    for j in range(3):   # faces +x, +y, +z, −x, −y, −z
        light_own = (light_dir[0] * axes[0, j] + light_dir[1] * axes[1, j]
                     + light_dir[2] * axes[2, j])
        values[j] = grey * _shade(light, light_own)
        values[j + 3] = grey * _shade(light, -light_own)
    if not front:
        mean = 0.0
        for j in range(6):
            mean += values[j]
        fill_clipped(out, corners, mean / 6.0, f, cx, cy)
        return
    cam_own = np.empty(6)   # the camera in the box's frame, and negated: face j seen if > half
    for j in range(3):
        cam_own[j] = ((cam[0] - box[0]) * axes[0, j] + (cam[1] - box[1]) * axes[1, j]
                      + (cam[2] - box[2]) * axes[2, j])
        cam_own[j + 3] = -cam_own[j]
    vx, vy = np.empty(4, np.int64), np.empty(4, np.int64)
    h, w = out.shape
    for face in range(6):
        if cam_own[face] > half[face % 3]:
            for k in range(4):
                c = corners[_BOX_FACES[face, k]]
                vx[k], vy[k] = fixed_point(c[0], c[1], c[2], f, cx, cy)
            fill_convex(out, 0, 0, w, h, vx, vy, 4, values[face])


@kernel
def _draw_heads(out, ells, ell_axes, cam, rot, light_dir, light, f, cx, cy):
    """The ellipsoids (head, hair, face) as one item: ray-cast, or, where the near plane
    cuts one, each as a flat-shaded hull, as if facing the camera."""
    light_cam = np.empty(3)
    for j in range(3):
        light_cam[j] = (light_dir[0] * rot[0, j] + light_dir[1] * rot[1, j]
                        + light_dir[2] * rot[2, j])
    centres, shapes, unit, unit_light = _ellipsoids(ells, ell_axes, cam, rot, light_cam)
    albedo = np.empty(len(ells))
    cut = False
    for e in range(len(ells)):
        albedo[e] = _grey(ells[e, 10:13])
        cut = cut or not centres[e, 2] - math.sqrt(shapes[e, 2, 2]) > NEAR_M
    if not cut:
        _draw_head(out, centres, shapes, unit, unit_light, albedo, light, f, cx, cy)
        return
    pts, world = np.empty((len(SPHERE_DIRS), 3)), np.empty(3)
    for e in range(len(ells)):
        axes = ell_axes[e]
        for k in range(len(SPHERE_DIRS)):
            for i in range(3):
                world[i] = ((SPHERE_DIRS[k, 0] * ells[e, 3]) * axes[i, 0]
                            + (SPHERE_DIRS[k, 1] * ells[e, 4]) * axes[i, 1]
                            + (SPHERE_DIRS[k, 2] * ells[e, 5]) * axes[i, 2]) + ells[e, i]
            _to_optical(world, cam, rot, pts[k])
        fill_clipped(out, pts, albedo[e] * _shade(light, -light_cam[2]), f, cx, cy)


@kernel
def _before(d1, k1, i1, d2, k2, i2):
    """Whether item 1 is drawn before item 2: farther first (ties by kind, then index)."""
    if d1 != d2:
        return d1 > d2
    return k1 > k2 if k1 != k2 else i1 > i2


@kernel
def draw_body(out, caps, ells, boxes, light_dir, light, cam, rot, f, cx, cy):
    """Draw the body into `out` (H × W float32) by the painter's algorithm, far to near
    by the distance from the camera to each item's centre (scene.render). World
    frame, m: caps (n × 11: end a, end b, radius at a, at b, RGB), ells (N × 13: centre,
    semi-axes, orientation (w, x, y, z), RGB), boxes (M × 13: centre, edge lengths,
    orientation, RGB); light_dir (3,) toward the light; light = (gain, ambient); camera
    centre `cam`, rotation `rot` (optical → world), pinhole f, cx, cy (px)."""
    n_caps, n_ells, n_boxes = len(caps), len(ells), len(boxes)
    count = (1 if n_ells else 0) + n_caps + n_boxes
    dist, kind, index = np.empty(count), np.empty(count, np.int64), np.empty(count, np.int64)
    ell_axes, box_axes = _rotations(ells, 6), _rotations(boxes, 6)
    head_dist, camera_inside = math.inf, False
    for e in range(n_ells):
        d = _distance(cam, ells[e, :3])
        head_dist = min(head_dist, d)
        # The exact test only where the camera may be inside: within the largest
        # semi-axis (and a margin for rounding) of the centre.
        if d < 1.001 * ells[e, 3:6].max() and _inside(cam, ells[e, :3], ell_axes[e],
                                                       ells[e, 3:6]):
            camera_inside = True
    k = 0
    if n_ells:
        dist[k], kind[k], index[k] = head_dist, 0, 0
        k += 1
    values = np.empty(n_caps)
    for c in range(n_caps):
        values[c], dist[k] = _capsule_value(caps[c, 0:3], caps[c, 3:6], _grey(caps[c, 8:11]),
                                            cam, light_dir, light)
        for e in range(n_ells):
            if (_inside(caps[c, 0:3], ells[e, :3], ell_axes[e], ells[e, 3:6])
                    or _inside(caps[c, 3:6], ells[e, :3], ell_axes[e], ells[e, 3:6])):
                dist[k] = head_dist + 1e-6   # the neck, ending in the head: just behind it
        kind[k], index[k] = 1, c
        k += 1
    for b in range(n_boxes):
        dist[k], kind[k], index[k] = _distance(cam, boxes[b, :3]), 2, b
        k += 1
    order = np.arange(count)
    for i in range(1, count):   # insertion sort: a couple of dozen items
        j = i
        while j > 0 and _before(dist[order[i]], kind[order[i]], index[order[i]],
                                dist[order[j - 1]], kind[order[j - 1]], index[order[j - 1]]):
            j -= 1
        item = order[i]
        order[j + 1:i + 1] = order[j:i]
        order[j] = item
    for item in order:
        if kind[item] == 0:
            if not camera_inside:   # inside the head, nothing of it is seen
                _draw_heads(out, ells, ell_axes, cam, rot, light_dir, light, f, cx, cy)
        elif kind[item] == 1:
            _draw_capsule(out, caps[index[item]], cam, rot, values[index[item]], f, cx, cy)
        else:
            _draw_box(out, boxes[index[item]], box_axes[index[item]], cam, rot, light_dir, light,
                      f, cx, cy)
