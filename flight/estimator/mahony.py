"""The firmware's complementary estimator (``estimator_complementary.c``): Mahony attitude
filter (``sensfusion6.c``) plus the crude height estimator (``position_estimator_altitude.c``).

Attitude, at 250 Hz (``ATTITUDE_UPDATE_RATE``), on the latest filtered IMU sample: the
accelerometer's direction is taken as "up"; the cross product between it and the
estimated up direction is fed back into the gyro rates with a proportional gain Kp = 0.4
and an integral gain Ki = 0.001 (``TWO_KP_DEF`` = 2·0.4, ``TWO_KI_DEF`` = 2·0.001, applied
to half the cross product), then the quaternion integrates the corrected rates. In steady
flight the accelerometer sees thrust along body z, so the filter's idea of "level" is
"thrust vertical": during sustained accelerations roll/pitch are pulled towards zero with
a time constant of about 1/Kp = 2.5 s. Yaw is the integrated gyro only.

Height, at 100 Hz (``POS_UPDATE_RATE``, our :meth:`predict`): the vertical acceleration
(specific force along the estimated up, minus g, with a 0.04 g deadband) is integrated at
250 Hz into a leaky vertical speed (×0.995 per step); the height is an IIR blend of the
previous height plus that speed, weight 0.9, with the latest ToF reading, weight 0.1, and
the reported vertical velocity is the height's finite difference. One deliberate change:
the firmware blends the raw ToF distance; we blend the height ``distance·R22`` (the SITL's
ToF measures along the tilted body axis, ``sitl.sensors.range``).

What it cannot do: horizontal position and velocity. The firmware reports x = y = 0; so do
we, with a variance that says "unknown", so the position controller cannot hold x/y with
this estimator (only attitude, height and vertical speed are usable).

Variances: this filter keeps no covariance. The reported ones are fixed nominal values
(:class:`MahonyConfig`), except the height's, which is the ToF noise at the current height.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from flight.estimator.base import Estimator
from flight.estimator.ekf import GRAVITY
from flight.estimator.lowpass import ImuFilterConfig, ImuFrontEnd
from flight.estimator.quaternion import euler_from_quaternion
from flight.messages import FlowReading, ImuReading, Quat, RangeReading, StateEstimate


@dataclass(frozen=True)
class MahonyConfig:
    """Firmware defaults (file names in the module docstring)."""

    imu: ImuFilterConfig = field(default_factory=ImuFilterConfig)
    #: sensfusion6.c Kp and Ki (1/s): TWO_KP_DEF / 2 and TWO_KI_DEF / 2.
    kp: float = 0.4
    ki: float = 0.001
    #: estimator_complementary.c ATTITUDE_UPDATE_RATE (Hz).
    attitude_rate_hz: float = 250.0
    #: position_estimator_altitude.c estAlphaZrange: weight of the previous height.
    height_alpha: float = 0.9
    #: position_estimator_altitude.c velocityFactor.
    velocity_factor: float = 1.0
    #: position_estimator_altitude.c vAccDeadband (g).
    acc_deadband_g: float = 0.04
    #: position_estimator_altitude.c velZAlpha: leak of the integrated vertical speed.
    velocity_leak: float = 0.995
    #: position_estimator_altitude.c MAX_SAMPLE_AGE (50 ms): older ToF readings unused.
    tof_max_age_ns: int = 50_000_000
    #: zranger2.c RANGE_OUTLIER_LIMIT (m) and its noise model (see KalmanConfig).
    tof_outlier_m: float = 5.0
    tof_std_a_m: float = 0.0025
    tof_point_a_m: float = 2.5
    tof_std_b_m: float = 0.2
    tof_point_b_m: float = 4.0
    #: Nominal roll/pitch std (rad), reported, not estimated: the order of the RMSE this
    #: filter achieves in the SITL waypoints flight (tools.estimator_accuracy).
    attitude_std_rad: float = math.radians(2.0)
    #: Nominal yaw std (rad): gyro integration after the start-up bias calibration.
    yaw_std_rad: float = math.radians(2.0)
    #: Nominal vertical-speed std (m/s), reported, not estimated (as attitude_std_rad).
    vertical_velocity_std: float = 0.1
    #: Horizontal position std (m): "unknown", the EKF's stdDevInitialPosition_xy.
    horizontal_position_std: float = 100.0
    #: Horizontal velocity std (m/s): "unknown", the Kalman supervisor's maxVelocity.
    horizontal_velocity_std: float = 10.0

    def __post_init__(self) -> None:
        if not self.attitude_rate_hz > 0:
            raise ValueError(f"attitude_rate_hz must be positive, got {self.attitude_rate_hz}")
        if self.kp < 0 or self.ki < 0:
            raise ValueError("kp and ki must not be negative")
        if not 0.0 <= self.height_alpha < 1.0:
            raise ValueError(f"height_alpha must be in [0, 1), got {self.height_alpha}")

    def tof_std_m(self, distance_m: float) -> float:
        """zranger2.c's std (m) of a ToF reading at ``distance_m``."""
        k = math.log(self.tof_std_b_m / self.tof_std_a_m) / (self.tof_point_b_m - self.tof_point_a_m)
        return self.tof_std_a_m * (1.0 + math.exp(k * (distance_m - self.tof_point_a_m)))


