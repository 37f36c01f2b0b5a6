"""perception.dataset's chunk, made the fast way (bodies posed together, drawn in place,
captured together), against the one-sample-at-a-time path it replaced, built here from
the public scene API: the same frames, labels and state, bit for bit."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from link.camera_geometry import wrap_angle
from perception import dataset as gen
from scene.camera import CameraModel, camera_pose
from scene.render import render
from scene.room import Room
from scene.rotation import quat_from_euler
from scene.snapshot import Scene
from scene.subject import SubjectPose, body
from scene.target import base_pose
from scene.truth import DroneTruth

_ZERO3 = (0.0, 0.0, 0.0)


def _reference_chunk(seed: int, index: int, n: int):
    """generate_chunk as it was written before the batching (data version 3)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))
    sx, sy = rng.uniform(*gen.ROOM_SIZE_M, 2)
    room = Room(size_x_m=float(sx), size_y_m=float(sy),
                height_m=float(rng.uniform(*gen.ROOM_HEIGHT_M)),
                origin_x_m=float(-sx / 2), origin_y_m=float(-sy / 2)).with_random_look(rng)
    cam_cfg = replace(gen.DEFAULT_CAMERA, exposure=float(rng.uniform(0.75, 1.3)),
                      gain=float(rng.uniform(0.8, 1.25)),
                      read_noise_grey=float(rng.uniform(1.0, 4.0)),
                      blur_sigma_px=float(rng.uniform(0.3, 0.8)))
    sensor = CameraModel(cam_cfg)
    d = gen._draw_samples(rng, index * gen.CHUNK, n, cam_cfg)
    lo_x, lo_y = room.origin_x_m + gen.WALL_MARGIN_M, room.origin_y_m + gen.WALL_MARGIN_M
    span_x, span_y = sx - 2 * gen.WALL_MARGIN_M, sy - 2 * gen.WALL_MARGIN_M
    frames = np.empty((n, cam_cfg.height_px, cam_cfg.width_px), np.uint8)
    labels = np.empty((n, 4), np.float32)
    for i in range(n):
        roll, pitch, yaw = float(d.roll[i]), float(d.pitch[i]), float(d.yaw[i])
        q = quat_from_euler(roll, pitch, yaw)
        dx, dy = d.dist[i] * math.cos(d.bearing[i]), d.dist[i] * math.sin(d.bearing[i])
        x_min = lo_x + max(0.0, -dx) + 0.05
        y_min = lo_y + max(0.0, -dy) + 0.05
        x_span = max(0.0, span_x - abs(dx) - 0.1)
        y_span = max(0.0, span_y - abs(dy) - 0.1)
        drone = (x_min + d.place[i, 0] * x_span, y_min + d.place[i, 1] * y_span,
                 float(d.height[i]))
        cam = camera_pose(drone, q, cam_cfg)
        spec = gen.SUBJECTS[d.subject_ids[i]]
        pose = SubjectPose(float(cam.position[0] + dx), float(cam.position[1] + dy),
                           float(d.facing[i]), float(d.posture[i]))
        b = body(spec, pose)
        image = render(Scene(0.0, room, spec, pose, b), cam, cam_cfg)
        image *= d.brightness[i]
        frames[i] = sensor.capture(image, rng)
        truth = DroneTruth(0, drone, _ZERO3, q, (roll, pitch, yaw), _ZERO3, (0.0, 0.0, 9.81),
                           (0.0, 0.0, 0.0, 0.0), False)
        labels[i] = base_pose(truth, cam_cfg.mount_position_m, b.head_position, b.head_yaw)
    labels[:, 3] = wrap_angle(labels[:, 3])
    state = np.stack((d.pitch, d.roll), axis=1).astype(np.float32)
    return frames, labels, state, d.subject_ids


@pytest.mark.parametrize(("seed", "index", "n"), [(1, 0, 64), (21, 3, 64), (7, 2, 19)])
def test_chunk_is_the_one_sample_at_a_time_chunk_bit_for_bit(seed, index, n):
    fast = gen.generate_chunk(seed, index, n)
    reference = _reference_chunk(seed, index, n)
    for name, got, expected in zip(("frames", "labels", "state", "subject"), fast, reference):
        assert got.dtype == expected.dtype and got.shape == expected.shape, name
        assert got.tobytes() == expected.tobytes(), name
