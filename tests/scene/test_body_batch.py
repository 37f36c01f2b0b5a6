"""scene.body_batch: many bodies posed at once must be, bit for bit, what the
renderer makes of `subject.body` one pose at a time, and draw the same image."""

import math

import numpy as np

from bench.render import follow_view
from scene.body_batch import head_heights, pose_bodies
from scene.render import _prepare_body, draw_into, render
from scene.snapshot import Scene
from scene.subject import SubjectPose, body, builtin_subject, head_pose


def _poses(n: int, seed: int) -> tuple[list, list]:
    """Subjects and poses across postures (0, 1 and between) and facings, with -0.0 and
    exact multiples of pi among the yaws (signed zeros in the turned quaternions)."""
    rng = np.random.default_rng(seed)
    specs = [builtin_subject(1 + i % 3) for i in range(n)]
    yaws = [-0.0, 0.0, math.pi, -math.pi / 2] + rng.uniform(-4.0, 4.0, n).tolist()
    postures = [0.0, 1.0, 0.75] + rng.random(n).tolist()
    poses = [SubjectPose(float(x), float(y), yaws[i], postures[i])
             for i, (x, y) in enumerate(rng.uniform(-3.0, 3.0, (n, 2)))]
    return specs, poses


def test_posed_arrays_equal_the_renderers_preparation_of_body_bit_for_bit():
    specs, poses = _poses(40, 1)
    batch = pose_bodies(specs, poses)
    for i, (spec, pose) in enumerate(zip(specs, poses)):
        reference, posed = _prepare_body(body(spec, pose)), batch.draw(i)
        for name in ("capsules", "ellipsoids", "boxes"):
            ref, got = getattr(reference, name), getattr(posed, name)
            assert got.shape == ref.shape and got.flags.c_contiguous
            assert got.tobytes() == ref.tobytes(), (i, name)   # bits: -0.0 is not 0.0
        head, _ = head_pose(spec, pose)
        assert batch.head_position[i].tolist() == list(head)


def test_head_heights_are_head_pose_heights():
    specs, poses = _poses(20, 2)
    assert head_heights(specs, [p.posture for p in poses]).tolist() == [
        head_pose(s, p)[0][2] for s, p in zip(specs, poses)]


def test_drawn_from_the_arrays_the_image_is_the_render_of_the_scene():
    scene, cam = follow_view(1.5)
    spec = builtin_subject(2)
    poses = [scene.pose, SubjectPose(scene.pose.x_m, scene.pose.y_m, 0.3, 0.6)]
    batch = pose_bodies([spec, spec], poses)
    for i, pose in enumerate(poses):
        out = np.zeros((160, 160), np.float32)
        draw_into(out, scene.room, batch.draw(i), cam)
        expected = render(Scene(0.0, scene.room, spec, pose, body(spec, pose)), cam)
        assert np.array_equal(out, expected)
