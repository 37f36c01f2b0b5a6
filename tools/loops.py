"""Loop analysis of the cascaded PID at hover: margins and step responses per loop.

Every loop is linearised about hover and opened at its own actuator input, with the
inner loops closed (the standard cascaded design): rate → attitude → velocity →
position for roll and pitch, rate → attitude for yaw, velocity → position for z.
The roll and pitch axes' velocity and position rows are the y and x translations they
drive. Run ``python -m tools.loops`` (``--help``); the command is ``tools.loops_cli``.

Model (SI, rad; "raw" = the mixer's int16 / 0..65535 units of ``flight.messages.Control``):

* Motor gain k = dF/dPWM = 2·a·p + b (N per PWM) of the ``sitl.motors`` thrust curve at
  the hover PWM p of the configured mass (each motor carries m·g/4).
* Mixer → torque (legacy mixer, docs/reference.md §4, motors at (±d, ±d), d = arm/√2): a roll
  command R moves M1, M2 by −R/2 and M3, M4 by +R/2, so Δτx = Σ yᵢ·ΔFᵢ = 2·d·k·R;
  pitch likewise gives |Δτy| = 2·d·k per raw unit (the firmware's nose-up-positive pitch
  makes the sign negative in ``body``); yaw: every motor moves ±Y with torque/thrust
  c = 0.006993 m, |Δτz| = 4·c·k·Y (the firmware negates the yaw PID output before
  the mixer); thrust: ΔFz = 4·k per raw unit. Signs only decide which way the loop is
  closed; the firmware closes each one negatively, so only magnitudes enter here.
* Motor: first-order lag with τ = mean of ``tau_up_s`` and ``tau_down_s`` (18.75 ms): a
  small oscillation about hover rises half the time and falls half the time.
* Rigid body: rate = torque/(J·s); attitude = rate/s; horizontal velocity = g·tilt/s
  (small angles, |a| = g per rad for roll and pitch alike); vertical velocity =
  ΔFz/(m·s). Drag, ground effect and estimator dynamics are left out (perfect state
  estimates), which makes the outer loops' margins optimistic.
* Sampling: a sample-and-hold acts as a delay of half a sample, approximated by a Padé
  rational (order ``LoopModel.pade_order``): 1 ms at the 500 Hz motor command of the
  rate loops (hence inside every roll, pitch and yaw loop); 5 ms where velocity x/y
  hands its 100 Hz tilt command to the attitude loop; 5 ms alone on z, whose thrust
  command changes only at 100 Hz. The attitude loop runs in the same 500 Hz tick as the
  rate loop and the position loop in the same 100 Hz tick as velocity: no extra hold.
* Gyro: the firmware's 80 Hz 2nd-order Butterworth low-pass (docs/reference.md §5) in the
  rate loops' feedback path.
* PID: kp + ki/s + kd·D(s), derivative on the measurement (docs/reference.md §5), so a setpoint
  step passes only kp + ki/s; the loop transfer function is the same either way.
  D(s) = s/(1 + s·dt/2)·F(s): the firmware's backward difference at the loop's dt has
  the phase lag ω·dt/2 of that first-order term, and F is the optional Butterworth
  low-pass on D (rate loops: ``ControllerGains.rate_d_filter_hz``; others: the loop's
  ``PidGains.d_filter_hz``; 0 = none; order ``LoopModel.d_filter_order``, 2 as the
  firmware's ``lpf2p``). Integrals are included; integral and output limits and the
  thrust floor are not (small signals).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import control as ct
import numpy as np
from scipy.optimize import brentq

from flight.controller.gains import ControllerGains, PidGains
from sitl import units
from sitl.airframe import AirframeParams
from sitl.motors import Motors

G0 = units.G0_M_S2          # m/s², standard gravity, as the SITL world uses
GYRO_LPF_HZ = 80.0          # docs/reference.md §5: BMI088 gyro software low-pass, 2nd order
# Frequency grid for the margins (rad/s): 1e-3 lies well below every integral corner
# (the slowest, velocity x/y ki/kp = 0.04 rad/s) and 1e5 above every Padé pole.
_W = np.logspace(-3.0, 5.0, 4001)
# A closed-loop pole is unstable at or right of this real part (1/s): integrators that
# cancel numerically leave ~1e-9 residues.
_STABLE_EPS = 1e-7

# Both frozen, so safe to share as defaults.
DEFAULT_GAINS = ControllerGains()
DEFAULT_AIRFRAME = AirframeParams()

AXES = ("roll", "pitch", "yaw", "z")


@dataclass(frozen=True)
class HoverPlant:
    """Small-signal hover plant derived from the airframe (SI). The hover PWM is rounded
    to an integer, as ``sitl.motors.Motors.pwm_for_thrust`` (and the SITL) does."""

    hover_pwm: float
    motor_gain_n: float              # dF/dPWM of one motor at hover, N per PWM
    roll_torque_nm: float            # |Δτx| per raw roll command, N·m
    pitch_torque_nm: float           # |Δτy| per raw pitch command, N·m
    yaw_torque_nm: float             # |Δτz| per raw yaw command, N·m
    thrust_n: float                  # ΔFz per raw thrust unit, N
    inertia_kgm2: tuple[float, float, float]
    mass_kg: float
    motor_tau_s: float

    @classmethod
    def from_airframe(cls, params: AirframeParams = DEFAULT_AIRFRAME) -> HoverPlant:
        mp = params.motors
        pwm = Motors(mp).pwm_for_thrust(params.mass_kg * G0 / 4.0)
        k = 2.0 * mp.thrust_a * pwm + mp.thrust_b
        d = params.arm_m / math.sqrt(2.0)
        return cls(hover_pwm=pwm, motor_gain_n=k, roll_torque_nm=2.0 * d * k,
                   pitch_torque_nm=2.0 * d * k,
                   yaw_torque_nm=4.0 * mp.torque_per_thrust_m * k, thrust_n=4.0 * k,
                   inertia_kgm2=params.inertia_kgm2, mass_kg=params.mass_kg,
                   motor_tau_s=0.5 * (mp.tau_up_s + mp.tau_down_s))


@dataclass(frozen=True)
class LoopModel:
    """The non-airframe elements: filters and delays."""

    gyro_lpf_hz: float = GYRO_LPF_HZ   # 0 = no gyro filter
    d_filter_order: int = 2            # Butterworth order of the D-term low-pass
    pade_order: int = 2                # accurate in phase to ~1° up to ω·delay ≈ 1.5
    extra_delay_s: float = 0.0         # more transport delay before the motors


@dataclass(frozen=True)
class Margins:
    """Stability margins of an open loop L(jω). ``gain_margin_db`` is +inf where the
    phase never reaches −180°; ``crossover_rad_s`` is NaN where |L| never crosses 1."""

    crossover_rad_s: float
    gain_margin_db: float
    phase_margin_deg: float


@dataclass(frozen=True)
class Loop:
    """One loop: its open loop at the actuator input and its closed loop from setpoint
    to the true output, inner loops closed."""

    axis: str
    loop: str
    open_loop: ct.StateSpace
    closed_loop: ct.StateSpace


@dataclass(frozen=True)
class LoopResult:
    """What the command prints for one loop. Step figures are NaN for an unstable loop;
    with ``inner_stable`` False an inner loop is unstable and the margins mean nothing."""

    axis: str
    loop: str
    crossover_rad_s: float
    crossover_hz: float
    gain_margin_db: float
    phase_margin_deg: float
    rise_time_s: float
    overshoot_pct: float
    stable: bool
    inner_stable: bool

    @property
    def ok(self) -> bool:
        """Closed loop stable with positive gain and phase margins."""
        return self.stable and self.gain_margin_db > 0.0 and self.phase_margin_deg > 0.0

    def as_dict(self) -> dict[str, float | str | bool | None]:
        """JSON-ready: infinite or undefined numbers become None."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}


