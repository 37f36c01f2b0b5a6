"""The firmware's legacy power distribution (``power_distribution_quadrotor.c``,
``powerDistributionLegacy`` + ``powerDistributionCap``): ``Control`` → four motor PWMs.

Motors (docs/reference.md §4): M1 front-right, M2 back-right, M3 back-left, M4 front-left. With
r = roll/2 and p = pitch/2 (truncated toward zero: the firmware stores them as int16)::

    m1 = T − r + p + y      m2 = T − r − p − y
    m3 = T + r − p + y      m4 = T + r + p − y

so +roll raises the left motors (right side down), +pitch raises the front motors (nose
up) and +yaw raises M1 and M3, which spin counter-clockwise: the body yaws clockwise
(``sitl/motors.py``). Saturation, as ``powerDistributionCap``: when the largest motor
exceeds 65535 the excess is subtracted from all four, which keeps the roll/pitch/yaw
differences and gives up thrust; then each motor is raised to at least the idle thrust
(firmware ``CONFIG_MOTORS_DEFAULT_IDLE_THRUST``, 0 by default, so negative values become
0). A thrust of 0 means disarmed: all four motors off, idle thrust or not (the firmware
stops the motors when not armed). Battery-voltage compensation is not modelled.
"""

from __future__ import annotations

from flight.messages import Control, MotorCommand

PWM_MAX = 65535          # 16-bit motor command (power_distribution_quadrotor.c: UINT16_MAX)
IDLE_THRUST = 0          # firmware default CONFIG_MOTORS_DEFAULT_IDLE_THRUST
_INT16_MAX = 32767       # control_t roll/pitch/yaw are int16 (±INT16_MAX, controller_pid.c)
_OFF = MotorCommand((0, 0, 0, 0))


def _int16(value: float) -> int:
    """Truncate toward zero and saturate to ±32767, as the firmware's int16 casts."""
    v = int(value)
    return _INT16_MAX if v > _INT16_MAX else -_INT16_MAX if v < -_INT16_MAX else v


def mix(control: Control, idle_thrust: int = IDLE_THRUST) -> MotorCommand:
    """PWM 0..65535 for M1..M4; ``idle_thrust`` is the floor of a spinning motor."""
    thrust = int(control.thrust)
    if thrust <= 0:
        return _OFF
    # Written for the 500 Hz loop (builtins like max() cost more than the arithmetic):
    # the int16 saturation checked once for all three, the halving in integers.
    roll, pitch, y = int(control.roll), int(control.pitch), int(control.yaw)
    if not (-_INT16_MAX <= roll <= _INT16_MAX and -_INT16_MAX <= pitch <= _INT16_MAX
            and -_INT16_MAX <= y <= _INT16_MAX):
        roll, pitch, y = _int16(roll), _int16(pitch), _int16(y)
    # int16_t r = control->roll / 2.0f: halved, truncated toward zero.
    r = roll >> 1 if roll >= 0 else -(-roll >> 1)
    p = pitch >> 1 if pitch >= 0 else -(-pitch >> 1)
    m1 = thrust - r + p + y
    m2 = thrust - r - p - y
    m3 = thrust + r - p + y
    m4 = thrust + r + p - y
    if m1 > PWM_MAX or m2 > PWM_MAX or m3 > PWM_MAX or m4 > PWM_MAX:
        excess = max(m1, m2, m3, m4) - PWM_MAX
        m1 -= excess
        m2 -= excess
        m3 -= excess
        m4 -= excess
    lo = idle_thrust
    return MotorCommand((m1 if m1 > lo else lo, m2 if m2 > lo else lo,
                         m3 if m3 > lo else lo, m4 if m4 > lo else lo))
