"""The cascaded PID controller, the PID loop and the legacy mixer.

Unit tests check hand-computed answers (firmware formulas, docs/reference.md §4/§5); the
closed-loop tests fly the SITL airframe with the controller fed the ground truth (no
estimator), which is where the signs are proven:
a positive REP-103 pitch (nose down) must carry the drone forward, a positive roll (right
side down) to the right, a positive yaw setpoint counter-clockwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import pytest
from scipy import signal

from flight.controller.cascade import MAX_TILT_RAD, CascadeController
from flight.controller.gains import ControllerGains, PidGains
from flight.controller.pid import Pid
from flight.messages import Control, Setpoint, StateEstimate
from flight.mixer import PWM_MAX, mix
from scene.truth import DroneTruth
from sitl.airframe import Airframe

GAINS = ControllerGains()
DT_INNER_NS = 2_000_000          # 500 Hz
ZERO3 = (0.0, 0.0, 0.0)


# --- mixer --------------------------------------------------------------------------------

@pytest.mark.parametrize("control, pwm", [
    # r = roll/2 subtracted on the right (M1, M2), added on the left (M3, M4).
    (Control(40000, 1000, 0, 0), (39500, 39500, 40500, 40500)),
    # p = pitch/2 added at the front (M1, M4), subtracted at the back (M2, M3).
    (Control(40000, 0, 1000, 0), (40500, 39500, 39500, 40500)),
    # y in full: + on M1, M3, − on M2, M4.
    (Control(40000, 0, 0, 300), (40300, 39700, 40300, 39700)),
    # All at once: m1 = T − r + p + y, m2 = T − r − p − y, m3 = T + r − p + y, m4 = T + r + p − y.
    (Control(30000, 600, -400, 50), (30000 - 300 - 200 + 50, 30000 - 300 + 200 - 50,
                                     30000 + 300 + 200 + 50, 30000 + 300 - 200 - 50)),
    # int16_t r = roll / 2.0f truncates toward zero, both signs.
    (Control(40000, 1001, -1001, 0), (40000 - 500 - 500, 40000 - 500 + 500,
                                      40000 + 500 + 500, 40000 + 500 - 500)),
])
def test_mixer_signs_and_magnitudes(control, pwm):
    assert mix(control).pwm == pwm


def test_mixer_subtracts_the_excess_from_all_four():
    # p = 1000: M1, M4 at 66000 → 465 over; all four lose 465, differences kept.
    assert mix(Control(65000, 0, 2000, 0)).pwm == (65535, 63535, 63535, 65535)
    # Thrust alone above the range: all four at the maximum.
    assert mix(Control(70000, 0, 0, 0)).pwm == (PWM_MAX,) * 4


def test_mixer_clamps_below_to_zero_or_idle():
    assert mix(Control(1000, 0, 0, 5000)).pwm == (6000, 0, 6000, 0)
    assert mix(Control(1000, 0, 0, 5000), idle_thrust=2000).pwm == (6000, 2000, 6000, 2000)


def test_mixer_saturates_attitude_commands_to_int16():
    assert mix(Control(40000, 0, 0, 50000)).pwm == mix(Control(40000, 0, 0, 32767)).pwm


def _firmware_mix(control: Control, idle: int) -> tuple[int, int, int, int]:
    """powerDistributionLegacy + powerDistributionCap transcribed literally: C casts
    (math.trunc) and the int16 saturation of controller_pid.c, then the cap."""
    def int16(v: float) -> int:
        return max(-32767, min(32767, math.trunc(v)))

    thrust = math.trunc(control.thrust)
    if thrust <= 0:
        return (0, 0, 0, 0)
    r, p, y = math.trunc(int16(control.roll) / 2.0), math.trunc(int16(control.pitch) / 2.0), \
        int16(control.yaw)
    motors = [thrust - r + p + y, thrust - r - p - y, thrust + r - p + y, thrust + r + p - y]
    excess = max(motors) - 65535
    if excess > 0:
        motors = [m - excess for m in motors]
    return tuple(max(m, idle) for m in motors)


def test_mixer_is_the_firmware_formula_on_random_commands():
    import numpy as np
    rng = np.random.default_rng(4)
    for _ in range(3000):
        thrust = float(rng.uniform(-1000.0, 80000.0))
        roll, pitch, yaw = rng.uniform(-60000.0, 60000.0, size=3) * rng.choice([1e-3, 1.0], 3)
        control = Control(thrust, float(roll), float(pitch), float(yaw))
        idle = int(rng.choice([0, 2000]))
        assert mix(control, idle).pwm == _firmware_mix(control, idle), control


def test_mixer_zero_thrust_stops_the_motors():
    assert mix(Control(0, 3000, -2000, 1000), idle_thrust=2000).pwm == (0, 0, 0, 0)


# --- PID ----------------------------------------------------------------------------------

def test_pid_proportional_only():
    pid = Pid(PidGains(2.0, 0.0, 0.0), 100.0)
    assert pid.update(1.0, 0.25) == pytest.approx(1.5)
    assert pid.update(-1.0, 0.5) == pytest.approx(-3.0)


def test_pid_integral_accumulates_and_is_clamped():
    pid = Pid(PidGains(0.0, 10.0, 0.0, integral_limit=0.025), 100.0)  # dt = 0.01 s
    outputs = [pid.update(1.0, 0.0) for _ in range(4)]
    assert outputs == pytest.approx([0.1, 0.2, 0.25, 0.25])
    assert pid.integral == pytest.approx(0.025)
    # The state is clamped (not just the output): one step of −1 unwinds at once.
    assert pid.update(0.0, 1.0) == pytest.approx(10.0 * 0.015)


def test_pid_derivative_is_on_the_measurement():
    pid = Pid(PidGains(0.0, 0.0, 0.5), 100.0)
    # A setpoint step with a constant measurement: no kick.
    assert [pid.update(sp, 0.3) for sp in (0.0, 5.0, -5.0)] == [0.0, 0.0, 0.0]
    # A measurement ramp of +0.1 per step: D = −kd · 0.1 / 0.01 = −5 after the first.
    pid.reset()
    assert [pid.update(0.0, m) for m in (0.0, 0.1, 0.2, 0.3)] == pytest.approx(
        [0.0, -5.0, -5.0, -5.0])


def test_pid_derivative_filter_is_the_2nd_order_butterworth():
    rate, cutoff, kd = 500.0, 20.0, 1.0
    pid = Pid(PidGains(0.0, 0.0, kd, d_filter_hz=cutoff), rate)
    measurements = [math.sin(0.3 * k) + 0.01 * k * k for k in range(60)]
    raw = [0.0] + [-(b - a) * rate for a, b in zip(measurements, measurements[1:])]
    b, a = signal.butter(2, cutoff / (rate / 2.0))
    expected = signal.lfilter(b, a, raw)
    got = [pid.update(0.0, m) for m in measurements]
    assert got == pytest.approx(list(kd * expected), rel=1e-9, abs=1e-9)


def test_pid_output_limit_and_feedforward():
    pid = Pid(PidGains(100.0, 0.0, 0.0, output_limit=3.0), 100.0)
    assert pid.update(1.0, 0.0) == 3.0
    assert pid.update(-1.0, 0.0) == -3.0
    assert pid.update(0.005, 0.0, feedforward=2.0) == pytest.approx(2.5)
    assert pid.update(0.005, 0.0, feedforward=10.0) == 3.0  # clamped with the feed-forward


def test_pid_reset_clears_integral_and_derivative_history():
    pid = Pid(PidGains(0.0, 10.0, 0.5), 100.0)
    pid.update(1.0, 0.0)
    pid.update(1.0, 0.5)
    pid.reset()
    assert pid.integral == 0.0
    # No derivative from the jump 0.5 → 2.0 across the reset; integral restarts.
    assert pid.update(1.0, 2.0) == pytest.approx(10.0 * (-1.0 * 0.01))


def test_pid_rejects_a_filter_above_nyquist():
    with pytest.raises(ValueError):
        Pid(PidGains(1.0, 0.0, 1.0, d_filter_hz=60.0), 100.0)


# --- cascade, static ----------------------------------------------------------------------

def state(position=(0.0, 0.0, 0.5), velocity=ZERO3, euler=ZERO3, rates=ZERO3) -> StateEstimate:
    return StateEstimate(0, position, velocity, (1.0, 0.0, 0.0, 0.0), euler, rates,
                         ZERO3, ZERO3, ZERO3)


def run(ctl: CascadeController, sp: Setpoint, est: StateEstimate, n: int = 1,
        t0: int = 0) -> list[Control]:
    return [ctl.update(t0 + k * DT_INNER_NS, sp, est) for k in range(n)]


def test_hover_at_the_estimate_gives_thrust_base_and_no_attitude_command():
    ctl = CascadeController()
    sp = Setpoint(0, position=(1.0, 2.0, 0.5), yaw=0.3)
    out = run(ctl, sp, state((1.0, 2.0, 0.5), euler=(0.0, 0.0, 0.3)), n=50)
    assert all(c == Control(GAINS.thrust_base, 0.0, 0.0, 0.0) for c in out)


def test_thrust_is_base_plus_the_velocity_loops_output():
    ctl = CascadeController()
    c = ctl.update(0, Setpoint(0, position=(0.0, 0.0, 0.6), yaw=0.0), state((0.0, 0.0, 0.5)))
    vz_sp = 2.0 * 0.1 + 0.5 * 0.1 * 0.01                 # position z: kp·e + ki·e·dt
    assert ctl.velocity_setpoint[2] == pytest.approx(vz_sp)
    thrust = 36000.0 + 25000.0 * vz_sp + 15000.0 * vz_sp * 0.01
    assert c.thrust == pytest.approx(thrust)
    # The vz integral keeps growing while the error lasts: thrust_base + integral.
    later = run(ctl, Setpoint(0, position=(0.0, 0.0, 0.6), yaw=0.0), state((0.0, 0.0, 0.5)),
                n=10, t0=DT_INNER_NS)
    assert later[-1].thrust > c.thrust


def test_thrust_floor_and_ceiling():
    ctl = CascadeController()
    sp = Setpoint(0, velocity=(0.0, 0.0, -5.0), yaw=0.0)
    assert ctl.update(0, sp, state()).thrust == GAINS.thrust_min
    ctl = CascadeController()
    sp = Setpoint(0, velocity=(0.0, 0.0, 5.0), yaw=0.0)
    assert ctl.update(0, sp, state()).thrust == 65535.0


def test_forward_error_pitches_nose_down_and_raises_the_back_motors():
    ctl = CascadeController()
    c = ctl.update(0, Setpoint(0, position=(1.0, 0.0, 0.5), yaw=0.0), state())
    assert ctl.velocity_setpoint == pytest.approx((1.1, 0.0, 0.0))     # 2·1 m, clamped
    roll_sp, pitch_sp, _ = ctl.attitude_setpoint
    assert pitch_sp == pytest.approx(MAX_TILT_RAD)                     # 25°/(m/s)·1.1, clamped
    assert roll_sp == 0.0
    q_sp = 6.0 * MAX_TILT_RAD + 3.0 * MAX_TILT_RAD / 500                # attitude kp, ki·dt
    assert ctl.rate_setpoint[1] == pytest.approx(q_sp)
    per_deg = 180.0 / math.pi                                          # rate gains per deg/s
    assert c.pitch == pytest.approx(-(250.0 * per_deg * q_sp + 500.0 * per_deg * q_sp / 500))
    m1, m2, m3, m4 = mix(c).pwm
    assert m2 == m3 > m1 == m4                                         # back up: nose down


def test_left_error_rolls_left_side_down_and_raises_the_right_motors():
    ctl = CascadeController()
    c = ctl.update(0, Setpoint(0, position=(0.0, 1.0, 0.5), yaw=0.0), state())
    assert ctl.attitude_setpoint[0] == pytest.approx(-MAX_TILT_RAD)
    assert c.roll < 0.0
    m1, m2, m3, m4 = mix(c).pwm
    assert m1 == m2 > m3 == m4


def test_velocity_loop_runs_in_the_yaw_aligned_frame():
    # Facing world +y: a world +x error lies to the drone's right (body −y) → roll right.
    ctl = CascadeController()
    ctl.update(0, Setpoint(0, position=(1.0, 0.0, 0.5), yaw=math.pi / 2),
               state(euler=(0.0, 0.0, math.pi / 2)))
    roll_sp, pitch_sp, _ = ctl.attitude_setpoint
    assert roll_sp == pytest.approx(MAX_TILT_RAD)
    assert pitch_sp == pytest.approx(0.0, abs=1e-12)


def test_velocity_feedforward_and_velocity_mode():
    ctl = CascadeController()
    ctl.update(0, Setpoint(0, position=(0.2, 0.0, 0.5), velocity=(0.5, 0.0, 0.0), yaw=0.0),
               state())
    assert ctl.velocity_setpoint[0] == pytest.approx(2.0 * 0.2 + 0.5)
    ctl = CascadeController()
    ctl.update(0, Setpoint(0, position=(0.5, 0.0, 0.5), velocity=(0.5, 0.0, 0.0), yaw=0.0),
               state())
    assert ctl.velocity_setpoint[0] == pytest.approx(1.1)  # the clamp includes the feed-forward
    ctl = CascadeController()
    ctl.update(0, Setpoint(0, velocity=(0.3, -0.2, 0.1), yaw=0.0), state())
    assert ctl.velocity_setpoint == pytest.approx((0.3, -0.2, 0.1))


def test_outer_loops_run_every_fifth_call():
    ctl = CascadeController()
    sp = Setpoint(0, position=(0.0, 0.0, 0.6), yaw=0.0)
    thrusts = [c.thrust for c in run(ctl, sp, state(), n=16)]
    changes = [k for k in range(1, 16) if thrusts[k] != thrusts[k - 1]]
    assert changes == [5, 10, 15]


def test_yaw_sign_and_wrap():
    ctl = CascadeController()
    c = ctl.update(0, Setpoint(0, position=(0.0, 0.0, 0.5), yaw=0.5), state())
    assert ctl.rate_setpoint[2] > 0.0          # counter-clockwise demand
    assert c.yaw < 0.0                          # the mixer's +y turns clockwise
    m1, m2, m3, m4 = mix(c).pwm
    assert m2 == m4 > m1 == m3                  # the clockwise-spinning motors speed up
    # From −3.0 rad to +3.0 rad the short way is clockwise, through ±π.
    ctl = CascadeController()
    ctl.update(0, Setpoint(0, position=(0.0, 0.0, 0.5), yaw=3.0), state(euler=(0, 0, -3.0)))
    error = math.remainder(3.0 - (-3.0), math.tau)
    assert ctl.rate_setpoint[2] == pytest.approx(6.0 * error + 1.0 * error / 500)


def test_yaw_rate_mode_moves_the_desired_heading():
    ctl = CascadeController()
    sp = Setpoint(0, position=(0.0, 0.0, 0.5), yaw_rate=1.0)
    run(ctl, sp, state(euler=(0.0, 0.0, 0.2)), n=250)
    assert ctl.attitude_setpoint[2] == pytest.approx(0.2 + 250 * 1.0 / 500)


def test_disarmed_outputs_zero_and_arming_resets_the_integrators():
    ctl = CascadeController()
    sp = Setpoint(0, position=(0.0, 0.0, 0.6), yaw=0.0)
    run(ctl, sp, state(), n=100)
    assert ctl.update(0, replace(sp, armed=False), state()) == Control(0.0, 0.0, 0.0, 0.0)
    fresh = CascadeController().update(0, sp, state())
    assert ctl.update(1_000_000_000, sp, state()) == fresh


def test_switching_modes_resets_the_position_loop():
    ctl = CascadeController()
    hold = Setpoint(0, position=(0.0, 0.0, 0.6), yaw=0.0)
    run(ctl, hold, state(), n=50)                              # position z integral grows
    run(ctl, Setpoint(0, position=(0.0, 0.0, None), velocity=(None, None, 0.0), yaw=0.0),
        state(), n=5, t0=50 * DT_INNER_NS)
    ctl.update(55 * DT_INNER_NS, hold, state())
    assert ctl.velocity_setpoint[2] == pytest.approx(2.0 * 0.1 + 0.5 * 0.1 * 0.01)


# --- closed loop in the SITL, truth as the estimate ---------------------------------------

@dataclass
class Sample:
    t: float
    truth: DroneTruth
    pwm: tuple[int, int, int, int]


class TruthLoop:
    """Airframe at 1 kHz, controller and mixer at 500 Hz, the state from the truth."""

    def __init__(self) -> None:
        self.airframe = Airframe(position=(0.0, 0.0, 0.0))
        self.controller = CascadeController()
        self.pwm = (0, 0, 0, 0)
        self.log: list[Sample] = []

    def fly(self, seconds: float, setpoint: Setpoint) -> list[Sample]:
        af, start = self.airframe, len(self.log)
        for _ in range(round(seconds * 1000)):
            t_ns = af.t_ns
            if t_ns % DT_INNER_NS == 0:
                truth = af.truth()
                est = StateEstimate(t_ns, truth.position, truth.velocity, truth.quaternion,
                                    truth.euler, truth.body_rates, ZERO3, ZERO3, ZERO3)
                self.pwm = mix(self.controller.update(t_ns, setpoint, est)).pwm
                self.log.append(Sample(t_ns * 1e-9, truth, self.pwm))
            af.step(self.pwm)
        return self.log[start:]


def hold(x: float, y: float, z: float, yaw: float = 0.0, armed: bool = True) -> Setpoint:
    return Setpoint(0, position=(x, y, z), yaw=yaw, armed=armed)


def tilt_deg(truth: DroneTruth) -> float:
    roll, pitch, _ = truth.euler
    return math.degrees(math.acos(math.cos(roll) * math.cos(pitch)))


def step_response(samples: list[Sample], value, start: float, target: float,
                  band: float) -> tuple[float, float]:
    """(overshoot as a fraction of the step, settling time in s to stay within band)."""
    values = [value(s.truth) for s in samples]
    direction = math.copysign(1.0, target - start)
    overshoot = max(0.0, max((v - target) * direction for v in values) / abs(target - start))
    outside = [s.t for s, v in zip(samples, values) if abs(v - target) > band]
    settle = (outside[-1] - samples[0].t + 0.002) if outside else 0.0
    return overshoot, settle


@pytest.fixture
def hovering() -> TruthLoop:
    loop = TruthLoop()
    loop.fly(5.0, hold(0.0, 0.0, 0.5))
    return loop


@pytest.mark.slow
def test_takeoff_and_hover_within_5cm(hovering):
    samples = hovering.fly(10.0, hold(0.0, 0.0, 0.5))
    for s in samples:
        x, y, z = s.truth.position
        assert abs(z - 0.5) < 0.05 and math.hypot(x, y) < 0.05, (s.t, s.truth.position)


@pytest.mark.slow
@pytest.mark.parametrize("axis", [0, 1])
def test_one_metre_step(hovering, axis):
    target = [0.0, 0.0, 0.5]
    target[axis] = 1.0
    samples = hovering.fly(6.0, hold(*target))
    overshoot, settle = step_response(samples, lambda tr: tr.position[axis], 0.0, 1.0, 0.05)
    assert overshoot < 0.20 and settle < 4.0, (overshoot, settle)
    other = 1 - axis
    assert all(abs(s.truth.position[other]) < 0.05 for s in samples)
    assert all(abs(s.truth.position[2] - 0.5) < 0.05 for s in samples)


def test_yaw_step_of_90_degrees_then_a_step_in_the_turned_frame(hovering):
    quarter = math.pi / 2
    samples = hovering.fly(6.0, hold(0.0, 0.0, 0.5, yaw=quarter))
    overshoot, settle = step_response(samples, lambda tr: tr.euler[2], 0.0, quarter,
                                      math.radians(5.0))
    assert overshoot < 0.20 and settle < 4.0, (overshoot, settle)
    assert abs(samples[-1].truth.euler[2] - quarter) < math.radians(3.0)
    assert all(math.hypot(*s.truth.position[:2]) < 0.05 for s in samples)
    # Facing world +y, a world-x step goes through the yaw-aligned velocity loop's roll.
    samples = hovering.fly(6.0, hold(1.0, 0.0, 0.5, yaw=quarter))
    overshoot, settle = step_response(samples, lambda tr: tr.position[0], 0.0, 1.0, 0.05)
    assert overshoot < 0.20 and settle < 4.0, (overshoot, settle)


def test_landing_without_bounce_or_tip_over(hovering):
    samples = hovering.fly(4.0, hold(0.0, 0.0, 0.0))
    touchdown = next(k for k, s in enumerate(samples) if s.truth.on_ground)
    rest = hovering.airframe.params.rest_height_m
    assert all(s.truth.on_ground for s in samples[touchdown:])          # no hop
    assert all(s.truth.position[2] < rest + 0.01 for s in samples[touchdown:])
    samples += hovering.fly(1.0, hold(0.0, 0.0, 0.0, armed=False))
    assert samples[-1].pwm == (0, 0, 0, 0)
    assert max(tilt_deg(s.truth) for s in samples) < 30.0
    assert samples[-1].truth.on_ground
    assert abs(samples[-1].truth.velocity[2]) < 1e-3