class MahonyEstimator(Estimator):
    """Attitude from gyro + accelerometer, height from ToF (see the module docstring)."""

    def __init__(self, config: MahonyConfig = MahonyConfig()) -> None:
        self.config = config
        self._front = ImuFrontEnd(config.imu)
        self._period_ns = round(1e9 / config.attitude_rate_hz)
        self._dt = 1.0 / config.attitude_rate_hz
        self._two_kp = 2.0 * config.kp
        self._two_ki = 2.0 * config.ki
        self._reset()

    def _reset(self) -> None:
        self._q: Quat = (1.0, 0.0, 0.0, 0.0)
        self._integral = [0.0, 0.0, 0.0]
        self._next_ns: int | None = None
        self._speed_z = 0.0         # leaky integral of vertical acceleration (m/s)
        self._z = 0.0               # height (m)
        self._vz = 0.0              # finite difference of the height (m/s)
        self._t_height_ns: int | None = None
        self._tof: RangeReading | None = None
        self._t_ns = 0

    @property
    def ready(self) -> bool:
        return self._front.calibrated

    def imu(self, reading: ImuReading) -> None:
        """Front end at 1 kHz; the attitude update whenever 1/250 s has passed."""
        if not self._front.push(reading):
            return
        t = reading.t_ns
        if self._next_ns is None:
            self._next_ns = t
        if t >= self._next_ns:
            self._next_ns += self._period_ns
            self._update_attitude()
            self._t_ns = t

    def predict(self, t_ns: int) -> None:
        """The 100 Hz height update (positionEstimate)."""
        if not self.ready:
            return
        if self._t_height_ns is None:
            self._t_height_ns = t_ns
            return
        dt = (t_ns - self._t_height_ns) * 1e-9
        if dt <= 0.0:
            return
        self._t_height_ns = t_ns
        tof = self._tof
        if tof is None or t_ns - tof.t_ns > self.config.tof_max_age_ns:
            self._vz = 0.0  # the firmware holds the height: its difference is zero
            return
        w, x, y, z = self._q
        height = tof.distance_m * (w * w - x * x - y * y + z * z)  # distance·R22
        alpha = self.config.height_alpha
        previous = self._z
        self._z = (alpha * previous + (1.0 - alpha) * height
                   + self.config.velocity_factor * self._speed_z * dt)
        self._vz = (self._z - previous) / dt

    def flow(self, reading: FlowReading) -> None:
        """Unused: the complementary estimator has no horizontal velocity model."""

    def range(self, reading: RangeReading) -> None:
        if reading.distance_m < self.config.tof_outlier_m:
            self._tof = reading

    def estimate(self) -> StateEstimate:
        c = self.config
        tof = self._tof
        z_std = c.tof_std_m(tof.distance_m) if tof is not None else c.horizontal_position_std
        xy_var = c.horizontal_position_std ** 2
        vxy_var = c.horizontal_velocity_std ** 2
        att_var = c.attitude_std_rad ** 2
        return StateEstimate(
            self._t_ns, (0.0, 0.0, self._z), (0.0, 0.0, self._vz), self._q,
            euler_from_quaternion(self._q), self._front.gyro,
            (xy_var, xy_var, z_std * z_std), (vxy_var, vxy_var, c.vertical_velocity_std ** 2),
            (att_var, att_var, c.yaw_std_rad ** 2))

    def diverged(self) -> bool:
        """True if the quaternion or height went non-finite; the filter then restarts level."""
        if all(math.isfinite(v) for v in (*self._q, self._z, self._speed_z)):
            return False
        self._reset()
        return True

    def _update_attitude(self) -> None:
        """sensfusion6UpdateQ (Mahony) and positionUpdateVelocity on the latest sample."""
        gx, gy, gz = self._front.gyro
        ax, ay, az = self._front.accel
        w, x, y, z = self._q
        dt = self._dt
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        # Half the world up axis in body (third row of the rotation matrix, halved).
        hx = x * z - w * y
        hy = w * x + y * z
        hz = w * w - 0.5 + z * z
        if norm > 0.0:  # no gravity direction in free fall or with a dead sensor
            ux, uy, uz = ax / norm, ay / norm, az / norm
            ex = uy * hz - uz * hy
            ey = uz * hx - ux * hz
            ez = ux * hy - uy * hx
            i = self._integral
            if self._two_ki > 0.0:
                i[0] += self._two_ki * ex * dt
                i[1] += self._two_ki * ey * dt
                i[2] += self._two_ki * ez * dt
            gx += i[0] + self._two_kp * ex
            gy += i[1] + self._two_kp * ey
            gz += i[2] + self._two_kp * ez
        # q̇ = ½ q ⊗ (0, ω), one Euler step, then normalise.
        gx, gy, gz = gx * 0.5 * dt, gy * 0.5 * dt, gz * 0.5 * dt
        w, x, y, z = (w - x * gx - y * gy - z * gz,
                      x + w * gx + y * gz - z * gy,
                      y + w * gy - x * gz + z * gx,
                      z + w * gz + x * gy - y * gx)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        self._q = (w / n, x / n, y / n, z / n)
        # Vertical acceleration (g) without gravity: specific force along the new up axis.
        # The firmware subtracts the first sample's value (baseZacc), assuming a still
        # drone; we subtract 1 g, since our first sample may come mid take-off.
        w, x, y, z = self._q
        up_x, up_y, up_z = 2 * (x * z - w * y), 2 * (w * x + y * z), w * w - x * x - y * y + z * z
        acc_z = (ax * up_x + ay * up_y + az * up_z) / GRAVITY - 1.0
        band = self.config.acc_deadband_g
        acc_z = 0.0 if abs(acc_z) < band else acc_z - math.copysign(band, acc_z)
        self._speed_z = (self._speed_z + acc_z * dt * GRAVITY) * self.config.velocity_leak
