"""The room's six textured surfaces, compiled (numba, `scene.kernels.jit`): what
``scene.render`` did with OpenCV, a near-plane cut polygon per surface filled as
``cv2.fillConvexPoly`` fills it and its texture mapped by the plane's homography. The
texture is sampled bilinearly with the border replicated, as ``cv2.warpPerspective(...,
INTER_LINEAR, BORDER_REPLICATE)`` samples it, in double precision (OpenCV 5 interpolates
without its older 1/32-texel table too: the two agree within 1e-6, tests/scene/test_render_kernels.py).
"""

from __future__ import annotations

import math

import numpy as np

from scene.kernels.jit import kernel
from scene.kernels.raster import NEAR_M, ONE, fill_convex


@kernel
def _clip_poly(src, n, axis, bound, keep_above, dst):
    """Sutherland–Hodgman: the part of the convex polygon src[:n] (rows = vertices in
    cyclic order) with coordinate `axis` ≥ `bound` (`keep_above`) or ≤ it, into dst;
    returns its vertex count."""
    m = 0
    prev = n - 1
    prev_in = (src[prev, axis] >= bound) == keep_above
    for i in range(n):
        p_in = (src[i, axis] >= bound) == keep_above
        if p_in != prev_in:
            t = (bound - src[prev, axis]) / (src[i, axis] - src[prev, axis])
            for c in range(src.shape[1]):
                dst[m, c] = src[prev, c] + t * (src[i, c] - src[prev, c])
            m += 1
        if p_in:
            dst[m] = src[i]
            m += 1
        prev, prev_in = i, p_in
    return m


@kernel
def _surface_outline(corners, rot, cam, f, cx, cy, w_img, h_img, uv):
    """The image of one room surface (4 world corners, cyclic) cut at the near plane and,
    where far-off vertices would make the fill slow, to around the image: pixels into
    uv; returns the vertex count (< 3: nothing to draw)."""
    cam_pts, cut = np.empty((4, 3)), np.empty((5, 3))
    for k in range(4):
        for j in range(3):
            cam_pts[k, j] = ((corners[k, 0] - cam[0]) * rot[0, j]
                             + (corners[k, 1] - cam[1]) * rot[1, j]
                             + (corners[k, 2] - cam[2]) * rot[2, j])
    n = _clip_poly(cam_pts, 4, 2, NEAR_M, True, cut)
    for k in range(n):
        uv[k, 0] = f * cut[k, 0] / cut[k, 2] + cx
        uv[k, 1] = f * cut[k, 1] / cut[k, 2] + cy
    if n < 3:
        return n
    lo_u, hi_u = uv[:n, 0].min(), uv[:n, 0].max()
    lo_v, hi_v = uv[:n, 1].min(), uv[:n, 1].max()
    if lo_u < -w_img or hi_u > 2 * w_img or lo_v < -h_img or hi_v > 2 * h_img:
        # Near-plane points project thousands of pixels out; the fill's time grows with
        # the polygon's size.
        tmp = np.empty((uv.shape[0], 2))
        n = _clip_poly(uv, n, 0, -1.0, True, tmp)
        if n >= 3:
            n = _clip_poly(tmp, n, 0, float(w_img), False, uv)
        if n >= 3:
            n = _clip_poly(uv, n, 1, -1.0, True, tmp)
        if n >= 3:
            n = _clip_poly(tmp, n, 1, float(h_img), False, uv)
    return n


