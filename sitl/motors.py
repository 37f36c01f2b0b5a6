"""The four brushed motors of a Crazyflie 2.1 with stock propellers: PWM in, thrust out.

Numbering and layout follow the firmware (docs/reference.md §4): M1 front-right, M2 back-right,
M3 back-left, M4 front-left, in ``body`` (x forward, y left, z up).

Spin directions. Seen from above, M1 and M3 turn counter-clockwise, M2 and M4 clockwise
(CrazyS ``crazyflie2.xacro``: front-right "ccw", back-right "cw", ...). A rotor driven
counter-clockwise pushes the body clockwise, so raising M1 and M3 yaws the drone
clockwise (negative yaw, ``world`` z up). That is what the firmware expects:

- its force/torque mixer (``power_distribution_quadrotor.c``) raises M2 and M4 for a
  positive (counter-clockwise) torque about z;
- its legacy mixer, m1 = T - r + p + y, m2 = T - r - p - y, m3 = T + r - p + y,
  m4 = T + r + p - y, raises M1 and M3 for +y, and ``controller_pid.c`` therefore
  negates the yaw-rate PID output (``control->yaw = -control->yaw``) before mixing.
  A positive *mixer* y yaws clockwise; a positive yaw-rate *demand* yaws
  counter-clockwise once the controller has negated it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

PWM_MAX = 65535  # 16-bit motor command (firmware motorsSetRatio)

# +1: the rotor turns counter-clockwise seen from above (about +z of ``body``); M1..M4.
SPIN_CCW: tuple[int, int, int, int] = (1, -1, 1, -1)


@dataclass(frozen=True, slots=True)
class MotorParams:
    """One motor + propeller. Thrust F(p) = a·p² + b·p + c newtons, p the PWM 0..65535."""

    thrust_a: float = 2.130295e-11   # N per PWM²  (Förster 2015, via docs/reference.md §4)
    thrust_b: float = 1.032633e-6    # N per PWM
    thrust_c: float = 5.48456e-4     # N
    tau_up_s: float = 0.0125         # thrust time constant, rising (CrazyS)
    tau_down_s: float = 0.025        # thrust time constant, falling (CrazyS)
    torque_per_thrust_m: float = 0.006993  # yaw drag torque / thrust (firmware THRUST2TORQUE)

    def __post_init__(self) -> None:
        if self.thrust_a <= 0.0 or self.thrust_b < 0.0:
            raise ValueError("thrust curve must rise with PWM (thrust_a > 0, thrust_b >= 0)")
        if self.tau_up_s <= 0.0 or self.tau_down_s <= 0.0:
            raise ValueError("motor time constants must be positive")


class Motors:
    """Four motors with a first-order lag on thrust, stepped at a fixed ``dt_s``.

    Each step holds the commanded PWM constant over dt (as the firmware's timer does) and
    moves each thrust towards its steady-state value with the exact solution of
    dT/dt = (F(p) - T)/tau over dt, tau = ``tau_up_s`` while the thrust rises and
    ``tau_down_s`` while it falls (the direction cannot change within a step).

    PWM 0 gives 0 N: the Förster curve has an offset c = 0.55 mN at p = 0, but a motor
    that is not driven does not spin. For 1 <= p <= 65535 the curve applies as fitted;
    commands outside 0..65535 are clipped, as the 16-bit timer would.
    """

    def __init__(self, params: MotorParams = MotorParams(), dt_s: float = 0.001) -> None:
        if dt_s <= 0.0:
            raise ValueError("dt_s must be positive")
        self.params = params
        self.dt_s = dt_s
        self._decay_up = math.exp(-dt_s / params.tau_up_s)
        self._decay_down = math.exp(-dt_s / params.tau_down_s)
        self._curve = (params.thrust_a, params.thrust_b, params.thrust_c)
        # Signed yaw torque per newton of each rotor about body z (up), m: reaction to
        # the drag torque, opposite to the rotor's spin.
        self.yaw_arm_m: tuple[float, float, float, float] = tuple(  # type: ignore[assignment]
            -s * params.torque_per_thrust_m for s in SPIN_CCW)
        self._pwm: tuple[int, ...] = (0, 0, 0, 0)     # the command the targets are for
        self._target = (0.0, 0.0, 0.0, 0.0)            # steady thrust of that command (N)
        self._thrust = [0.0, 0.0, 0.0, 0.0]

    def steady_thrust(self, pwm: float) -> float:
        """Thrust (N) one motor settles at for a constant PWM."""
        if pwm <= 0:
            return 0.0
        a, b, c = self._curve
        p = min(pwm, PWM_MAX)
        return (a * p + b) * p + c

    def _steady_targets(self, pwm: Sequence[int]) -> tuple[float, float, float, float]:
        """``steady_thrust`` of M1..M4 in one call: at the 500 Hz mixer the command changes
        every other step, and four method calls cost more than their arithmetic. The
        same expression as ``steady_thrust``, so the same floats."""
        a, b, c = self._curve
        p1, p2, p3, p4 = pwm
        # min() only above full scale, which a mixed command never reaches.
        if p1 > PWM_MAX or p2 > PWM_MAX or p3 > PWM_MAX or p4 > PWM_MAX:
            p1, p2, p3, p4 = (min(p, PWM_MAX) for p in pwm)
        return ((a * p1 + b) * p1 + c if p1 > 0 else 0.0,
                (a * p2 + b) * p2 + c if p2 > 0 else 0.0,
                (a * p3 + b) * p3 + c if p3 > 0 else 0.0,
                (a * p4 + b) * p4 + c if p4 > 0 else 0.0)

    def pwm_for_thrust(self, thrust_n: float) -> int:
        """Nearest PWM whose steady thrust is ``thrust_n`` (N), clipped to 1..65535."""
        prm = self.params
        disc = prm.thrust_b * prm.thrust_b + 4.0 * prm.thrust_a * (thrust_n - prm.thrust_c)
        p = (math.sqrt(max(disc, 0.0)) - prm.thrust_b) / (2.0 * prm.thrust_a)
        return min(max(round(p), 1), PWM_MAX)

    @property
    def thrust(self) -> tuple[float, float, float, float]:
        """Current thrust (N) of M1..M4."""
        t = self._thrust
        return (t[0], t[1], t[2], t[3])

    def yaw_torque(self) -> float:
        """Reaction torque (N·m) of the four rotors about body z (up)."""
        a, t = self.yaw_arm_m, self._thrust
        return a[0] * t[0] + a[1] * t[1] + a[2] * t[2] + a[3] * t[3]

    def reset(self, pwm: Sequence[int] = (0, 0, 0, 0)) -> None:
        """Put every motor at the steady state of ``pwm`` at once (e.g. start in hover)."""
        self._pwm = tuple(pwm)
        self._target = tuple(self.steady_thrust(p) for p in pwm)
        self._thrust = list(self._target)

    def step(self, pwm: Sequence[int]) -> list[float]:
        """Advance dt with PWM M1..M4 held; return the thrusts (N) at the end of the step.

        The returned list is the motors' own state: read it, do not keep or change it.
        """
        # Hot path (1 kHz), unrolled over the four motors: the thrust curve is only
        # evaluated when the command changes (every other step at the 500 Hz mixer).
        if pwm != self._pwm:
            self._pwm = tuple(pwm)
            self._target = self._steady_targets(pwm)
        f1, f2, f3, f4 = self._target
        thrust = self._thrust
        t1, t2, t3, t4 = thrust
        up, down = self._decay_up, self._decay_down
        # A thrust converges to exactly its target after a few hundred steps, after which
        # it stops changing and the airframe stops writing it to JSBSim.
        if t1 != f1:
            thrust[0] = f1 + (t1 - f1) * (up if f1 > t1 else down)
        if t2 != f2:
            thrust[1] = f2 + (t2 - f2) * (up if f2 > t2 else down)
        if t3 != f3:
            thrust[2] = f3 + (t3 - f3) * (up if f3 > t3 else down)
        if t4 != f4:
            thrust[3] = f4 + (t4 - f4) * (up if f4 > t4 else down)
        return thrust
