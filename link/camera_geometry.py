"""The AI-deck camera's geometry and the CNN's outputs: the numbers that the world's
camera (`scene.camera`), the GAP8 node (`perception.node.process`), the dataset and the log tools
must agree on, held in one place.

It lives at the bottom of the layering, beside the wire, because both sides of the
STM32 ↔ GAP8 boundary and the world's renderer use it and none of them may import the
others (docs/design.md).

Frames (docs/design.md): the CNN's pose outputs are in the drone's ``base`` frame (at the
camera, the body's yaw, no roll or pitch, z up): x, y, z in metres, phi in radians, with
phi = 0 when the subject faces the drone.
"""

from __future__ import annotations

import numpy as np

# Calibration of the AI-deck's HM01B0 at full resolution (docs/reference.md §3): fx 185.55,
# fy 185.06, cx 160.15, cy 154.69 px. The 2× binned mode halves focal lengths: 92.8 and
# 92.5 px; docs/reference.md rounds to 92.5 px, which gives 2·atan(80/92.5) = 81.7° across
# 160 px (the ≈ 82° horizontal FOV). One focal length for both axes: square pixels.
FOCAL_PX = 92.5
FRAME_PX = 160          # binned 162×162 cropped to 160×160 (docs/reference.md §3)
WINDOW_ROWS = 96        # the CNN's input window, 160 wide × 96 high (docs/reference.md §2)
#: Top row of the central window, where an un-augmented crop starts (32 for 160 rows).
CENTRAL_OFFSET = (FRAME_PX - WINDOW_ROWS) // 2

#: The CNN's outputs, in order: the target's pose in ``base`` (m, m, m, rad).
OUTPUTS = ("x", "y", "z", "phi")
#: The stateful CNN's state input, in order: the drone's pitch and roll (rad, REP-103:
#: positive pitch is nose down, positive roll is right side down).
STATE_FIELDS = ("pitch", "roll")


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles [rad] wrapped to (-pi, pi]."""
    wrapped = np.remainder(np.asarray(angle) + np.pi, 2 * np.pi) - np.pi
    return np.where(wrapped <= -np.pi, wrapped + 2 * np.pi, wrapped)
