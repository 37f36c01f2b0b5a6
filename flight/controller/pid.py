"""One PID loop, the firmware's ``pid.c`` in SI units.

Behaviour, as in ``pidUpdate`` of the Crazyflie firmware:

* fixed time step ``dt = 1 / rate_hz`` (the firmware never measures it);
* derivative on the MEASUREMENT, ``-(measurement - previous) / dt``: a setpoint step
  gives no derivative kick;
* the derivative may be low-passed by the firmware's ``lpf2p``, a 2nd-order Butterworth
  biquad (bilinear transform, direct form II) at ``gains.d_filter_hz``; 0 turns it off;
* the integral of the error is clamped to ±``integral_limit`` after each step (anti-windup
  by clamping the state, not by conditional integration: the firmware's ``iLimit``);
* the sum P + I + D + feed-forward is clamped to ±``output_limit``.

Units are the caller's: error in input units, integral in input units·s, output in the
gains' output units (``flight.controller.gains`` documents each loop's).
"""

from __future__ import annotations

import math

from flight.controller.gains import PidGains


class Pid:
    """PID on one axis, updated at ``rate_hz``. Pure floats: it runs six times per 500 Hz
    tick, so every gain and filter coefficient is unpacked into a slot."""

    __slots__ = ("gains", "_kp", "_ki", "_kd", "_dt", "_rate", "_i_limit", "_out_limit",
                 "_filtered", "_b0", "_a1", "_a2", "_w1", "_w2", "_integral", "_previous")

    def __init__(self, gains: PidGains, rate_hz: float) -> None:
        if rate_hz <= 0.0:
            raise ValueError("rate_hz must be positive")
        if gains.integral_limit < 0.0 or gains.output_limit < 0.0:
            raise ValueError("limits must be non-negative")
        cutoff = gains.d_filter_hz
        if cutoff < 0.0 or cutoff >= rate_hz / 2.0:
            raise ValueError(f"d_filter_hz {cutoff} must lie in [0, {rate_hz / 2.0}) "
                             "(0 = off, below Nyquist)")
        self.gains = gains
        self._kp, self._ki, self._kd = gains.kp, gains.ki, gains.kd
        self._dt = 1.0 / rate_hz
        self._rate = rate_hz
        self._i_limit = gains.integral_limit
        self._out_limit = gains.output_limit
        self._filtered = cutoff > 0.0
        self._b0 = self._a1 = self._a2 = 0.0
        if self._filtered:
            # Butterworth (Q = 1/√2) prototype, prewarped: ω = tan(π fc / fs).
            w = math.tan(math.pi * cutoff / rate_hz)
            k = math.sqrt(2.0) * w
            c = 1.0 + k + w * w
            self._b0 = w * w / c          # b1 = 2·b0, b2 = b0: unity gain at DC
            self._a1 = 2.0 * (w * w - 1.0) / c
            self._a2 = (1.0 - k + w * w) / c
        self._w1 = self._w2 = 0.0
        self._integral = 0.0
        self._previous: float | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the integral, the D filter's state and the last measurement: the next
        update has no derivative term (like the firmware's ``pidReset(pid, actual)``,
        which primes the previous measurement with the current one)."""
        self._integral = 0.0
        self._w1 = self._w2 = 0.0
        self._previous = None

    @property
    def integral(self) -> float:
        """∫ error dt after the last update, clamped (input units · s)."""
        return self._integral

    def update(self, setpoint: float, measurement: float, *,
               feedforward: float = 0.0) -> float:
        """One step: the clamped P + I + D + ``feedforward`` (output units). The
        feed-forward is added before the output clamp, as the firmware's ``kff`` term."""
        error = setpoint - measurement
        integral = self._integral + error * self._dt
        limit = self._i_limit
        if integral > limit:
            integral = limit
        elif integral < -limit:
            integral = -limit
        self._integral = integral

        previous = self._previous
        self._previous = measurement
        deriv = 0.0 if previous is None else (previous - measurement) * self._rate
        if self._filtered:
            w0 = deriv - self._a1 * self._w1 - self._a2 * self._w2
            deriv = self._b0 * (w0 + 2.0 * self._w1 + self._w2)
            self._w2 = self._w1
            self._w1 = w0

        out = self._kp * error + self._ki * integral + self._kd * deriv + feedforward
        limit = self._out_limit
        if out > limit:
            return limit
        if out < -limit:
            return -limit
        return out
