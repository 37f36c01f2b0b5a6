"""Ground truth of the drone: what the mocap would see. Read by sensors and the logger,
never by ``flight/``.

Frames (docs/design.md): ``world`` is right-handed, z up, x along the drone's initial heading,
origin on the floor below the take-off point; ``body`` is x forward, y left, z up.
Vectors are plain float tuples: the 1 kHz loop does scalar arithmetic on them, which in
Python is several times faster than on 3-element numpy arrays.

Both records are values: nothing changes one after it is built. Like the messages of
``flight.messages`` they are not *frozen* dataclasses all the same: a frozen dataclass
sets each field through ``object.__setattr__``, which made a ``DroneTruth`` cost 1.6 µs
to build instead of 0.3 µs and an ``Inertial`` (built every physics step) 0.34 µs
instead of 0.15 µs.
"""

from __future__ import annotations

from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(slots=True)
class Inertial:
    """What an ideal IMU senses, in ``body``."""

    body_rates: Vec3      # p, q, r (rad/s) about body x, y, z
    specific_force: Vec3  # non-gravitational acceleration (m/s²); +9.81 on z at rest


@dataclass(slots=True)
class DroneTruth:
    t_ns: int
    position: Vec3        # world (m)
    velocity: Vec3        # world (m/s)
    quaternion: Quat      # (w, x, y, z): rotates body vectors into world
    euler: Vec3           # roll, pitch, yaw (rad), ZYX about world-z-up / body x-fwd y-left
                          # (REP-103): positive pitch puts the nose down
    body_rates: Vec3      # body (rad/s)
    specific_force: Vec3  # body (m/s²)
    motor_thrust: tuple[float, float, float, float]  # N, motors M1..M4 (firmware numbering)
    on_ground: bool
