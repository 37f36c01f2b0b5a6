"""The STM32's IMU front end: start-up gyro-bias calibration and the software low-pass.

What the firmware does between reading the BMI088 and handing samples to an estimator
(``src/hal/src/sensors_bmi088_bmp3xx.c``, ``src/utils/src/filter.c``):

1. **Gyro bias** (``processGyroBias``): every raw gyro sample goes into a circular buffer of
   ``SENSORS_NBR_OF_BIAS_SAMPLES`` = 512. Once the buffer is full and more than
   ``GYRO_MIN_BIAS_TIMEOUT_MS`` = 1 s has passed, the first sample at which every axis'
   variance over the buffer is below ``GYRO_VARIANCE_BASE`` = 100 LSB² (the drone is still)
   fixes the bias to the buffer mean, once. Until then the stabilizer does not run
   (``sensorsAreCalibrated``), which is our estimators' ``ready``.
2. **Low-pass** (``lpf2pApply``): a 2nd-order Butterworth biquad per axis, 80 Hz on the
   bias-corrected gyro (``GYRO_LPF_CUTOFF_FREQ``), 30 Hz on the accelerometer
   (``ACCEL_LPF_CUTOFF_FREQ``), sampled at ``SENSORS_READ_RATE_HZ`` = 1 kHz.

Units: rad/s and m/s² in ``body`` (x forward, y left, z up), as ``flight.messages.ImuReading``.
The firmware thresholds are in raw LSB of its ±2000 °/s range; they are converted once here.

Speed: :meth:`ImuFrontEnd.push` runs 1000 times per simulated second, so everything is plain
float arithmetic on attributes (a numpy op on a 3-vector costs more than the whole filter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flight.messages import ImuReading, Vec3

#: sensors_bmi088_bmp3xx.c SENSORS_BMI088_DEG_PER_LSB_CFG: (2·2000 °/s) / 65536 LSB, in rad/s.
GYRO_RAD_S_PER_LSB = math.radians(2.0 * 2000.0 / 65536.0)


def butterworth2_coefficients(sample_hz: float, cutoff_hz: float
                              ) -> tuple[float, float, float, float, float]:
    """(b0, b1, b2, a1, a2) of the firmware's ``lpf2pSetCutoffFreq`` (filter.c).

    The bilinear transform of the analogue 2nd-order Butterworth with the cutoff pre-warped,
    ``ω = tan(π·fc/fs)``; the difference equation is
    ``y[n] = b0·x[n] + b1·x[n−1] + b2·x[n−2] − a1·y[n−1] − a2·y[n−2]`` (a0 = 1).
    """
    if not 0.0 < cutoff_hz < sample_hz / 2.0:
        raise ValueError(f"cutoff must be in (0, Nyquist = {sample_hz / 2} Hz), got {cutoff_hz}")
    ohm = math.tan(math.pi * cutoff_hz / sample_hz)
    k = 2.0 * math.cos(math.pi / 4.0) * ohm  # √2·ω: the Butterworth damping term
    c = 1.0 + k + ohm * ohm
    b0 = ohm * ohm / c
    return b0, 2.0 * b0, b0, 2.0 * (ohm * ohm - 1.0) / c, (1.0 - k + ohm * ohm) / c


class LowPass3:
    """Three identical biquads, one per axis (the firmware's ``applyAxis3fLpf`` over three
    ``lpf2pData``), in direct form II as ``lpf2pApply``."""

    __slots__ = ("_a1", "_a2", "_b0", "_b1", "_b2",
                 "_x1", "_x2", "_y1", "_y2", "_z1", "_z2")

    def __init__(self, sample_hz: float, cutoff_hz: float) -> None:
        self._b0, self._b1, self._b2, self._a1, self._a2 = butterworth2_coefficients(
            sample_hz, cutoff_hz)
        self._x1 = self._x2 = self._y1 = self._y2 = self._z1 = self._z2 = 0.0

    def apply(self, x: float, y: float, z: float) -> Vec3:
        """Filter one sample per axis; returns the filtered (x, y, z)."""
        a1, a2 = self._a1, self._a2
        wx = x - self._x1 * a1 - self._x2 * a2
        wy = y - self._y1 * a1 - self._y2 * a2
        wz = z - self._z1 * a1 - self._z2 * a2
        if not math.isfinite(wx + wy + wz):
            # lpf2pApply: a non-finite input must not poison the delay line for good.
            wx = wx if math.isfinite(wx) else x
            wy = wy if math.isfinite(wy) else y
            wz = wz if math.isfinite(wz) else z
        b0, b1, b2 = self._b0, self._b1, self._b2
        out = (wx * b0 + self._x1 * b1 + self._x2 * b2,
               wy * b0 + self._y1 * b1 + self._y2 * b2,
               wz * b0 + self._z1 * b1 + self._z2 * b2)
        self._x2, self._x1 = self._x1, wx
        self._y2, self._y1 = self._y1, wy
        self._z2, self._z1 = self._z1, wz
        return out

    def reset(self, x: float, y: float, z: float) -> Vec3:
        """Settle the filter at the constant input (x, y, z) and filter it (``lpf2pReset``):
        starts without the step response from zero."""
        gain = self._b0 + self._b1 + self._b2  # 1 + a1 + a2: the delay line's DC gain
        self._x1 = self._x2 = x / gain
        self._y1 = self._y2 = y / gain
        self._z1 = self._z2 = z / gain
        return self.apply(x, y, z)


@dataclass(frozen=True)
class ImuFilterConfig:
    """Firmware constants of the IMU front end (sensors_bmi088_bmp3xx.c)."""

    #: SENSORS_READ_RATE_HZ: the IMU is read, calibrated and filtered at 1 kHz.
    rate_hz: float = 1000.0
    #: GYRO_LPF_CUTOFF_FREQ (Hz).
    gyro_cutoff_hz: float = 80.0
    #: ACCEL_LPF_CUTOFF_FREQ (Hz).
    accel_cutoff_hz: float = 30.0
    #: SENSORS_NBR_OF_BIAS_SAMPLES: the circular buffer the bias is averaged over.
    bias_samples: int = 512
    #: GYRO_VARIANCE_BASE = 100 LSB² per axis, in (rad/s)²: σ < 0.61 °/s means "still".
    bias_variance_threshold: float = 100.0 * GYRO_RAD_S_PER_LSB ** 2
    #: GYRO_MIN_BIAS_TIMEOUT_MS: no bias before 1 s (the firmware counts from boot, we from
    #: the first sample).
    bias_min_time_ns: int = 1_000_000_000

    def __post_init__(self) -> None:
        if self.bias_samples < 2:
            raise ValueError(f"bias_samples must be at least 2, got {self.bias_samples}")
        if not self.bias_variance_threshold > 0:
            raise ValueError("bias_variance_threshold must be positive")


class GyroBiasCalibration:
    """``processGyroBias``: the mean of the last ``bias_samples`` raw gyro samples, taken
    once when their per-axis variance says the drone is still (see the module docstring).

    The firmware recomputes mean and variance over the whole buffer at every sample; we
    keep running sums (add the new sample, drop the oldest), the same numbers in O(1).
    """

    __slots__ = ("_buffer", "_head", "_max_var", "_min_time_ns", "_n", "_sums", "_t0_ns",
                 "bias")

    def __init__(self, config: ImuFilterConfig = ImuFilterConfig()) -> None:
        self._n = config.bias_samples
        self._max_var = config.bias_variance_threshold
        self._min_time_ns = config.bias_min_time_ns
        self._buffer: list[Vec3] = []
        self._head = 0
        self._sums = [0.0] * 6  # Σx, Σy, Σz, Σx², Σy², Σz²
        self._t0_ns: int | None = None
        #: The gyro bias (rad/s, body) once found, else None.
        self.bias: Vec3 | None = None

    def add(self, t_ns: int, gx: float, gy: float, gz: float) -> bool:
        """Feed one raw gyro sample (rad/s); True once the bias is known."""
        if self.bias is not None:
            return True
        if self._t0_ns is None:
            self._t0_ns = t_ns
        s = self._sums
        buffer = self._buffer
        if len(buffer) < self._n:
            buffer.append((gx, gy, gz))
        else:
            ox, oy, oz = buffer[self._head]
            buffer[self._head] = (gx, gy, gz)
            self._head = (self._head + 1) % self._n
            s[0] -= ox
            s[1] -= oy
            s[2] -= oz
            s[3] -= ox * ox
            s[4] -= oy * oy
            s[5] -= oz * oz
        s[0] += gx
        s[1] += gy
        s[2] += gz
        s[3] += gx * gx
        s[4] += gy * gy
        s[5] += gz * gz
        if len(buffer) < self._n or t_ns - self._t0_ns <= self._min_time_ns:
            return False
        n = self._n
        mx, my, mz = s[0] / n, s[1] / n, s[2] / n
        limit = self._max_var
        if (s[3] / n - mx * mx < limit and s[4] / n - my * my < limit
                and s[5] / n - mz * mz < limit):
            self.bias = (mx, my, mz)
            self._buffer = []  # no longer needed
            return True
        return False


class ImuFrontEnd:
    """Bias calibration, then the low-pass filters: what the estimators are fed.

    After each :meth:`push` that returns True, ``gyro`` (rad/s, bias removed, 80 Hz low-pass)
    and ``accel`` (m/s², 30 Hz low-pass) hold the filtered sample, both in ``body``.
    """

    __slots__ = ("_accel_lpf", "_calibration", "_gyro_lpf", "_started", "accel", "gyro")

    def __init__(self, config: ImuFilterConfig = ImuFilterConfig()) -> None:
        self._calibration = GyroBiasCalibration(config)
        self._gyro_lpf = LowPass3(config.rate_hz, config.gyro_cutoff_hz)
        self._accel_lpf = LowPass3(config.rate_hz, config.accel_cutoff_hz)
        self._started = False
        self.gyro: Vec3 = (0.0, 0.0, 0.0)
        self.accel: Vec3 = (0.0, 0.0, 0.0)

    @property
    def calibrated(self) -> bool:
        return self._calibration.bias is not None

    @property
    def gyro_bias(self) -> Vec3 | None:
        """The start-up gyro bias (rad/s), None until found."""
        return self._calibration.bias

    def push(self, reading: ImuReading) -> bool:
        """Take one raw sample; True when ``gyro``/``accel`` hold a calibrated, filtered one."""
        gx, gy, gz = reading.gyro
        ax, ay, az = reading.accel
        if self._started:
            bx, by, bz = self._calibration.bias
            self.gyro = self._gyro_lpf.apply(gx - bx, gy - by, gz - bz)
            self.accel = self._accel_lpf.apply(ax, ay, az)
            return True
        if not self._calibration.add(reading.t_ns, gx, gy, gz):
            return False
        # The stabilizer starts here (sensorsAreCalibrated). The firmware's filters have
        # been running on the uncorrected gyro; we start them settled at the first
        # corrected sample instead, which avoids the step the bias subtraction would cause.
        bx, by, bz = self._calibration.bias
        self.gyro = self._gyro_lpf.reset(gx - bx, gy - by, gz - bz)
        self.accel = self._accel_lpf.reset(ax, ay, az)
        self._started = True
        return True
