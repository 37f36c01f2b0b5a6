"""Physics sanity of the JSBSim Crazyflie against answers known without the simulator.

Conventions under test (docs/design.md "Frames and units", docs/reference.md §4):
- ``world`` z up, ``body`` x forward / y left / z up, ZYX Euler with REP-103 signs
  (positive roll = right side down, positive pitch = nose down, positive yaw =
  counter-clockwise seen from above);
- firmware legacy mixer, with r = roll/2 and p = pitch/2:
  m1 = T - r + p + y, m2 = T - r - p - y, m3 = T + r - p + y, m4 = T + r + p - y,
  M1 front-right, M2 back-right, M3 back-left, M4 front-left. Hence
  +r raises the left motors (M3, M4)  -> right side down -> positive roll rate;
  +p raises the front motors (M1, M4) -> nose up -> negative REP-103 pitch rate (the
     firmware's legacy pitch is nose-up positive, which is why it feeds -gyro.y);
  +y raises M1 and M3, which spin counter-clockwise -> their reaction is clockwise ->
     negative yaw rate; the firmware's PID negates its yaw output before this mixer.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import sitl
from scene.rotation import quat_from_euler
from sitl import units
from sitl.airframe import Airframe, AirframeParams
from sitl.motors import PWM_MAX, MotorParams, Motors

G0 = 9.80665
DT = 0.001
PARAMS = AirframeParams()


def legacy_mixer(t: int, r: int, p: int, y: int) -> tuple[int, int, int, int]:
    return (t - r + p + y, t - r - p - y, t + r - p + y, t + r + p - y)


def run(af: Airframe, pwm, steps: int) -> None:
    for _ in range(steps):
        af.step(pwm)


def hovering(z: float = 1.0, pwm=None) -> tuple[Airframe, tuple[int, int, int, int]]:
    af = Airframe(position=(0.0, 0.0, z))
    hover = (af.hover_pwm(),) * 4
    af.settle_motors(pwm or hover)
    return af, hover


# --- units -----------------------------------------------------------------------------

@pytest.mark.parametrize("forward, backward, x", [
    (units.m_to_ft, units.ft_to_m, 1.2345),
    (units.m_to_in, units.in_to_m, -0.0325),
    (units.n_to_lbf, units.lbf_to_n, 0.0809),
    (units.kg_to_slug, units.slug_to_kg, 0.033),
    (units.kgm2_to_slugft2, units.slugft2_to_kgm2, 2.926e-5),
])
def test_unit_conversions_round_trip(forward, backward, x):
    assert backward(forward(x)) == pytest.approx(x, rel=1e-15)


@pytest.mark.parametrize("convert, si, jsbsim", [
    (units.m_to_ft, 0.3048, 1.0),
    (units.n_to_lbf, 4.4482216152605, 1.0),
    (units.kg_to_slug, 14.593902937206364, 1.0),
    (units.kgm2_to_slugft2, 1.3558179483314004, 1.0),
    (units.m2_to_ft2, 0.09290304, 1.0),
    (units.n_per_m_to_lbf_per_ft, 14.593902937206364, 1.0),
])
def test_unit_conversions_match_definitions(convert, si, jsbsim):
    assert convert(si) == pytest.approx(jsbsim, rel=1e-12)


def test_jsbsim_weight_turns_back_into_the_same_mass():
    assert units.kg_to_jsbsim_lbs(0.033) / units.JSBSIM_LBS_PER_SLUG == pytest.approx(
        units.kg_to_slug(0.033), rel=1e-15)


@pytest.mark.parametrize("convert", [units.ned_to_world, units.frd_to_flu])
def test_frame_conversions_turn_180_degrees_about_x(convert):
    v = (1.0, -2.0, 3.0)
    assert convert(v) == (1.0, 2.0, -3.0)
    assert convert(convert(v)) == v


def test_euler_conversion_is_the_frame_turn():
    """R_world(converted angles) = T · R_ned(angles) · T with T = diag(1, -1, -1)."""
    phi, theta, psi = 0.3, -0.2, 2.5
    t = np.diag([1.0, -1.0, -1.0])
    r_ned = _matrix(quat_from_euler(phi, theta, psi))
    r_world = _matrix(quat_from_euler(*units.euler_ned_to_world(phi, theta, psi)))
    assert r_world == pytest.approx(t @ r_ned @ t, abs=1e-15)
    assert units.euler_world_to_ned(*units.euler_ned_to_world(phi, theta, psi)) == (
        phi, theta, psi)


def _matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _rotate(q, v):
    return _matrix(q) @ np.asarray(v)


# --- motors ----------------------------------------------------------------------------

def test_pwm_zero_gives_no_thrust_and_commands_are_clipped():
    m = Motors()
    assert m.steady_thrust(0) == 0.0
    assert m.steady_thrust(-5) == 0.0
    assert m.steady_thrust(PWM_MAX + 1000) == m.steady_thrust(PWM_MAX)
    p = PWM_MAX
    assert m.steady_thrust(p) == pytest.approx(2.130295e-11 * p * p + 1.032633e-6 * p
                                               + 5.48456e-4, rel=1e-15)


@pytest.mark.parametrize("pwm", [(0, -5, PWM_MAX + 1000, 30000), (1, 12345, PWM_MAX, 65534)])
def test_a_step_from_rest_heads_for_exactly_the_steady_thrust_of_each_command(pwm):
    # step() evaluates the curve for all four motors at once: it must give the very
    # floats of steady_thrust, clipping and the unpowered motor included.
    m = Motors(dt_s=0.001)
    up = math.exp(-0.001 / m.params.tau_up_s)
    m.step(pwm)
    assert m.thrust == tuple(f + (0.0 - f) * up if f else 0.0
                             for f in (m.steady_thrust(p) for p in pwm))


@pytest.mark.parametrize("thrust_n", [0.01, 0.0809, 0.12])
def test_pwm_for_thrust_inverts_the_curve(thrust_n):
    m = Motors()
    p = m.pwm_for_thrust(thrust_n)
    slope = 2 * 2.130295e-11 * p + 1.032633e-6  # N per PWM step
    assert abs(m.steady_thrust(p) - thrust_n) <= slope / 2 + 1e-15


def test_hover_pwm_carries_the_weight():
    af = Airframe()
    thrust = Motors().steady_thrust(af.hover_pwm())
    assert 4 * thrust == pytest.approx(PARAMS.mass_kg * G0, rel=1e-4)


@pytest.mark.parametrize("p0, p1, tau", [
    (20000, 50000, MotorParams().tau_up_s),
    (50000, 20000, MotorParams().tau_down_s),
    (0, 40000, MotorParams().tau_up_s),
])
def test_motor_step_response_has_the_configured_time_constant(p0, p1, tau):
    """63.2 % of the step after one tau, and the exact first-order curve at every step.
    dt = 0.5 ms makes tau a whole number of steps."""
    dt = 0.0005
    af = Airframe(dt_s=dt, position=(0.0, 0.0, 2.0))
    af.settle_motors((p0,) * 4)
    m = Motors()
    f0, f1 = m.steady_thrust(p0), m.steady_thrust(p1)
    for n in range(1, round(tau / dt) + 1):
        af.step((p1,) * 4)
        expected = f1 + (f0 - f1) * math.exp(-n * dt / tau)
        assert af.truth().motor_thrust == pytest.approx((expected,) * 4, rel=1e-12)
    assert (af.truth().motor_thrust[0] - f0) / (f1 - f0) == pytest.approx(1 - math.exp(-1),
                                                                          abs=1e-12)


def test_each_motor_follows_its_own_command():
    """Four different commands, changed mid-way (one motor rising, one falling, one cut,
    one held): every thrust is its own exact first-order curve, up or down."""
    dt, prm = 0.001, MotorParams()
    m = Motors(prm, dt)
    start = (20000, 50000, 30000, 40000)
    m.reset(start)
    f0 = [m.steady_thrust(p) for p in start]
    command = [45000, 10000, 0, 40000]  # a list works as well as a tuple
    for n in range(1, 31):
        thrust = m.step(command)
        for i, p in enumerate(command):
            f = m.steady_thrust(p)
            tau = prm.tau_up_s if f > f0[i] else prm.tau_down_s
            assert thrust[i] == pytest.approx(f + (f0[i] - f) * math.exp(-n * dt / tau),
                                              rel=1e-12, abs=1e-15)
    assert m.thrust[3] == f0[3]  # a held command leaves its thrust exactly where it was


# --- translation -----------------------------------------------------------------------

@pytest.mark.parametrize("params, seconds, tol_m", [
    (AirframeParams(body_drag_area_xy_m2=0.0, body_drag_area_z_m2=0.0), 0.5, 1e-5),
    (PARAMS, 0.3, 0.01),  # with body drag: ~0.5 m/s² at 3 m/s
])
def test_free_fall_matches_g(params, seconds, tol_m):
    """Motors off (no rotor drag): z = z0 - g t²/2, and an ideal accelerometer reads
    nothing but the drag."""
    z0 = 2.0
    af = Airframe(params, position=(0.0, 0.0, z0))
    for k in range(1, round(seconds / 0.1) + 1):
        run(af, (0, 0, 0, 0), 100)
        t = k * 0.1
        truth = af.truth()
        assert not truth.on_ground
        assert truth.position[2] == pytest.approx(z0 - G0 * t * t / 2, abs=tol_m)
        assert truth.velocity[2] == pytest.approx(-G0 * t, abs=20 * tol_m)
        sf = af.inertial().specific_force
        assert abs(sf[0]) < 1e-9 and abs(sf[1]) < 1e-9
        assert 0.0 <= sf[2] < 1000 * tol_m  # drag opposes the fall: up, in body z


def test_hover_pwm_holds_altitude():
    af, hover = hovering(1.0)
    for _ in range(5):
        run(af, hover, 1000)
        assert af.truth().position[2] == pytest.approx(1.0, abs=0.02)
    truth = af.truth()
    assert truth.specific_force[2] == pytest.approx(G0, abs=1e-3)
    assert max(abs(v) for v in truth.velocity) < 0.01
    assert max(abs(a) for a in truth.euler) < 1e-9


def test_resting_drone_stays_put():
    af = Airframe()
    start = af.truth()
    assert start.on_ground
    assert start.position[2] == pytest.approx(PARAMS.rest_height_m, abs=1e-9)
    worst = 0.0
    for _ in range(10_000):
        af.step((0, 0, 0, 0))
        truth = af.truth()
        worst = max(worst, max(abs(a - b) for a, b in zip(truth.position, start.position)))
        assert truth.on_ground
    assert worst < 1e-3
    sf = af.inertial().specific_force
    assert sf == pytest.approx((0.0, 0.0, G0), abs=1e-3)


@pytest.mark.parametrize("descent_pwm_delta", [1000, 3000, 6000])
def test_take_off_and_landing_without_bounce(descent_pwm_delta):
    af = Airframe()
    hover = af.hover_pwm()
    run(af, (hover + 5000,) * 4, 300)
    truth = af.truth()
    assert not truth.on_ground and truth.velocity[2] > 0.2
    descent = (hover - descent_pwm_delta,) * 4
    for _ in range(5000):
        af.step(descent)
        if af.truth().on_ground:
            break
    touchdown = af.truth()
    assert touchdown.on_ground and touchdown.velocity[2] < -0.2
    for _ in range(2000):
        af.step(descent)
        truth = af.truth()
        assert truth.on_ground, "the drone left the floor again after touching down"
        assert truth.position[2] <= PARAMS.foot_depth_m
    # Settles where the feet carry what the thrust does not.
    load = PARAMS.mass_kg * G0 - sum(truth.motor_thrust)
    assert truth.position[2] == pytest.approx(
        PARAMS.foot_depth_m - load / (4 * PARAMS.foot_spring_n_m), abs=1e-4)
    assert max(abs(v) for v in truth.velocity) < 1e-3


@pytest.mark.parametrize("height_m", [0.05, 0.3, 1.0])
def test_dropped_drone_does_not_bounce(height_m):
    af = Airframe(position=(0.0, 0.0, height_m))
    touched = False
    for _ in range(3000):
        af.step((0, 0, 0, 0))
        on_ground = af.truth().on_ground
        assert on_ground or not touched, "bounced"
        touched |= on_ground
    assert touched
    assert af.truth().position[2] == pytest.approx(PARAMS.rest_height_m, abs=1e-4)


def test_climb_rate_settles_where_thrust_excess_meets_drag():
    """Vertical terminal velocity from the documented drag model: thrust excess =
    K_z·(sum of rotor speeds)·v + rho/2·CdA_z·v², rotor speed sqrt(T/kf) (Förster 2015),
    rho from the ISA troposphere at the final altitude."""
    hover = Airframe().hover_pwm()
    pwm = (hover + 3000,) * 4
    af, _ = hovering(1.0, pwm)
    run(af, pwm, 20_000)
    truth = af.truth()
    thrust = Motors().steady_thrust(pwm[0])
    excess = 4 * thrust - PARAMS.mass_kg * G0
    linear = PARAMS.rotor_drag_z * 4 * math.sqrt(thrust / PARAMS.rotor_kf)
    rho = 1.225 * (1 - 2.25577e-5 * truth.position[2]) ** 4.2559
    quadratic = rho / 2 * PARAMS.body_drag_area_z_m2
    v = (math.sqrt(linear ** 2 + 4 * quadratic * excess) - linear) / (2 * quadratic)
    assert truth.velocity[2] == pytest.approx(v, rel=1e-3)
    assert truth.specific_force[2] == pytest.approx(G0, abs=1e-3)  # steady: sf = g


# --- rotation --------------------------------------------------------------------------

@pytest.mark.parametrize("rpy, axis, sign", [
    ((2000, 0, 0), 0, +1),   # +r: left motors up -> right side down
    ((-2000, 0, 0), 0, -1),
    ((0, 2000, 0), 1, -1),   # +p: front motors up -> nose up -> REP-103 pitch rate < 0
    ((0, -2000, 0), 1, +1),
    ((0, 0, 2000), 2, -1),   # +y: M1, M3 (counter-clockwise rotors) up -> clockwise
    ((0, 0, -2000), 2, +1),
])
def test_mixer_torques_turn_the_drone_the_firmware_way(rpy, axis, sign):
    """Body rates after 20 ms match sign and size of torque / inertia, with the torque
    computed here from the geometry: tau = r x (0, 0, T) per rotor, and yaw reaction
    k·T clockwise for the counter-clockwise rotors M1, M3 (CrazyS crazyflie2.xacro)."""
    hover = Airframe().hover_pwm()
    pwm = legacy_mixer(hover, *rpy)
    af, _ = hovering(1.0, pwm)
    thrust = [Motors().steady_thrust(p) for p in pwm]
    k = MotorParams().torque_per_thrust_m
    torque = [sum(pos[1] * t for pos, t in zip(PARAMS.motor_positions_m, thrust)),
              sum(-pos[0] * t for pos, t in zip(PARAMS.motor_positions_m, thrust)),
              k * (-thrust[0] + thrust[1] - thrust[2] + thrust[3])]
    assert math.copysign(1.0, torque[axis]) == sign
    steps = 20
    run(af, pwm, steps)
    rates = af.truth().body_rates
    expected = torque[axis] / PARAMS.inertia_kgm2[axis] * steps * DT
    assert rates[axis] == pytest.approx(expected, rel=0.01)
    others = [abs(rates[i]) for i in range(3) if i != axis]
    assert max(others) < 1e-6 * abs(rates[axis])


def test_yaw_torque_sign_matches_motor_numbering():
    """Raising M1 + M3 against M2 + M4 yaws clockwise (negative), and the reverse yaws
    counter-clockwise."""
    hover = Airframe().hover_pwm()
    d = 3000
    for pwm, sign in (((hover + d, hover - d, hover + d, hover - d), -1),
                      ((hover - d, hover + d, hover - d, hover + d), +1)):
        af, _ = hovering(1.0, pwm)
        run(af, pwm, 100)
        truth = af.truth()
        assert math.copysign(1.0, truth.body_rates[2]) == sign
        assert math.copysign(1.0, truth.euler[2]) == sign


@pytest.mark.parametrize("rpy, world_axis, sign", [
    ((1000, 0, 0), 1, -1),   # right side down: thrust tilts to the right = world -y
    ((0, 1000, 0), 0, -1),   # nose up: thrust tilts back = world -x
])
def test_tilting_moves_the_drone_the_right_way(rpy, world_axis, sign):
    hover = Airframe().hover_pwm()
    af, _ = hovering(1.0)
    run(af, legacy_mixer(hover, *rpy), 40)
    run(af, (hover,) * 4, 200)
    v = af.truth().velocity[world_axis]
    assert math.copysign(1.0, v) == sign and abs(v) > 0.01


def test_truth_frames_are_consistent():
    """World acceleration from successive velocities equals the specific force rotated
    into ``world`` by the quaternion, minus gravity; the quaternion matches the Euler
    angles. Flown through a roll, pitch and yaw manoeuvre."""
    hover = Airframe().hover_pwm()
    af, _ = hovering(1.0)
    run(af, legacy_mixer(hover, 800, -500, 3000), 150)
    pwm = legacy_mixer(hover, 0, 0, 3000)
    before = af.truth()
    for _ in range(50):
        af.step(pwm)
        after = af.truth()
        accel = (np.asarray(after.velocity) - np.asarray(before.velocity)) / DT
        predicted = _rotate(before.quaternion, before.specific_force) - (0.0, 0.0, G0)
        assert accel == pytest.approx(predicted, abs=0.02)
        assert after.quaternion == pytest.approx(quat_from_euler(*after.euler), abs=1e-12)
        before = after
    assert min(abs(a) for a in before.euler) > 0.01  # really tilted and turned


# --- set-up, time, determinism ---------------------------------------------------------

@pytest.mark.parametrize("position, yaw", [
    ((1.5, -2.0, 0.0), 0.7),
    ((-3.0, 4.0, 0.0), -2.5),
    ((0.0, 0.0, 1.0), 3.0),
])
def test_initial_position_and_yaw(position, yaw):
    af = Airframe(position=position, yaw=yaw)
    truth = af.truth()
    z = position[2] if position[2] >= PARAMS.foot_depth_m else PARAMS.rest_height_m
    assert truth.position == pytest.approx((position[0], position[1], z), abs=1e-6)
    assert truth.euler == pytest.approx((0.0, 0.0, yaw), abs=1e-12)
    assert truth.quaternion == pytest.approx(
        (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)), abs=1e-12)
    assert _rotate(truth.quaternion, (1.0, 0.0, 0.0)) == pytest.approx(
        (math.cos(yaw), math.sin(yaw), 0.0), abs=1e-12)


@pytest.mark.parametrize("dt_s, dt_ns", [(0.001, 1_000_000), (0.0005, 500_000)])
def test_time_advances_exactly_dt_per_step(dt_s, dt_ns):
    af = Airframe(dt_s=dt_s)
    assert af.t_ns == 0
    run(af, (0, 0, 0, 0), 1234)
    assert af.t_ns == 1234 * dt_ns == af.truth().t_ns


def test_same_inputs_give_identical_truth():
    pwm = np.random.default_rng(7).integers(30000, 50000, size=(1500, 4)).tolist()

    def fly():
        af = Airframe(position=(0.0, 0.0, 0.5))
        out = []
        for p in pwm:
            af.step(p)
            out.append((af.truth(), af.inertial()))
        return out

    assert fly() == fly()


def test_settle_motors_only_before_the_first_step():
    af = Airframe()
    af.step((0, 0, 0, 0))
    with pytest.raises(RuntimeError):
        af.settle_motors((40000,) * 4)


@pytest.mark.parametrize("bad", [
    {"mass_kg": 0.0},
    {"inertia_kgm2": (1e-5, 1e-5, 3e-5)},  # violates the triangle inequality
    {"foot_spring_n_m": 0.0},
])
def test_unphysical_params_are_rejected(bad):
    with pytest.raises(ValueError):
        AirframeParams(**bad)


def test_model_is_loaded_from_the_package():
    fdm = Airframe()._fdm
    assert Path(fdm.get_root_dir()).resolve() == Path(sitl.__file__).resolve().parent / "data"


def test_params_reach_jsbsim():
    """Mass and inertia built from point masses come out of JSBSim as asked."""
    params = AirframeParams(mass_kg=0.029, inertia_kgm2=(1.4e-5, 1.5e-5, 2.2e-5))
    fdm = Airframe(params)._fdm
    assert units.slug_to_kg(fdm["inertia/mass-slugs"]) == pytest.approx(0.029, rel=1e-12)
    for name, value in zip(("ixx", "iyy", "izz"), params.inertia_kgm2):
        assert units.slugft2_to_kgm2(fdm[f"inertia/{name}-slugs_ft2"]) == pytest.approx(
            value, rel=1e-12)
    for axis in "xyz":
        assert fdm[f"inertia/cg-{axis}-in"] == pytest.approx(0.0, abs=1e-12)
