"""The truth-fed test pilot and its mission: flies the SITL airframe without ``flight/``.

This is scaffolding for the world's own tests and for tools that must fly the world
without the flight stack (``tools/estimator_accuracy.py`` rides estimators along on a
flight that none of them steers), not the flight stack: :class:`TestPilot` reads the
ground truth (which the real STM32 never sees), runs a PD position loop and a PD attitude
loop in SI units, and allocates thrust and torques to the four motors from the airframe
geometry. ``flight/`` flies with the Crazyflie's estimator, cascaded PID and mixer, fed
only by the sensors (``[flight] pilot = "flight"``, the default).

:class:`TestMission` is deliberately not ``flight/commander``: the commander's follow
flies velocity setpoints from the CNN's poses (through the follower, the estimator and
the link), which is what the test pilot exists to leave out. It is reduced to the
setpoint schedule the world's tests need: take-off straight to the hover point, at the
task start the waypoints in turn or a truth-fed follow target, landing at the landing
time. Its phases are idle, takeoff, waypoints, follow and land (no hover, hold or landed;
no failsafes); the world adds crashed.

Sign conventions are the world's (body x forward, y left, z up; REP-103 Euler angles):
a positive pitch puts the nose down and accelerates the drone forward; a positive roll
puts the right side down and accelerates it to the right (−y).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flight.commander import Event
from scene.truth import DroneTruth, Vec3
from sitl.airframe import AirframeParams
from sitl.mission import follow_target
from sitl.motors import Motors
from sitl.scenario import Scenario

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


class TestMission:
    """The test pilot's mission (module docstring), stepped at 100 Hz: sets the pilot's
    target and arms it. ``head``: the subject's head (world, m) and facing yaw (rad) at a
    time (ns)."""

    def __init__(self, scenario: Scenario, pilot: TestPilot,
                 head: Callable[[int], tuple[Vec3, float]]) -> None:
        self._mission = scenario.mission
        self._start = scenario.drone.position_m
        self._yaw = scenario.drone.yaw_rad
        self._pilot = pilot
        self._head = head
        self.phase = "idle"
        self._waypoint = -1

    def update(self, t_ns: int, truth: DroneTruth) -> list[Event]:
        """One step at ``t_ns``; the events of the step (with the phase each enters)."""
        m, pilot, start = self._mission, self._pilot, self._start
        t = t_ns / 1e9
        events: list[Event] = []
        if m.land_s and t >= m.land_s:
            if self.phase != "land":
                events.append(self._enter(t_ns, "land", "landing"))
            x, y, _ = truth.position
            pilot.target = (x, y, start[2] - 0.05)
            if truth.on_ground:
                pilot.armed = False
            return events
        if t < m.takeoff_s:
            return events
        if self.phase == "idle":
            pilot.armed = True
            pilot.target = (start[0], start[1], start[2] + m.takeoff_height_m)
            pilot.target_yaw = self._yaw
            events.append(self._enter(t_ns, "takeoff", f"take-off to {m.takeoff_height_m:.2f} m"))
        if m.kind == "waypoints" and t >= m.cnn_enable_s:
            index = min(int((t - m.cnn_enable_s) / m.waypoint_period_s), len(m.waypoints_m) - 1)
            if index != self._waypoint:
                self._waypoint = index
                pilot.target = m.waypoints_m[index]
                # The first waypoint starts the phase; its line is the phase's detail.
                entered = None if self.phase == "waypoints" else "waypoints"
                self.phase = "waypoints"
                events.append(Event(t_ns, "info", f"waypoint {index}: {m.waypoints_m[index]}",
                                    entered))
        elif m.kind == "follow" and t >= m.cnn_enable_s:
            if self.phase != "follow":
                events.append(self._enter(t_ns, "follow", "follow enabled (CNN output enabled)"))
            pilot.target, pilot.target_yaw = follow_target(*self._head(t_ns))
        return events

    def _enter(self, t_ns: int, phase: str, message: str) -> Event:
        self.phase = phase
        return Event(t_ns, "info", message, phase)  # type: ignore[arg-type]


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
