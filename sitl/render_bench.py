"""Renderer speed on one core: median ms per 160×160 frame for typical follow views, next
to the 1 ms target and the GAP8's 20.8 ms per frame (REFERENCE §10: 48 frames/s).

    python -m sitl.render_bench [--frames N] [--png-dir DIR]
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sitl.camera import (
    DEFAULT_CAMERA,
    CameraConfig,
    CameraModel,
    CameraPose,
    camera_pose,
)
from sitl.render import render
from sitl.room import Room
from sitl.rotation import quat_from_euler
from sitl.scene import Scene
from sitl.subject import SubjectPose, body, builtin_subject

TARGET_MS = 1.0
GAP8_MS = 20.8          # one frame at the GAP8's 48 frames/s (REFERENCE §10)
SUBJECT_XY = (6.0, 0.0)  # the subject's start in the default room (sitl.room)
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


def bench(frames: int = 300, seed: int = 0,
          config: CameraConfig = DEFAULT_CAMERA) -> list[BenchRow]:
    """Time `render` alone on one OpenCV thread for follow views at 1.5 m and 6 m. Each
    frame jitters the drone attitude a little (±3° yaw, pitch, roll; from `seed`), as in
    flight, so that no frame repeats the last."""
    cv2.setNumThreads(1)
    rng = np.random.default_rng(seed)
    rows = []
    for distance in (1.5, 6.0):
        jitter = rng.uniform(-math.radians(3.0), math.radians(3.0), (frames, 3))
        views = [follow_view(distance, yaw_offset_rad=j[0], pitch_rad=j[1], roll_rad=j[2],
                             config=config) for j in jitter]
        for scene, pose in views[:10]:   # warm-up: caches, texture generation
            render(scene, pose, config)
        times = []
        for scene, pose in views:
            t0 = time.perf_counter_ns()
            render(scene, pose, config)
            times.append((time.perf_counter_ns() - t0) / 1e6)
        rows.append(BenchRow(f"follow at {distance:g} m", frames, float(np.median(times)),
                             float(np.percentile(times, 90))))
    return rows


def table(rows: list[BenchRow]) -> str:
    """The benchmark as a Markdown table."""
    lines = ["| view | frames | renderer ms/frame (median) | p90 | target | GAP8 ms/frame |",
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
    print(table(bench(args.frames)))
    if args.png_dir:
        for path in save_examples(args.png_dir):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