def _tf(num: Sequence[float], den: Sequence[float]) -> ct.StateSpace:
    return ct.ss(ct.tf(list(num), list(den)))


def pade_delay(delay_s: float, order: int) -> ct.StateSpace:
    """Padé approximant of e^(−s·delay) (unity gain for a zero delay)."""
    num, den = ct.pade(delay_s, order)
    return _tf(num, den)


def butterworth(cutoff_hz: float, order: int) -> ct.StateSpace:
    """Unity-DC Butterworth low-pass of order 1 or 2; a zero cutoff means none."""
    if cutoff_hz <= 0.0:
        return _tf([1.0], [1.0])
    w = 2.0 * math.pi * cutoff_hz
    if order == 1:
        return _tf([w], [1.0, w])
    if order == 2:
        return _tf([w * w], [1.0, math.sqrt(2.0) * w, w * w])
    raise ValueError(f"Butterworth order {order} not modelled (1 or 2)")


def _pi(pid: PidGains) -> ct.StateSpace:
    # Without ki, a plain gain: kp·s/s would leave a cancelling pole at 0 in the model.
    if pid.ki == 0.0:
        return _tf([pid.kp], [1.0])
    return _tf([pid.kp, pid.ki], [1.0, 0.0])


def _derivative(pid: PidGains, dt_s: float, filter_hz: float,
                model: LoopModel) -> ct.StateSpace:
    """kd·s/(1 + s·dt/2)·F(s): backward difference at dt, then the optional low-pass."""
    return _tf([pid.kd, 0.0], [dt_s / 2.0, 1.0]) * butterworth(filter_hz, model.d_filter_order)


