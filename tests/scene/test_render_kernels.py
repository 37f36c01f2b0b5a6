"""The compiled kernels against OpenCV, the independent reference: polygon fills pixel for
pixel, texture mapping and lens blur within float rounding; and the kernel cache that a
later process loads instead of compiling."""

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from scene.kernels import jit, raster, room, sensor
from scene.kernels.raster import ONE, SHIFT


def _random_polygon(rng: np.random.Generator, trial: int) -> np.ndarray:
    """Fixed-point points of all sizes, from sub-pixel to far beyond the image."""
    scale = (0.5, 3.0, 30.0, 300.0, 5000.0)[trial % 5]
    centre = rng.uniform(-30.0, 190.0, 2)
    count = int(rng.integers(1, 40))
    return np.rint((centre + rng.normal(0.0, scale, (count, 2))) * ONE).astype(np.int32)


def test_fill_convex_matches_opencv_pixel_for_pixel_on_random_polygons():
    rng = np.random.default_rng(15)
    for trial in range(3000):
        h, w = (160, 160) if trial % 3 else tuple(int(v) for v in rng.integers(1, 70, 2))
        hull = cv2.convexHull(_random_polygon(rng, trial).reshape(-1, 1, 2)).reshape(-1, 2)
        expected = np.zeros((h, w), np.float32)
        cv2.fillConvexPoly(expected, hull, 0.625, cv2.LINE_8, SHIFT)
        # Into a window of a larger image: nothing may spill outside it.
        canvas = np.zeros((h + 6, w + 9), np.float32)
        raster.fill_convex(canvas, 4, 2, w, h, hull[:, 0].astype(np.int64),
                           hull[:, 1].astype(np.int64), len(hull), np.float32(0.625))
        np.testing.assert_array_equal(canvas[2:2 + h, 4:4 + w], expected, err_msg=str(trial))
        assert canvas.sum() == expected.sum()


def test_convex_hull_fills_as_opencvs_hull_does():
    rng = np.random.default_rng(16)
    for trial in range(2000):
        points = _random_polygon(rng, trial)
        expected = np.zeros((160, 160), np.float32)
        cv2.fillConvexPoly(expected, cv2.convexHull(points.reshape(-1, 1, 2)), 1.0,
                           cv2.LINE_8, SHIFT)
        n = len(points)
        hx, hy = np.empty(2 * n, np.int64), np.empty(2 * n, np.int64)
        m = raster.convex_hull(points[:, 0].astype(np.int64), points[:, 1].astype(np.int64), n,
                               hx, hy)
        mine = np.zeros((160, 160), np.float32)
        raster.fill_convex(mine, 0, 0, 160, 160, hx, hy, m, np.float32(1.0))
        np.testing.assert_array_equal(mine, expected, err_msg=str(trial))


@pytest.mark.skipif(int(cv2.__version__.split(".")[0]) < 5,
                    reason="OpenCV 4 rounds texture coordinates to 1/32 texel")
def test_texture_mapping_matches_warp_perspective_within_float_rounding():
    # OpenCV 5 interpolates bilinearly without a coordinate table; the kernel does the
    # same in double precision with float32 weights: they agree to about 1e-7 of a texture
    # in 0..1 (float32 has 6e-8 steps). Homographies from plane-like views: magnified,
    # minified, sheared, and reaching beyond the texture (the replicated border).
    rng = np.random.default_rng(17)
    worst = 0.0
    for _ in range(200):
        th, tw = (int(v) for v in rng.integers(2, 300, 2))
        texture = rng.random((th, tw), np.float32)
        m = np.array([[rng.uniform(0.2, 3.0), rng.uniform(-0.5, 0.5), rng.uniform(-20, 20)],
                      [rng.uniform(-0.5, 0.5), rng.uniform(0.2, 3.0), rng.uniform(-20, 20)],
                      [rng.uniform(-2e-3, 2e-3), rng.uniform(-2e-3, 2e-3), 1.0]])
        expected = cv2.warpPerspective(texture, m, (160, 120),
                                       flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                       borderMode=cv2.BORDER_REPLICATE)
        out = np.zeros((120, 160), np.float32)
        room._map_texture(out, np.ones((120, 160), np.uint8), 1, 0, 160, 0, 120,
                          texture.ravel(), th, tw, m)
        worst = max(worst, float(np.abs(out - expected).max()))
    assert worst < 1e-6


@pytest.mark.parametrize("sigma", [0.3, 0.5, 0.75, 0.8, 1.7])
def test_lens_blur_matches_gaussian_blur(sigma):
    from scene.camera import _gaussian_taps

    image = np.random.default_rng(18).random((160, 160), np.float32)
    expected = cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    out = np.empty_like(image)
    sensor.blur(image, _gaussian_taps(sigma), out)
    np.testing.assert_allclose(out, expected, rtol=0, atol=5e-7)


@pytest.mark.process
def test_a_later_process_loads_the_kernels_instead_of_compiling(tmp_path):
    from scene.render import warm_up

    warm_up()    # this process: compiled or loaded, now surely in the cache
    assert any(jit.cache_dir().rglob("*.nbi")), "no numba index in the cache directory"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    run = subprocess.run([sys.executable, "-c", "from scene.render import warm_up; warm_up()"],
                         env=env, capture_output=True, text=True, timeout=300, check=True)
    assert "compiling" not in run.stderr


def test_the_cache_directory_is_named_after_the_kernel_sources():
    name = jit.cache_dir().name
    assert name == f"kernels-{jit._sources_hash()}" and len(name) == len("kernels-") + 16


def test_a_read_only_package_caches_in_the_user_directory(monkeypatch):
    monkeypatch.setattr(jit.numba.config, "CACHE_DIR", "")
    monkeypatch.setattr(jit.os, "access", lambda path, mode: False)   # as a read-only install
    assert jit._base_dir() == jit.USER_CACHE_DIR
    monkeypatch.setattr(jit.os, "access", lambda path, mode: True)
    assert jit._base_dir() == jit._PACKAGE_DIR / "__pycache__"
    monkeypatch.setattr(jit.numba.config, "CACHE_DIR", "/somewhere/else")  # NUMBA_CACHE_DIR
    assert jit._base_dir() == Path("/somewhere/else")


def test_a_compile_prunes_older_sources_only_in_the_package_cache(tmp_path, monkeypatch):
    in_tree = tmp_path / "__pycache__"
    current, old, other = in_tree / "kernels-new", in_tree / "kernels-old", in_tree / "other"
    for directory in (current, old, other):
        directory.mkdir(parents=True)
    shared = tmp_path / "shared"
    (shared / "kernels-old").mkdir(parents=True)
    monkeypatch.setattr(jit, "_IN_TREE", in_tree)
    assert jit.prune_stale(current) == [old]
    assert current.is_dir() and other.is_dir() and not old.exists()
    assert jit.prune_stale(shared / "kernels-new") == []
    assert (shared / "kernels-old").is_dir()
