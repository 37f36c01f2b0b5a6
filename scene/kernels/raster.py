"""Convex polygons filled as OpenCV fills them, compiled (numba, `scene.kernels.jit`).

``fill_convex`` fills exactly the pixels ``cv2.fillConvexPoly(img, points, value,
cv2.LINE_8, shift=SHIFT)`` fills (tests/scene/test_render_kernels.py): the outline by OpenCV's
fixed-point line walk (16 fractional bits, `_line`, clipped by `_clip_line` as
``cv2.clipLine`` clips), then each row between the left and right edges. Integer division
rounds toward zero there, as in C (`_div`). ``convex_hull`` gives a hull that fills as
``cv2.convexHull``'s does.
"""

from __future__ import annotations

import numpy as np

from scene.kernels.jit import kernel

NEAR_M = 0.01            # near clipping plane, optical z (m): about the lens-to-nose distance
SHIFT = 4                # fractional bits of polygon vertices (1/16 px)
ONE = 1 << SHIFT
_XY_SHIFT = 16           # OpenCV's internal fixed point for lines and edges
_XY_ONE = 1 << _XY_SHIFT
_HALF = _XY_ONE >> 1


# ---- polygons, as OpenCV fills them ----------------------------------------------------------

@kernel
def _div(a, b):
    """a / b for integers, rounded toward zero (C's division)."""
    q = abs(a) // abs(b)
    return q if (a < 0) == (b < 0) else -q


@kernel
def _x_code(x, right):
    return (1 if x < 0 else 0) + (2 if x > right else 0)


@kernel
def _clip_line(width, height, x1, y1, x2, y2):
    """OpenCV's clipLine: the segment cut to [0, width) × [0, height); (inside, ends)."""
    right, bottom = width - 1, height - 1
    c1 = _x_code(x1, right) + (4 if y1 < 0 else 0) + (8 if y1 > bottom else 0)
    c2 = _x_code(x2, right) + (4 if y2 < 0 else 0) + (8 if y2 > bottom else 0)
    if (c1 & c2) == 0 and (c1 | c2) != 0:
        if c1 & 12:
            a = 0 if c1 < 8 else bottom
            x1 += np.int64(float(a - y1) * (x2 - x1) / (y2 - y1))
            y1 = a
            c1 = _x_code(x1, right)
        if c2 & 12:
            a = 0 if c2 < 8 else bottom
            x2 += np.int64(float(a - y2) * (x2 - x1) / (y2 - y1))
            y2 = a
            c2 = _x_code(x2, right)
        if (c1 & c2) == 0 and (c1 | c2) != 0:
            if c1:
                a = 0 if c1 == 1 else right
                y1 += np.int64(float(a - x1) * (y2 - y1) / (x2 - x1))
                x1 = a
                c1 = 0
            if c2:
                a = 0 if c2 == 1 else right
                y2 += np.int64(float(a - x2) * (y2 - y1) / (x2 - x1))
                x2 = a
                c2 = 0
    return (c1 | c2) == 0, x1, y1, x2, y2


@kernel
def _put(img, ox, oy, w, h, x, y, value):
    if 0 <= x < w and 0 <= y < h:
        img[oy + y, ox + x] = value


@kernel
def _line(img, ox, oy, w, h, x1, y1, x2, y2, value):
    """OpenCV's 8-connected line between 16-bit fixed-point ends, into the w × h window
    of `img` at (ox, oy)."""
    inside, x1, y1, x2, y2 = _clip_line(np.int64(w) << _XY_SHIFT, np.int64(h) << _XY_SHIFT,
                                        x1, y1, x2, y2)
    if not inside:
        return
    dx, dy = x2 - x1, y2 - y1
    steep = abs(dx) <= abs(dy)
    step = np.int64(0)
    if not steep:
        if dx < 0:
            dy, x1, x2, y1, y2 = -dy, x2, x1, y2, y1
        step = _div(dy * _XY_ONE, abs(x2 - x1) | 1)
        count = (x2 - x1) >> _XY_SHIFT
    else:
        if dy < 0:
            dx, x1, x2, y1, y2 = -dx, x2, x1, y2, y1
        step = _div(dx * _XY_ONE, abs(y2 - y1) | 1)
        count = (y2 - y1) >> _XY_SHIFT
    x1 += _HALF
    y1 += _HALF
    _put(img, ox, oy, w, h, (x2 + _HALF) >> _XY_SHIFT, (y2 + _HALF) >> _XY_SHIFT, value)
    if not steep:
        x = x1 >> _XY_SHIFT
        for _ in range(count + 1):
            _put(img, ox, oy, w, h, x, y1 >> _XY_SHIFT, value)
            x += 1
            y1 += step
    else:
        y = y1 >> _XY_SHIFT
        for _ in range(count + 1):
            _put(img, ox, oy, w, h, x1 >> _XY_SHIFT, y, value)
            x1 += step
            y += 1


@kernel
def _next_edge(vx, vy, n, idx0, di, y, edges):
    """The polygon edge from vertex idx0 onward (step di) that ends below row y:
    (edges left, end vertex, x at its start, x step per row, end row), x in 16-bit fixed
    point; edges < 0 when none is left."""
    up = _XY_SHIFT - SHIFT
    idx = idx0 + di
    if idx >= n:
        idx -= n
    while True:
        more = edges > 0
        edges -= 1
        if not more:
            return edges, idx0, np.int64(0), np.int64(0), y
        ty = (vy[idx] + (ONE >> 1)) >> SHIFT
        if ty > y:
            xs, xe = vx[idx0] << up, vx[idx] << up
            return edges, idx, xs, _div((xe - xs) * 2 + (ty - y), 2 * (ty - y)), ty
        idx0 = idx
        idx += di
        if idx >= n:
            idx -= n