def close_pid(plant: ct.StateSpace, pid: PidGains, dt_s: float, d_filter_hz: float,
              model: LoopModel, sensor: ct.StateSpace | None = None) -> tuple[ct.StateSpace,
                                                                            ct.StateSpace]:
    """Open loop L = C·P·H and closed loop y/r = (kp + ki/s)·P/(1 + L), D on measurement.

    Realised as the D-term loop first, then the PI loop around it, so the one integrator
    serves both setpoint and measurement (a series realisation would leave an
    uncancelled pole at 0 in the closed loop).
    """
    h = sensor if sensor is not None else _tf([1.0], [1.0])
    pi = _pi(pid)
    if pid.kd == 0.0:
        return pi * plant * h, ct.feedback(pi * plant, h)
    d = _derivative(pid, dt_s, d_filter_hz, model)
    inner = ct.feedback(plant, d * h)
    return (pi + d) * plant * h, ct.feedback(pi * inner, h)


def _crossings(f: Callable[[float], float], values: np.ndarray) -> list[float]:
    """Frequencies (rad/s) where f(log ω), sampled as ``values`` on the grid, changes sign."""
    logw = np.log(_W)
    roots = []
    for i in np.nonzero(np.signbit(values[:-1]) != np.signbit(values[1:]))[0]:
        lo, hi = logw[i], logw[i + 1]
        f_lo, f_hi = f(lo), f(hi)
        if f_lo * f_hi > 0.0:
            # The grid's sign change was within rounding of a grid point (e.g. |L| = 1
            # at exactly ω = 10): python-control's scalar and array paths round apart.
            roots.append(math.exp(lo if abs(f_lo) < abs(f_hi) else hi))
        else:
            roots.append(math.exp(brentq(f, lo, hi, xtol=1e-12)))
    return roots


def margins(open_loop: ct.LTI) -> Margins:
    """Gain crossover, gain margin and phase margin of a SISO loop, without phase
    unwrapping (so no branch of arg L can be picked wrongly).

    Phase margin = arg(−L(jω_c)) at |L| = 1, in (−180°, 180°]; the worst (smallest) of
    several crossovers and its frequency are reported. Gain margin = −20·log10|L| where
    L(jω) is real and negative; of several, the one closest to 0 dB (as python-control's
    ``stability_margins``). Both sought on ω = 1e-3 … 1e5 rad/s.
    """
    def response(logw: float) -> complex:
        return complex(np.asarray(open_loop(1j * math.exp(logw))))

    lw = np.asarray(open_loop(1j * _W))
    gain_x = _crossings(lambda x: math.log(abs(response(x))), np.log(np.abs(lw)))
    phase_x = [w for w in _crossings(lambda x: response(x).imag, lw.imag)
               if response(math.log(w)).real < 0.0]

    pm, wc = math.inf, math.nan
    for w in gain_x:
        p = math.degrees(np.angle(-response(math.log(w))))
        if p < pm:
            pm, wc = p, w
    gms = [-20.0 * math.log10(abs(response(math.log(w)))) for w in phase_x]
    gm = min(gms, key=abs) if gms else math.inf
    return Margins(wc, gm, pm)


def is_stable(system: ct.LTI, allow_integrators: bool = False) -> bool:
    """All poles strictly in the left half-plane (or also at 0 if ``allow_integrators``)."""
    limit = _STABLE_EPS if allow_integrators else -_STABLE_EPS
    return bool(np.all(np.real(system.poles()) < limit))


