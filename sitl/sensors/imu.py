"""BMI088-like IMU of the Crazyflie 2.1: ground-truth inertial quantities → raw samples.

Frames and units: input and output are in ``body`` (x forward, y left, z up), gyro in
rad/s, accelerometer in m/s² of specific force (+9.81 on z at rest, level). The firmware
works in °/s and g; converting is ``flight/``'s job, as scaling raw LSBs is the STM32's.

Model, per axis, at each sample k (period dt = 1/rate_hz):

    measured = saturate(true + b_k + n_k)
    n_k ~ N(0, (density·√rate)²)                         white noise
    b_0 ~ N(0, initial_std²), b_{k+1} = b_k + N(0, (random_walk·√dt)²)   bias random walk

so Var(b_k) = initial_std² + random_walk²·k·dt grows linearly with time.

What is deliberately *not* here:

- The firmware's software low-pass filters (2nd-order Butterworth, 80 Hz gyro, 30 Hz
  accel: ``GYRO_LPF_CUTOFF_FREQ`` / ``ACCEL_LPF_CUTOFF_FREQ`` in the firmware's
  ``sensors_bmi088_bmp3xx.c``) run on the STM32 after it reads the chip, so they belong
  to ``flight/``. The samples here are what the STM32 reads over the bus.
- The BMI088's on-chip digital filter (the firmware configures the gyro at 1 kHz ODR /
  116 Hz bandwidth, the accelerometer at 1600 Hz ODR / OSR4) and the 16-bit quantisation
  (0.061 °/s and 0.73 mg per LSB at these ranges, far below the per-sample noise of
  0.44 °/s and 6 mg): both are second-order next to the white noise modelled here.
- The firmware's start-up gyro-bias calibration (``processGyroBias``): the drone sits
  still and the STM32 averages; that is ``flight/``'s, and it is why the initial gyro bias
  here is the datasheet's large turn-on offset rather than a calibrated residual.

Speed: ``sample`` runs 1000 times per simulated second, so it does plain float arithmetic
on Python tuples. The noise of 1024 samples is drawn and summed in one numpy call and
handed out row by row: ≈1.2 µs per sample in all, where numpy ops on 3-element arrays
cost ≈6 µs before any bias walk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight.messages import ImuReading
from scene.truth import Inertial

#: The datasheet's "g" (ISO 80000-3 standard gravity), m/s².
STANDARD_GRAVITY_M_S2 = 9.80665
#: Samples whose noise is drawn at once; a power of two near 1 s of samples amortises the
#: numpy call overhead without holding much memory (1024 × 12 floats).
_BLOCK_SAMPLES = 1024


@dataclass(frozen=True, slots=True)
class ImuConfig:
    """BMI088 noise and limits as configured on the Crazyflie 2.1.

    Sources: Bosch BMI088 datasheet (BST-BMI088-DS001, electrical characteristics tables);
    Crazyflie firmware ``src/hal/src/sensors_bmi088_bmp3xx.c`` for rate and ranges.
    """

    #: Output rate (Hz): firmware ``SENSORS_READ_RATE_HZ`` = 1000, gyro ODR 1 kHz.
    rate_hz: float = 1000.0
    #: Gyro rate-noise density (°/s/√Hz): datasheet 0.014 typ (consistent with its
    #: 0.1 °/s rms at 47 Hz bandwidth).
    gyro_noise_density_dps_rthz: float = 0.014
    #: Accelerometer noise density (µg/√Hz): the datasheet gives 160 (x, y) and 190 (z);
    #: 190 on every axis, since no lower figure is stated for the ±24 g range used here.
    accel_noise_density_ug_rthz: float = 190.0
    #: Gyro bias random walk (°/s per √s, i.e. °/s²/√Hz). Not in the datasheet; derived
    #: from its offset drift 0.015 °/s/K over an assumed 3 K warm-up in 300 s of flight:
    #: 0.045 °/s / √300 s = 2.6e-3 (= 4.5e-5 rad/s²/√Hz, the order of RotorS/PX4 SITL's
    #: MEMS default 3.9e-5).
    gyro_bias_random_walk_dps_rts: float = 2.6e-3
    #: Accelerometer bias random walk (mg per √s). Same derivation from the datasheet's
    #: offset drift 0.2 mg/K: 0.6 mg / √300 s = 0.035 (= 3.4e-4 m/s³/√Hz).
    accel_bias_random_walk_mg_rts: float = 0.035
    #: 1-σ turn-on gyro bias per axis (°/s): datasheet zero-rate offset ±1 typ.
    gyro_initial_bias_std_dps: float = 1.0
    #: 1-σ turn-on accelerometer bias per axis (mg): datasheet zero-g offset 20 typ.
    accel_initial_bias_std_mg: float = 20.0
    #: Gyro full scale (°/s): firmware ``BMI088_GYRO_RANGE_2000_DPS``.
    gyro_range_dps: float = 2000.0
    #: Accelerometer full scale (g): firmware ``BMI088_ACCEL_RANGE_24G``.
    accel_range_g: float = 24.0

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        for name in ("gyro_noise_density_dps_rthz", "accel_noise_density_ug_rthz",
                     "gyro_bias_random_walk_dps_rts", "accel_bias_random_walk_mg_rts",
                     "gyro_initial_bias_std_dps", "accel_initial_bias_std_mg"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative, got {getattr(self, name)}")
        for name in ("gyro_range_dps", "accel_range_g"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")

    @property
    def gyro_noise_std_rad_s(self) -> float:
        """Per-sample white-noise std of the gyro (rad/s): density·√rate."""
        return math.radians(self.gyro_noise_density_dps_rthz) * math.sqrt(self.rate_hz)

    @property
    def accel_noise_std_m_s2(self) -> float:
        """Per-sample white-noise std of the accelerometer (m/s²): density·√rate."""
        return (self.accel_noise_density_ug_rthz * 1e-6 * STANDARD_GRAVITY_M_S2
                * math.sqrt(self.rate_hz))

    @property
    def gyro_bias_step_std_rad_s(self) -> float:
        """Std of one sample's gyro-bias increment (rad/s): random_walk·√dt."""
        return math.radians(self.gyro_bias_random_walk_dps_rts) / math.sqrt(self.rate_hz)

    @property
    def accel_bias_step_std_m_s2(self) -> float:
        """Std of one sample's accelerometer-bias increment (m/s²): random_walk·√dt."""
        return (self.accel_bias_random_walk_mg_rts * 1e-3 * STANDARD_GRAVITY_M_S2
                / math.sqrt(self.rate_hz))


