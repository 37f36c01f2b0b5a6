"""perception.dataset: the synthetic data generator (`perception dataset`)."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from perception import dataset as gen
from perception.data import open_dataset, sha256_file


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "d"
    gen.generate(out, 64, seed=11, workers=1, progress=False)
    return out


def test_round_trip(small):
    ds = open_dataset(small)
    ds.verify()
    assert len(ds) == 64
    frames = ds.frames(np.arange(64))
    assert frames.shape == (64, 160, 160) and frames.dtype == np.uint8
    assert frames.std() > 5.0                       # not blank
    f, labels, state, subject = gen.generate_chunk(11, 0, 64)
    np.testing.assert_array_equal(frames, f)
    np.testing.assert_array_equal(ds.labels, labels)
    np.testing.assert_array_equal(ds.state, state)
    np.testing.assert_array_equal(ds.subject, subject)


def test_test_subjects_held_out(small):
    ds = open_dataset(small)
    seen = set(ds.subject[np.concatenate((ds.split("train"), ds.split("val")))].tolist())
    test = set(ds.subject[ds.split("test")].tolist())
    assert test == set(gen.TEST_SUBJECTS)
    assert not seen & set(gen.TEST_SUBJECTS)
    assert len(seen | test) == gen.N_SUBJECTS == 17


def test_subjects_procedural():
    specs = gen.make_subjects()
    assert [s.id for s in specs] == list(range(17))
    heights = [s.height_m for s in specs]
    assert 1.50 <= min(heights) and max(heights) <= 1.95 and max(heights) - min(heights) > 0.2
    assert len({s.shirt_rgb for s in specs}) == 17
    assert gen.make_subjects() == specs             # fixed identities


def test_label_matches_rendered_head():
    from scene.camera import project
    from scene.render import render
    from scene.snapshot import Scene
    from scene.subject import SubjectPose, body

    _, labels, _, _, scenes = gen.generate_chunk(5, 0, 64, return_scenes=True)
    checked = 0
    for (scene, cam, cfg, euler), label in zip(scenes, labels):
        # Label -> world: base frame = origin at the camera, the drone's yaw, z up.
        x, y, z, phi = (float(v) for v in label)
        c, s_ = math.cos(euler[2]), math.sin(euler[2])
        world = cam.position + np.array([c * x - s_ * y, s_ * x + c * y, z])
        np.testing.assert_allclose(world, scene.head_position, atol=1e-4)
        # phi = 0 when facing the drone: subject yaw = drone yaw + pi + phi.
        assert abs(math.remainder(scene.pose.yaw_rad - euler[2] - math.pi - phi,
                                  math.tau)) < 1e-4
        uv = project(world, cam, cfg)
        if not np.all(np.isfinite(uv)) or not (2 <= uv[0] <= 157 and 2 <= uv[1] <= 157):
            continue
        with_subject = render(scene, cam, cfg)
        # Empty room: move the subject behind the camera, out of view.
        away = SubjectPose(*(cam.position[:2] - 0.3 * (world[:2] - cam.position[:2])
                             / np.linalg.norm(world[:2] - cam.position[:2])), 0.0, 0.0)
        empty = Scene(0.0, scene.room, scene.subject, away, body(scene.subject, away))
        without = render(empty, cam, cfg)
        u, v = round(float(uv[0])), round(float(uv[1]))
        assert abs(with_subject[v, u] - without[v, u]) > 1e-4, (label, uv)
        checked += 1
    assert checked >= 20


@pytest.mark.slow
def test_determinism_and_workers(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    gen.generate(a, 200, seed=3, workers=1, progress=False)
    gen.generate(b, 200, seed=3, workers=2, progress=False)
    gen.generate(c, 200, seed=4, workers=1, progress=False)
    ha, hb, hc = (sha256_file(d / "shard-00000.npz") for d in (a, b, c))
    assert ha == hb
    assert ha != hc
    assert sha256_file(a / "splits.npz") == sha256_file(b / "splits.npz")


@pytest.mark.slow
def test_distributions():
    parts = [gen.generate_chunk(21, k, 64, return_scenes=True) for k in range(5)]
    labels = np.concatenate([p[1] for p in parts])
    state = np.concatenate([p[2] for p in parts])
    scenes = [s for p in parts for s in p[4]]
    dist = np.hypot(labels[:, 0], labels[:, 1])
    assert 0.5 - 1e-3 <= dist.min() < 1.0 and 6.0 < dist.max() <= 7.0 + 1e-3
    # Weighted to the flight's envelope (0.6-2.5 m): ~60 % + the uniform part's share.
    envelope = (dist >= 0.6) & (dist <= 2.5)
    assert 0.6 < envelope.mean() < 0.8
    bearing = np.degrees(np.arctan2(labels[:, 1], labels[:, 0]))
    assert bearing.min() < -35 and bearing.max() > 35 and np.abs(bearing).max() < 50
    assert np.mean(np.abs(bearing) < 10) > 0.28     # the follow's centred views (~0.39)
    pitch, roll = np.degrees(state[:, 0]), np.degrees(state[:, 1])
    assert -20 <= pitch.min() < -15 and 15 < pitch.max() <= 20
    assert 0.4 < np.mean(np.abs(pitch) < 6) < 0.75
    assert -10 <= roll.min() < -8 and 8 < roll.max() <= 10
    phi = labels[:, 3]
    assert phi.min() < -2.8 and phi.max() > 2.8     # all around is kept
    # Facing the camera: phi is relative to the drone's heading, the camera's line of
    # sight is off it by the bearing.
    off_sight = np.remainder(phi - np.radians(bearing) + np.pi, 2 * np.pi) - np.pi
    facing_camera = np.mean(np.abs(off_sight) <= np.radians(45) + 1e-4)
    assert 0.65 < facing_camera < 0.85              # 0.7 + the uniform part's share
    heights = np.array([cam.position[2] for _, cam, _, _ in scenes])
    assert 0.25 < heights.min() < 0.45 and 1.9 < heights.max() < 2.25
    # In the envelope the drone is near the head's height, or above it (a kneeling head).
    z = labels[envelope, 2]
    assert np.mean(np.abs(z) < 0.4) > 0.55 and np.mean(z < -0.4) > 0.08
    posture = np.array([s.pose.posture for s, _, _, _ in scenes])
    assert 0.2 < np.mean(posture == 0.0) < 0.4 and 0.1 < np.mean(posture == 1.0) < 0.3
    inner = posture[(posture > 0) & (posture < 1)]
    assert inner.min() < 0.15 and inner.max() > 0.85
    for scene, cam, _, _ in scenes:
        room = scene.room
        assert room.contains(scene.pose.x_m, scene.pose.y_m)
        assert room.contains(cam.position[0], cam.position[1])
        assert 0 < cam.position[2] < room.height_m
    assert len({id(s.room) for s, _, _, _ in scenes}) == 5   # one look per chunk


def _cli(*args):
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    return subprocess.run([sys.executable, "-m", "perception.cli", "dataset", *args],
                          capture_output=True, text=True, env=env, timeout=60,
                          check=False)


@pytest.mark.process
def test_cli_bad_input(tmp_path):
    r = _cli("--n", "-5", "--seed", "0", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("running as a user who can write anywhere")
        r = _cli("--n", "32", "--seed", "0", "--out", str(ro / "d"), "--quiet")
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    finally:
        ro.chmod(0o700)


@pytest.mark.process
def test_cli_unwritable_file_target(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = _cli("--n", "32", "--seed", "0", "--out", str(blocker / "d"), "--quiet")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.slow
@pytest.mark.process
def test_cli_writes(tmp_path):
    r = _cli("--n", "40", "--seed", "1", "--out", str(tmp_path / "d"), "--quiet")
    assert r.returncode == 0, r.stderr
    assert len(open_dataset(tmp_path / "d")) == 40