def build_loops(gains: ControllerGains = DEFAULT_GAINS,
                airframe: AirframeParams = DEFAULT_AIRFRAME,
                model: LoopModel = LoopModel()) -> list[Loop]:
    """The twelve loops, in ``AXES`` × loop order (z has no rate or attitude loop)."""
    hp = HoverPlant.from_airframe(airframe)
    dt_fast = 1.0 / gains.attitude_rate_hz
    dt_slow = 1.0 / gains.position_rate_hz
    motor = _tf([1.0], [hp.motor_tau_s, 1.0])
    to_motor = pade_delay(dt_fast / 2.0 + model.extra_delay_s, model.pade_order)
    slow_hold = pade_delay(dt_slow / 2.0, model.pade_order)
    integ = _tf([1.0], [1.0, 0.0])
    gyro = butterworth(model.gyro_lpf_hz, 2)
    ixx, iyy, izz = hp.inertia_kgm2

    loops: list[Loop] = []

    def add(axis: str, name: str, plant: ct.StateSpace, pid: PidGains, dt_s: float,
            d_filter_hz: float, sensor: ct.StateSpace | None = None) -> ct.StateSpace:
        open_loop, closed = close_pid(plant, pid, dt_s, d_filter_hz, model, sensor)
        loops.append(Loop(axis, name, open_loop, closed))
        return closed

    tilt_axes = (("roll", hp.roll_torque_nm / ixx, gains.roll_rate, gains.roll),
                 ("pitch", hp.pitch_torque_nm / iyy, gains.pitch_rate, gains.pitch))
    for axis, accel, rate_pid, att_pid in tilt_axes:
        rate_plant = accel * to_motor * motor * integ        # raw → rad/s
        rate = add(axis, "rate", rate_plant, rate_pid, dt_fast, gains.rate_d_filter_hz, gyro)
        att = add(axis, "attitude", integ * rate, att_pid, dt_fast, att_pid.d_filter_hz)
        vel = add(axis, "velocity", G0 * integ * att * slow_hold, gains.velocity_xy,
                  dt_slow, gains.velocity_xy.d_filter_hz)
        add(axis, "position", integ * vel, gains.position_xy, dt_slow,
            gains.position_xy.d_filter_hz)

    yaw_plant = (hp.yaw_torque_nm / izz) * to_motor * motor * integ
    yaw_rate = add("yaw", "rate", yaw_plant, gains.yaw_rate, dt_fast,
                   gains.rate_d_filter_hz, gyro)
    add("yaw", "attitude", integ * yaw_rate, gains.yaw, dt_fast, gains.yaw.d_filter_hz)

    # The thrust command changes only at 100 Hz; the 500 Hz mixer passes it on unheld.
    thrust_hold = pade_delay(dt_slow / 2.0 + model.extra_delay_s, model.pade_order)
    z_plant = (hp.thrust_n / hp.mass_kg) * thrust_hold * motor * integ
    vz = add("z", "velocity", z_plant, gains.velocity_z, dt_slow,
             gains.velocity_z.d_filter_hz)
    add("z", "position", integ * vz, gains.position_z, dt_slow, gains.position_z.d_filter_hz)
    return loops


def analyse(loop: Loop) -> LoopResult:
    """Margins of the open loop; stability, 10–90 % rise time and overshoot of the closed."""
    m = margins(loop.open_loop)
    stable = is_stable(loop.closed_loop)
    rise = overshoot = math.nan
    if stable:
        info = ct.step_info(loop.closed_loop)
        rise, overshoot = float(info["RiseTime"]), float(info["Overshoot"])
    return LoopResult(loop.axis, loop.loop, m.crossover_rad_s,
                      m.crossover_rad_s / (2.0 * math.pi), m.gain_margin_db,
                      m.phase_margin_deg, rise, overshoot, stable,
                      is_stable(loop.open_loop, allow_integrators=True))


def analyse_all(gains: ControllerGains = DEFAULT_GAINS,
                airframe: AirframeParams = DEFAULT_AIRFRAME,
                model: LoopModel = LoopModel()) -> list[LoopResult]:
    """``analyse`` of every loop of ``build_loops``, in its order."""
    return [analyse(lp) for lp in build_loops(gains, airframe, model)]


def main(argv: Sequence[str] | None = None) -> int:
    """The ``loopcheck`` command; see ``tools.loops_cli``."""
    # Imported here: the command pulls in argparse and matplotlib, the analysis needs
    # neither, and tools.loops_cli imports this module.
    from tools.loops_cli import run
    return run(argv)


if __name__ == "__main__":
    raise SystemExit(main())