@kernel
def _map_texture(out, mask, stamp, x0, x1, y0, y1, texture, th, tw, m):
    """Pixels of the window [y0, y1) × [x0, x1) of `out` whose `mask` is `stamp`, from
    the th × tw texture (row-major; th, tw ≥ 2) through the homography m (image pixel →
    texel, texel centres at integers): bilinear, the border replicated. Per row, over the
    run of the polygon's pixels, two passes, so that the first (the projective division)
    vectorises: where each pixel falls in the texture, then the texture's values there.
    Clamping the coordinate to [0, size − 1] before interpolating is the replicated
    border, and takes NaN (a ray along the plane) to 0."""
    last_x, last_y = np.float64(tw - 1), np.float64(th - 1)
    top_x, top_y, stride = np.int32(tw - 2), np.int32(th - 2), np.int32(tw)
    m00, m10, m20 = m[0, 0], m[1, 0], m[2, 0]
    width = x1 - x0
    index = np.empty(width, np.int32)
    frac_x, frac_y = np.empty(width, np.float32), np.empty(width, np.float32)
    for y in range(y0, y1):
        out_row, mask_row = out[y], mask[y]
        first, last = x0, x1 - 1   # the row's run of the polygon's pixels
        while first <= last and mask_row[first] != stamp:
            first += 1
        while last >= first and mask_row[last] != stamp:
            last -= 1
        row_x, row_y, row_w = m[0, 1] * y + m[0, 2], m[1, 1] * y + m[1, 2], m[2, 1] * y + m[2, 2]
        for k in range(last + 1 - first):
            x = first + k
            inv_w = 1.0 / (m20 * x + row_w)
            tx, ty = (m00 * x + row_x) * inv_w, (m10 * x + row_y) * inv_w
            # Not max()/min(): these comparisons also take NaN to 0.
            tx = tx if tx > 0.0 else 0.0  # noqa: FURB136
            tx = tx if tx < last_x else last_x  # noqa: FURB136
            ty = ty if ty > 0.0 else 0.0  # noqa: FURB136
            ty = ty if ty < last_y else last_y  # noqa: FURB136
            ix, iy = min(np.int32(tx), top_x), min(np.int32(ty), top_y)
            frac_x[k], frac_y[k] = tx - ix, ty - iy
            index[k] = iy * stride + ix
        for k in range(last + 1 - first):
            x = first + k
            i, fx = np.uint32(index[k]), frac_x[k]
            top = texture[i] + (texture[i + 1] - texture[i]) * fx
            bottom = texture[i + stride] + (texture[i + stride + 1] - texture[i + stride]) * fx
            value = top + (bottom - top) * frac_y[k]
            out_row[x] = value if mask_row[x] == stamp else out_row[x]


@kernel
def _inverse(a):
    """Inverse of a 3 × 3 matrix (adjugate over determinant)."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[j, i] = (a[(i + 1) % 3, (j + 1) % 3] * a[(i + 2) % 3, (j + 2) % 3]
                         - a[(i + 1) % 3, (j + 2) % 3] * a[(i + 2) % 3, (j + 1) % 3])
    det = a[0, 0] * out[0, 0] + a[0, 1] * out[1, 0] + a[0, 2] * out[2, 0]
    return out / det


@kernel
def draw_room(out, corners, textures, starts, shapes, bases, cam, rot, f, cx, cy):
    """Draw the six room surfaces into `out` (H × W float32): corners (6, 4, 3; world,
    cyclic), textures (all surfaces' radiance, flattened; surface s from starts[s], shape
    shapes[s] = (rows, columns)), bases (6, 3, 3; texel (s, t, 1) → world point), camera
    centre `cam` (world) and rotation `rot` (optical → world), pinhole f, cx, cy (px)."""
    h_img, w_img = out.shape
    mask = np.zeros((h_img, w_img), np.uint8)
    uv = np.empty((9, 2))
    # Texel → homogeneous image pixel: K · R_cw · (basis · (s, t, 1) − C). Written out:
    # numba's matrix product and inverse call LAPACK, slow for 3 × 3.
    k_rcw = np.empty((3, 3))
    for j in range(3):
        k_rcw[0, j] = f * rot[j, 0] + cx * rot[j, 2]
        k_rcw[1, j] = f * rot[j, 1] + cy * rot[j, 2]
        k_rcw[2, j] = rot[j, 2]
    k_c = np.empty(3)
    for i in range(3):
        k_c[i] = k_rcw[i, 0] * cam[0] + k_rcw[i, 1] * cam[1] + k_rcw[i, 2] * cam[2]
    hom = np.empty((3, 3))
    for s in range(6):
        n = _surface_outline(corners[s], rot, cam, f, cx, cy, w_img, h_img, uv)
        if n < 3:
            continue
        x0 = max(0, math.floor(uv[:n, 0].min()))
        x1 = min(w_img, math.ceil(uv[:n, 0].max()) + 1)
        y0 = max(0, math.floor(uv[:n, 1].min()))
        y1 = min(h_img, math.ceil(uv[:n, 1].max()) + 1)
        if x0 >= x1 or y0 >= y1:
            continue
        vx, vy = np.empty(n, np.int64), np.empty(n, np.int64)
        for i in range(n):
            vx[i] = np.int64(np.rint((uv[i, 0] - x0) * ONE))
            vy[i] = np.int64(np.rint((uv[i, 1] - y0) * ONE))
        fill_convex(mask, x0, y0, x1 - x0, y1 - y0, vx, vy, n, np.uint8(s + 1))
        for i in range(3):
            for j in range(3):
                hom[i, j] = (k_rcw[i, 0] * bases[s, 0, j] + k_rcw[i, 1] * bases[s, 1, j]
                             + k_rcw[i, 2] * bases[s, 2, j])
            hom[i, 2] -= k_c[i]
        th, tw = shapes[s, 0], shapes[s, 1]
        _map_texture(out, mask, s + 1, x0, x1, y0, y1, textures[starts[s]:starts[s] + th * tw],
                     th, tw, _inverse(hom))
