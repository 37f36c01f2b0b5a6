"""A truth-fed test pilot: flies the SITL airframe until ``flight/`` flies it.

This is scaffolding for the world's own tests and benchmarks, not the flight stack: it
reads the ground truth (which the real STM32 never sees), runs a PD position loop and a
PD attitude loop in SI units, and allocates thrust and torques to the four motors from
the airframe geometry. ``flight/`` (issue 4) replaces it with the Crazyflie's estimator,
cascaded PID and mixer, fed only by the sensors.

Sign conventions are the world's (body x forward, y left, z up; REP-103 Euler angles):
a positive pitch puts the nose down and accelerates the drone forward; a positive roll
puts the right side down and accelerates it to the right (−y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.airframe import AirframeParams
from sitl.motors import Motors
from sitl.truth import DroneTruth, Vec3

GRAVITY = 9.80665


@dataclass(frozen=True)
class TestPilotGains:
    """Critically damped loops, well inside the motors' 12.5 ms lag."""

    position_kp: float = 4.0      # 1/s²: ω = 2 rad/s
    position_kd: float = 4.0      # 1/s
    attitude_kp: float = 400.0    # 1/s²: ω = 20 rad/s
    attitude_kd: float = 40.0     # 1/s
    yaw_kp: float = 25.0
    yaw_kd: float = 10.0
    max_tilt_rad: float = 0.35
    max_accel_mps2: float = 3.0


class TestPilot:
    """Holds a position setpoint (world, m) and yaw (rad) using the true state."""

    def __init__(self, params: AirframeParams, gains: TestPilotGains = TestPilotGains()) -> None:
        self._params = params
        self._gains = gains
        self.target: Vec3 = (0.0, 0.0, 0.0)
        self.target_yaw = 0.0
        self.armed = False
        motors = Motors(params.motors)
        self._pwm_for_thrust = motors.pwm_for_thrust
        # Rows of the inverse allocation, as plain floats: the pilot runs at 500 Hz.
        self._allocation = [tuple(float(v) for v in row) for row in
                            np.linalg.inv(_allocation_matrix(params, motors.yaw_arm_m))]

    def command(self, truth: DroneTruth) -> tuple[int, int, int, int]:
        """PWM for motors M1..M4 that steer the drone towards the target."""
        if not self.armed:
            return (0, 0, 0, 0)
        g = self._gains
        px, py, pz = truth.position
        vx, vy, vz = truth.velocity
        tx, ty, tz = self.target
        ax = _clamp(g.position_kp * (tx - px) - g.position_kd * vx, g.max_accel_mps2)
        ay = _clamp(g.position_kp * (ty - py) - g.position_kd * vy, g.max_accel_mps2)
        az = _clamp(g.position_kp * (tz - pz) - g.position_kd * vz, g.max_accel_mps2)
        roll, pitch, yaw = truth.euler
        c, s = math.cos(yaw), math.sin(yaw)
        forward = c * ax + s * ay
        left = -s * ax + c * ay
        pitch_ref = _clamp(math.atan2(forward, GRAVITY), g.max_tilt_rad)
        roll_ref = _clamp(-math.atan2(left, GRAVITY), g.max_tilt_rad)
        thrust = self._params.mass_kg * (GRAVITY + az) / max(0.5, math.cos(roll) * math.cos(pitch))
        p, q, r = truth.body_rates
        yaw_error = math.remainder(self.target_yaw - yaw, math.tau)
        ixx, iyy, izz = self._params.inertia_kgm2
        torque_x = ixx * (g.attitude_kp * (roll_ref - roll) - g.attitude_kd * p)
        torque_y = iyy * (g.attitude_kp * (pitch_ref - pitch) - g.attitude_kd * q)
        torque_z = izz * (g.yaw_kp * yaw_error - g.yaw_kd * r)
        to_pwm = self._pwm_for_thrust
        m1, m2, m3, m4 = (to_pwm(max(0.0, a * thrust + b * torque_x + c * torque_y + d * torque_z))
                          for a, b, c, d in self._allocation)
        return (m1, m2, m3, m4)


def _allocation_matrix(params: AirframeParams, yaw_arm_m: tuple[float, ...]) -> np.ndarray:
    """[thrust, τx, τy, τz] = A · [f1, f2, f3, f4] for body FLU and the motor layout;
    ``yaw_arm_m`` is each rotor's reaction torque per newton about body z."""
    rows: list[list[float]] = [[1.0] * 4, [], [], list(yaw_arm_m)]
    for x, y, _ in params.motor_positions_m:
        rows[1].append(y)   # τx = y·f
        rows[2].append(-x)  # τy = −x·f
    return np.array(rows)


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))
