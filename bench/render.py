"""Renderer speed on one core: median ms per 160×160 frame for typical follow views, next
to the 0.25 ms target (the compiled renderer's: what leaves a 20× closed loop room for
physics and the flight stack; the OpenCV renderer it replaced drew a frame in ~0.8 ms on an
idle machine here) and the GAP8's 20.8 ms per frame (docs/reference.md §10: 48 frames/s); also
while the subject kneels (a new body every frame, so nothing of it is cached) and for the
sensor (`CameraModel.capture`) on the rendered frames.

    python -m bench.render [--frames N] [--png-dir DIR]
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from scene.camera import (
    DEFAULT_CAMERA,
    CameraConfig,
    CameraModel,
    CameraPose,
    camera_pose,
)
from scene.render import render, warm_up
from scene.room import Room
from scene.rotation import quat_from_euler
from scene.snapshot import Scene
from scene.subject import SubjectPose, body, builtin_subject

TARGET_MS = 0.25
GAP8_MS = 20.8          # one frame at the GAP8's 48 frames/s (docs/reference.md §10)
SUBJECT_XY = (6.0, 0.0)  # the subject's start in the default room (scene.room)
DEFAULT_ROOM = Room()


@dataclass(frozen=True, slots=True)
class BenchRow:
    view: str
    frames: int
    median_ms: float
    p90_ms: float


def follow_view(distance_m: float, *, subject_id: int = 2, yaw_offset_rad: float = 0.0,
                pitch_rad: float = 0.0, roll_rad: float = 0.0, room: Room = DEFAULT_ROOM,
                config: CameraConfig = DEFAULT_CAMERA) -> tuple[Scene, CameraPose]:
    """The subject standing at SUBJECT_XY facing the drone (yaw π), the drone
    `distance_m` behind on −x at the head's height, heading +x turned by `yaw_offset_rad`,
    with the given pitch and roll (rad, REP-103)."""
    spec = builtin_subject(subject_id)
    pose = SubjectPose(SUBJECT_XY[0], SUBJECT_XY[1], math.pi, 0.0)
    b = body(spec, pose)
    drone = (SUBJECT_XY[0] - distance_m, SUBJECT_XY[1], b.head_position[2])
    q = quat_from_euler(roll_rad, pitch_rad, yaw_offset_rad)
    return Scene(0.0, room, spec, pose, b), camera_pose(drone, q, config)


def _jittered_views(distance_m: float, frames: int, rng: np.random.Generator,
                    config: CameraConfig) -> list[tuple[Scene, CameraPose]]:
    """`frames` follow views whose drone attitude jitters a little (±3° yaw, pitch, roll),
    as in flight, so that no frame repeats the last."""
    jitter = rng.uniform(-math.radians(3.0), math.radians(3.0), (frames, 3))
    return [follow_view(distance_m, yaw_offset_rad=j[0], pitch_rad=j[1], roll_rad=j[2],
                        config=config) for j in jitter]


def _row(view: str, run: Callable[[Any], object], items: list[Any]) -> BenchRow:
    """Median and p90 ms of `run(item)` over `items`, after a warm-up on the first ten
    (caches, texture generation)."""
    for item in items[:10]:
        run(item)
    times = []
    for item in items:
        t0 = time.perf_counter_ns()
        run(item)
        times.append((time.perf_counter_ns() - t0) / 1e6)
    return BenchRow(view, len(items), float(np.median(times)), float(np.percentile(times, 90)))


def bench(frames: int = 300, seed: int = 0,
          config: CameraConfig = DEFAULT_CAMERA) -> list[BenchRow]:
    """Time `render` alone (its compiled kernels run on one core; compiled or loaded
    first, untimed) for follow views at 1.5 m and 6 m, the subject standing (one Body for
    all frames, as in flight), each frame's attitude jittered (from `seed`)."""
    warm_up()
    rng = np.random.default_rng(seed)
    return [_row(f"follow at {distance:g} m", lambda view: render(*view, config),
                 _jittered_views(distance, frames, rng, config)) for distance in (1.5, 6.0)]


def kneeling_row(frames: int = 300, seed: int = 0,
                 config: CameraConfig = DEFAULT_CAMERA) -> BenchRow:
    """`render` at 1.5 m while the subject kneels, a new posture (and Body) every frame."""
    warm_up()
    spec = builtin_subject(2)
    views = []
    for i, (scene, pose) in enumerate(_jittered_views(1.5, frames, np.random.default_rng(seed),
                                                      config)):
        kneel = SubjectPose(scene.pose.x_m, scene.pose.y_m, scene.pose.yaw_rad,
                            (i + 1) / frames)
        views.append((Scene(0.0, scene.room, spec, kneel, body(spec, kneel)), pose))
    return _row("follow at 1.5 m, kneeling", lambda view: render(*view, config), views)


def capture_row(frames: int = 300, seed: int = 0,
                config: CameraConfig = DEFAULT_CAMERA) -> BenchRow:
    """`CameraModel.capture` alone (one core), of follow frames at 1.5 m."""
    warm_up()
    rng = np.random.default_rng(seed)
    images = [render(*view, config) for view in _jittered_views(1.5, frames, rng, config)]
    camera = CameraModel(config)
    return _row("sensor capture, follow at 1.5 m", lambda image: camera.capture(image, rng),
                images)


def table(rows: list[BenchRow]) -> str:
    """The benchmark as a Markdown table."""
    lines = ["| view | frames | ms/frame (median) | p90 | target | GAP8 ms/frame |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r.view} | {r.frames} | {r.median_ms:.3f} | {r.p90_ms:.3f} | "
              f"≤ {TARGET_MS:g} | {GAP8_MS:g} |" for r in rows]
    return "\n".join(lines)


def save_examples(directory: Path, seed: int = 0, config: CameraConfig = DEFAULT_CAMERA
                  ) -> list[Path]:
    """Captured 8-bit frames of follow views at 2 m and 6 m as PNGs in `directory`."""
    rng = np.random.default_rng(seed)
    camera = CameraModel(config)
    paths = []
    for distance in (2.0, 6.0):
        scene, pose = follow_view(distance, config=config)
        path = directory / f"render_{distance:g}m.png"
        cv2.imwrite(str(path), camera.capture(render(scene, pose, config), rng))
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--png-dir", type=Path, help="also write example frames here")
    args = parser.parse_args(argv)
    print(table([*bench(args.frames), kneeling_row(args.frames), capture_row(args.frames)]))
    if args.png_dir:
        for path in save_examples(args.png_dir):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