@kernel
def fill_convex(img, ox, oy, w, h, vx, vy, n, value):
    """Fill the convex polygon of the n fixed-point vertices (vx, vy; SHIFT bits, int64)
    with `value` in the w × h window of `img` at (ox, oy), as cv2.fillConvexPoly does."""
    up = _XY_SHIFT - SHIFT
    px, py = vx[n - 1] << up, vy[n - 1] << up
    xmin = xmax = vx[0]
    ymin = ymax = vy[0]
    imin = 0
    for i in range(n):
        if vy[i] < ymin:
            ymin, imin = vy[i], i
        ymax, xmax, xmin = max(ymax, vy[i]), max(xmax, vx[i]), min(xmin, vx[i])
        _line(img, ox, oy, w, h, px, py, vx[i] << up, vy[i] << up, value)
        px, py = vx[i] << up, vy[i] << up
    half = ONE >> 1
    xmin, xmax = (xmin + half) >> SHIFT, (xmax + half) >> SHIFT
    ymin, ymax = (ymin + half) >> SHIFT, (ymax + half) >> SHIFT
    if n < 3 or xmax < 0 or ymax < 0 or xmin >= w or ymin >= h:
        return
    ymax = min(ymax, h - 1)
    y = ymin
    idx_a = idx_b = imin
    x_a = x_b = np.int64(-_XY_ONE)
    dx_a = dx_b = np.int64(0)
    ye_a = ye_b = y
    edges = n
    while True:
        if y >= ye_a:
            edges, idx_a, x_a, dx_a, ye_a = _next_edge(vx, vy, n, idx_a, 1, y, edges)
        if y >= ye_b:
            edges, idx_b, x_b, dx_b, ye_b = _next_edge(vx, vy, n, idx_b, n - 1, y, edges)
        if edges < 0:
            return
        if y >= 0:
            x1 = (min(x_a, x_b) + _HALF) >> _XY_SHIFT
            x2 = (max(x_a, x_b) + _HALF) >> _XY_SHIFT
            if x2 >= 0 and x1 < w:
                img[oy + y, ox + max(x1, 0):ox + min(x2, w - 1) + 1] = value
        x_a += dx_a
        x_b += dx_b
        y += 1
        if y > ymax:
            return


@kernel
def _cross(ox, oy, ax, ay, bx, by):
    return (ax - ox) * (by - oy) - (ay - oy) * (bx - ox)


@kernel
def convex_hull(px, py, n, hx, hy):
    """Convex hull (Andrew's monotone chain, collinear points dropped) of the n integer
    points (px, py) into (hx, hy), which need room for 2n; returns its vertex count.
    Coordinates must lie within ±2³⁰."""
    order = np.argsort((px[:n] + (1 << 30)) * (np.int64(1) << 31) + (py[:n] + (1 << 30)))
    m, floor = 0, 2
    for k in range(2 * n - 1):   # lower chain left to right, then upper right to left
        i = order[k] if k < n else order[2 * n - 2 - k]
        if k == n:
            floor = m + 1
        while m >= floor and _cross(hx[m - 2], hy[m - 2], hx[m - 1], hy[m - 1],
                                    px[i], py[i]) <= 0:
            m -= 1
        hx[m], hy[m] = px[i], py[i]
        m += 1
    return max(m - 1, 1)


@kernel
def fill_points(img, px, py, n, value):
    """Fill the convex hull of n fixed-point points over the whole of `img`."""
    hx, hy = np.empty(2 * n, np.int64), np.empty(2 * n, np.int64)
    m = convex_hull(px, py, n, hx, hy)
    h, w = img.shape
    fill_convex(img, 0, 0, w, h, hx, hy, m, value)


@kernel
def fixed_point(x, y, z, f, cx, cy):
    """Fixed-point pixel (SHIFT bits) of an optical-frame point in front of the camera."""
    s = f / z
    return np.int64(np.rint((x * s + cx) * ONE)), np.int64(np.rint((y * s + cy) * ONE))


@kernel
def fill_clipped(img, points, value, f, cx, cy):
    """Fill the image of the convex hull of `points` (P × 3, optical frame) cut at the near
    plane: the points in front, plus where the segments from them to the points behind
    cross the plane (those lie inside the hull, since it is convex)."""
    front = points[:, 2] > NEAR_M
    n_front = front.sum()
    if n_front == 0:
        return
    n_behind = len(points) - n_front
    count = n_front * (1 + n_behind)
    px, py = np.empty(count, np.int64), np.empty(count, np.int64)
    k = 0
    for i in range(len(points)):
        if front[i]:
            px[k], py[k] = fixed_point(points[i, 0], points[i, 1], points[i, 2], f, cx, cy)
            k += 1
    for i in range(len(points)):
        if not front[i]:
            continue
        a = points[i]
        for j in range(len(points)):
            if front[j]:
                continue
            b = points[j]
            t = (NEAR_M - a[2]) / (b[2] - a[2])
            px[k], py[k] = fixed_point(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]),
                                  a[2] + t * (b[2] - a[2]), f, cx, cy)
            k += 1
    fill_points(img, px, py, count, value)
