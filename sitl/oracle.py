"""A truth-fed GAP8: sends the subject's true pose over the link as a CNN would.

Scaffolding for flying ``follow`` missions before the perception node exists (and a
reference for it): every camera frame it computes the true head pose in the drone's
``base`` frame at the capture time and, one frame later (the GAP8 computes while the next
frame is captured; 21 ms ≈ its 20.8 ms inference), sends it as STATEFLY_SUBJECT_POSE over
the wire, with the capture time as the STM32 knows it. It never sees ``flight/`` state:
only the world's truth, and it talks to the STM32 only through link bytes.
"""

from __future__ import annotations

import math

from link.dialect import statefly as mavlink
from link.endpoint import Endpoint
from scene.target import base_pose
from scene.truth import DroneTruth, Vec3

#: The GAP8's inference time (docs/reference.md §1: 48 frames/s).
INFERENCE_NS = 20_800_000


class OracleGap8:
    """``constant_phi_rad``: report this phi instead of the true one, as a CNN that ignores
    the facing would (the follow's facing tests); None: the truth."""

    def __init__(self, endpoint: Endpoint, model: int = mavlink.STATEFLY_MODEL_ORACLE,
                 constant_phi_rad: float | None = None) -> None:
        self.endpoint = endpoint
        self.model = model
        self.constant_phi_rad = constant_phi_rad
        self._pending: list[tuple[int, int, tuple[float, float, float, float]]] = []
        self._frame_seq = 0
        self.sent = 0

    def frame(self, t_ns: int, truth: DroneTruth, camera_offset: Vec3, head: Vec3,
              head_yaw: float) -> tuple[float, float, float, float]:
        """A camera frame captured at ``t_ns``: send what is due, start on this one.
        Returns the true base pose of this frame (for the log's /perception/truth)."""
        for capture_ns, seq, (x, y, z, phi) in self._pending:
            self.endpoint.send_values(
                mavlink.MAVLink_statefly_subject_pose_message, capture_ns // 1000, x, y, z, phi,
                math.nan, seq, INFERENCE_NS // 1000, self.model, 1)
            self.sent += 1
        pose = base_pose(truth, camera_offset, head, head_yaw)
        sent = pose if self.constant_phi_rad is None else (*pose[:3], self.constant_phi_rad)
        self._pending = [(t_ns, self._frame_seq, sent)]
        self._frame_seq += 1
        return pose
