"""The firmware's default PID gains, converted once to SI units and radians.

The Crazyflie firmware (``pid.h`` / ``position_controller_pid.c``, docs/reference.md §5) states its
gains in degrees and raw thrust units. Here every loop takes SI/radian inputs:

* rate loops: error in rad/s → output in the mixer's raw units (``flight.messages.Control``):
  gains ×(180/π) from per-deg/s; integral limits ×(π/180) to rad (the integral of a rate);
* attitude loops: error in rad → rate setpoint in rad/s: kp, ki, kd are dimensionless
  ratios and unchanged; integral limits ×(π/180) to rad·s;
* velocity x/y: error in m/s → tilt setpoint in rad: gains ×(π/180); output limit 20°;
* velocity z: error in m/s → thrust in raw units: gains ×1000 (the firmware's
  ``thrustScale``), added to ``thrust_base``;
* position: error in m → velocity setpoint in m/s: unchanged (m/s per m), limit 1.1 m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from flight import rates

DEG = math.pi / 180.0       # rad per degree
PER_DEG = 180.0 / math.pi   # (per degree) → (per radian)
THRUST_SCALE = 1000.0       # firmware position_controller_pid.c: thrustScale


@dataclass(frozen=True)
class PidGains:
    kp: float
    ki: float
    kd: float
    integral_limit: float = math.inf   # |∫error dt| bound, input units · s
    output_limit: float = math.inf     # |output| bound, output units
    d_filter_hz: float = 0.0           # low-pass on the derivative term; 0 = none


def _rate(kp: float, ki: float, kd: float, i_limit_deg: float) -> PidGains:
    # Rate-loop outputs are clamped to int16 in the firmware (saturateSignedInt16).
    return PidGains(kp * PER_DEG, ki * PER_DEG, kd * PER_DEG, i_limit_deg * DEG, 32767.0)


def _attitude(kp: float, ki: float, kd: float, i_limit_deg: float) -> PidGains:
    return PidGains(kp, ki, kd, i_limit_deg * DEG)


@dataclass(frozen=True)
class ControllerGains:
    """Firmware defaults (docs/reference.md §5), SI. Rates: attitude and rate loops 500 Hz,
    position and velocity loops 100 Hz."""

    roll_rate: PidGains = field(default_factory=lambda: _rate(250.0, 500.0, 2.5, 33.3))
    pitch_rate: PidGains = field(default_factory=lambda: _rate(250.0, 500.0, 2.5, 33.3))
    yaw_rate: PidGains = field(default_factory=lambda: _rate(120.0, 16.7, 0.0, 166.7))
    roll: PidGains = field(default_factory=lambda: _attitude(6.0, 3.0, 0.0, 20.0))
    pitch: PidGains = field(default_factory=lambda: _attitude(6.0, 3.0, 0.0, 20.0))
    yaw: PidGains = field(default_factory=lambda: _attitude(6.0, 1.0, 0.35, 360.0))
    velocity_xy: PidGains = field(default_factory=lambda: PidGains(
        25.0 * DEG, 1.0 * DEG, 0.0, output_limit=20.0 * DEG))
    velocity_z: PidGains = field(default_factory=lambda: PidGains(
        25.0 * THRUST_SCALE, 15.0 * THRUST_SCALE, 0.0))
    position_xy: PidGains = field(default_factory=lambda: PidGains(2.0, 0.0, 0.0, output_limit=1.1))
    position_z: PidGains = field(default_factory=lambda: PidGains(2.0, 0.5, 0.0, output_limit=1.1))
    #: Raw thrust at zero velocity-loop output (firmware thrustBase) and its floor.
    thrust_base: float = 36000.0
    thrust_min: float = 20000.0
    #: Rate loops' derivative low-pass (Hz; 0 = off). Off, as in the CF2 firmware
    #: (ATTITUDE_RATE_LPF_ENABLE false; 30 Hz when enabled). docs/reference.md §5's 20 Hz D filter
    #: belongs to the position/velocity loops, whose kd is 0. ``tools.loops`` shows why it
    #: matters: a 20 Hz 2nd-order filter costs ~50° at the ~110 rad/s rate crossover and
    #: leaves the roll/pitch rate loops with negative margins.
    rate_d_filter_hz: float = 0.0
    attitude_rate_hz: float = float(rates.ATTITUDE_HZ)
    position_rate_hz: float = float(rates.POSITION_HZ)