#: One raw IMU reading, in ``body`` (FLU), unfiltered — what the STM32 reads over the bus,
#: so it is ``flight.messages.ImuReading`` itself (``t_ns`` the simulated time of the
#: sample, ``gyro`` rad/s about body x, y, z, ``accel`` m/s² of specific force): the world
#: hands each sample to the STM32 as it is, with no copy per sample at 1 kHz.
ImuSample = ImuReading


class Imu:
    """A BMI088 with its own noise stream; call :meth:`sample` once per 1/``rate_hz``.

    The bias walks one step per call, so the configured random walk holds only when the
    caller samples at ``config.rate_hz`` (the lockstep clock does). All randomness comes
    from ``rng``: the same seed gives the same samples.
    """

    __slots__ = ("_accel_limit", "_bias", "_gyro_limit", "_next", "_rng", "_rows", "_scale")

    def __init__(self, config: ImuConfig, rng: np.random.Generator) -> None:
        self._rng = rng
        gyro_init = math.radians(config.gyro_initial_bias_std_dps)
        accel_init = config.accel_initial_bias_std_mg * 1e-3 * STANDARD_GRAVITY_M_S2
        self._bias = rng.standard_normal(6) * np.array([gyro_init] * 3 + [accel_init] * 3)
        # Columns of a noise block: gyro white x,y,z, accel white x,y,z, then the
        # per-sample bias increments in the same order.
        self._scale = np.array([config.gyro_noise_std_rad_s] * 3
                               + [config.accel_noise_std_m_s2] * 3
                               + [config.gyro_bias_step_std_rad_s] * 3
                               + [config.accel_bias_step_std_m_s2] * 3)
        self._rows: list[list[float]] = []
        self._next = 0
        self._gyro_limit = math.radians(config.gyro_range_dps)
        self._accel_limit = config.accel_range_g * STANDARD_GRAVITY_M_S2

    def _refill(self) -> None:
        """Draw the total error (white + bias) of the next block of samples."""
        draws = self._rng.standard_normal((_BLOCK_SAMPLES, 12)) * self._scale
        steps = draws[:, 6:]
        walked = np.cumsum(steps, axis=0)
        # Sample k carries the bias after k steps, so the first sample has the turn-on bias.
        bias = self._bias + (walked - steps)
        self._bias = self._bias + walked[-1]
        self._rows = (draws[:, :6] + bias).tolist()
        self._next = 0

    def sample(self, t_ns: int, inertial: Inertial) -> ImuSample:
        """The reading at ``t_ns`` of the true body rates and specific force."""
        if self._next == len(self._rows):
            self._refill()
        e = self._rows[self._next]
        self._next += 1
        p, q, r = inertial.body_rates
        fx, fy, fz = inertial.specific_force
        gx = p + e[0]
        gy = q + e[1]
        gz = r + e[2]
        ax = fx + e[3]
        ay = fy + e[4]
        az = fz + e[5]
        # The ADC clips at full scale. Chained comparisons first: clipping is rare, and
        # six min/max calls would double the cost of every sample.
        lim = self._gyro_limit
        if not (-lim < gx < lim and -lim < gy < lim and -lim < gz < lim):
            gx = min(max(gx, -lim), lim)
            gy = min(max(gy, -lim), lim)
            gz = min(max(gz, -lim), lim)
        lim = self._accel_limit
        if not (-lim < ax < lim and -lim < ay < lim and -lim < az < lim):
            ax = min(max(ax, -lim), lim)
            ay = min(max(ay, -lim), lim)
            az = min(max(az, -lim), lim)
        return ImuSample(t_ns, (gx, gy, gz), (ax, ay, az))
