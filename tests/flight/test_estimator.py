"""The STM32 app's estimators: IMU front end, Kalman filter, Mahony filter.

Known answers come from outside the code under test: scipy's Butterworth design for the
biquad; synthetic trajectories (analytic positions and attitudes, differentiated
numerically) run through the SITL's own sensor models (``sitl.sensors``, whose formulas
the filters must invert); and a JSBSim SITL flight of the built-in ``waypoints`` scenario.

Accuracy bounds. No published RMSE of the Crazyflie's flow-deck EKF was found (Bitcraze's
estimator documentation and Flow-deck posts show plots, no numbers; Mueller et al. report
UWB, not flow, results), so the SITL bounds are set from the sensor noise:

- height ≤ 1 cm: four times the std of one ToF reading at the 0.5 m flight height
  (zranger2.c model: 2.5 mm);
- horizontal velocity ≤ 0.1 m/s: one flow reading at 0.5 m measures each axis to
  σ = 0.2 px · h / (dt·Npix/θpix) = 0.21 m/s, 0.29 m/s for the horizontal norm; a filter
  must do at least as well as averaging the ~10 readings of its ~0.1 s velocity memory,
  0.29/√10 = 0.09 m/s;
- vertical velocity ≤ 0.1 m/s: the same bound;
- EKF roll, pitch, yaw ≤ 1°: the start-up calibration leaves a gyro bias error of
  σ/√512 = 0.44 °/s / 22.6 = 0.02 °/s; integrated over the 13 s evaluated, 3σ of it drifts
  0.76°. Yaw is unobservable with flow and ToF, so this is its budget; roll and pitch are
  corrected through the flow and must not do worse;
- Mahony roll, pitch ≤ 4.5°: the filter levels to the accelerometer, whose 20 mg (1σ)
  turn-on bias tilts "level" by up to atan(3·20 mg / 1 g) = 3.4° (the filter cannot know
  the bias), plus 1° for its 2.5 s lag behind the ±3° manoeuvres of the flight.

The synthetic flights have no unmodelled physics (no drag, no accelerometer bias), so they
keep the velocity bound (0.09 m/s) and tighten the others: attitude 0.5°, height 5 mm
(2σ of one ToF reading).
"""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Callable

import numpy as np
import pytest
from scipy import signal

from flight.estimator.base import Estimator
from flight.estimator.ekf import KalmanConfig, KalmanEstimator
from flight.estimator.factory import make_estimator
from flight.estimator.lowpass import (
    GyroBiasCalibration,
    ImuFilterConfig,
    ImuFrontEnd,
    LowPass3,
    butterworth2_coefficients,
)
from flight.estimator.mahony import MahonyConfig, MahonyEstimator
from flight.messages import FlowReading, ImuReading, RangeReading, StateEstimate
from scene.rotation import quat_from_euler, quat_to_matrix
from scene.truth import DroneTruth, Inertial
from sitl.sensors import Flow, FlowConfig, Imu, ImuConfig, Range, RangeConfig
from tools.estimator_accuracy import accuracy_table, estimator_accuracy

G0 = 9.80665  # the SITL's gravity (m/s²): the synthetic specific force must match its world
DEG = math.pi / 180.0
#: A BMI088 with the datasheet's gyro noise and turn-on gyro bias but no accelerometer bias:
#: where a filter levels to the accelerometer, a bias would tilt the known answer.
IMU_NO_ACCEL_BIAS = ImuConfig(accel_initial_bias_std_mg=0.0, accel_bias_random_walk_mg_rts=0.0)
#: Bounds of the synthetic flights (module docstring).
VXY_BOUND = 0.09      # m/s
ATTITUDE_BOUND = 0.5 * DEG
HEIGHT_BOUND = 0.005  # m


# -- synthetic flights through the SITL sensor models ------------------------------------

Attitude = Callable[[float], tuple[float, float, float]]
Position = Callable[[float], np.ndarray]


def smoothstep(t: float, start: float, length: float) -> float:
    """0 before ``start``, 1 after ``start + length``, C² in between (6s⁵ − 15s⁴ + 10s³)."""
    s = min(max((t - start) / length, 0.0), 1.0)
    return s * s * s * (s * (6.0 * s - 15.0) + 10.0)


def thrust_attitude(position: Position, yaw: Callable[[float], float]) -> Attitude:
    """Roll and pitch that point body z along the acceleration + gravity of ``position``,
    as a quadrotor flying it on thrust alone must; yaw as given."""
    h = 1e-4

    def attitude(t: float) -> tuple[float, float, float]:
        a = (position(t + h) - 2.0 * position(t) + position(t - h)) / (h * h)
        n = a + (0.0, 0.0, G0)
        n /= np.linalg.norm(n)
        psi = yaw(t)
        c, s = math.cos(psi), math.sin(psi)
        nx, ny, nz = c * n[0] + s * n[1], -s * n[0] + c * n[1], n[2]  # in the yaw frame
        # Body z of Rz(ψ)·Ry(θ)·Rx(φ) in the yaw frame is (cos φ sin θ, −sin φ, cos φ cos θ).
        return -math.asin(ny), math.atan2(nx, nz), psi

    return attitude


def synthetic_flight(position: Position, attitude: Attitude, duration_s: float,
                     estimators: list[Estimator], flying: bool, seed: int = 7,
                     imu_config: ImuConfig = IMU_NO_ACCEL_BIAS
                     ) -> list[tuple[DroneTruth, list[StateEstimate | None]]]:
    """Truth from the analytic trajectory; sensors from ``sitl.sensors`` at the firmware
    rates; every estimator fed the same samples. Returns (truth, estimates) at 100 Hz."""
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)]
    imu = Imu(imu_config, rngs[0])
    flow = Flow(FlowConfig(), rngs[1])
    tof = Range(RangeConfig(), rngs[2])
    h = 1e-4
    out = []
    for e in estimators:
        e.flying = flying
    for k in range(1, round(duration_s * 1000) + 1):
        t_ns = k * 1_000_000
        t = k / 1000.0
        p = position(t)
        v = (position(t + h) - position(t - h)) / (2 * h)
        a = (position(t + h) - 2 * p + position(t - h)) / (h * h)
        roll, pitch, yaw = attitude(t)
        r0, p0, y0 = attitude(t - h)
        r1, p1, y1 = attitude(t + h)
        dr, dp, dy = (r1 - r0) / (2 * h), (p1 - p0) / (2 * h), math.remainder(y1 - y0, math.tau) / (2 * h)
        rates = (dr - dy * math.sin(pitch),
                 dp * math.cos(roll) + dy * math.sin(roll) * math.cos(pitch),
                 -dp * math.sin(roll) + dy * math.cos(roll) * math.cos(pitch))
        q = quat_from_euler(roll, pitch, yaw)
        rot = np.array(quat_to_matrix(q))
        force = tuple((rot.T @ (a + (0.0, 0.0, G0))).tolist())
        truth = DroneTruth(t_ns, tuple(p.tolist()), tuple(v.tolist()), q, (roll, pitch, yaw),
                           rates, force, (0.0,) * 4, False)
        sample = imu.sample(t_ns, Inertial(rates, force))
        reading = ImuReading(t_ns, sample.gyro, sample.accel)
        for e in estimators:
            e.imu(reading)
        if k % 10 == 0:
            for e in estimators:
                e.predict(t_ns)
            f = flow.sample(t_ns, truth, p[2], 0.01)
            if f is not None:
                for e in estimators:
                    e.flow(FlowReading(t_ns, f.dpixel_x, f.dpixel_y, f.dt_s))
        if k % 25 == 0:
            d = tof.sample(t_ns, truth, p[2])
            if d is not None:
                for e in estimators:
                    e.range(RangeReading(t_ns, d.distance_m))
        if k % 10 == 0:
            out.append((truth, [e.estimate() if e.ready else None for e in estimators]))
    return out


def rmse(pairs: list[tuple[DroneTruth, StateEstimate]], error: Callable) -> float:
    return math.sqrt(sum(error(t, e) ** 2 for t, e in pairs) / len(pairs))


def after(run: list, index: int, start_s: float) -> list[tuple[DroneTruth, StateEstimate]]:
    return [(t, es[index]) for t, es in run if t.t_ns / 1e9 >= start_s]


def roll_err(t, e): return e.euler[0] - t.euler[0]
def pitch_err(t, e): return e.euler[1] - t.euler[1]
def yaw_err(t, e): return math.remainder(e.euler[2] - t.euler[2], math.tau)
def z_err(t, e): return e.position[2] - t.position[2]
def vxy_err(t, e): return math.hypot(e.velocity[0] - t.velocity[0], e.velocity[1] - t.velocity[1])
def vz_err(t, e): return e.velocity[2] - t.velocity[2]


def still(z: float) -> Position:
    return lambda t: np.array([0.0, 0.0, z])


# -- the biquad ---------------------------------------------------------------------------

@pytest.mark.parametrize("fs, fc", [(1000.0, 80.0), (1000.0, 30.0), (500.0, 100.0)])
def test_biquad_coefficients_match_scipy_butterworth(fs, fc):
    b, a = signal.butter(2, fc, btype="low", fs=fs)
    b0, b1, b2, a1, a2 = butterworth2_coefficients(fs, fc)
    np.testing.assert_allclose([b0, b1, b2], b, rtol=1e-12)
    np.testing.assert_allclose([1.0, a1, a2], a, rtol=1e-12, atol=1e-15)
    # Butterworth: −3 dB exactly at the (pre-warped) cutoff, unity at DC.
    _, response = signal.freqz([b0, b1, b2], [1.0, a1, a2], worN=[0.0, fc], fs=fs)
    assert abs(response[0]) == pytest.approx(1.0, abs=1e-12)
    assert abs(response[1]) == pytest.approx(1.0 / math.sqrt(2.0), abs=1e-9)


def test_biquad_filters_like_scipy_lfilter_on_every_axis():
    rng = np.random.default_rng(3)
    x = rng.standard_normal(300)
    y = np.ones(300)                               # step: settles to 1 (unity DC gain)
    z = np.sin(2 * np.pi * 200.0 * np.arange(300) / 1000.0)  # above the cutoff: attenuated
    lpf = LowPass3(1000.0, 80.0)
    out = np.array([lpf.apply(a, b, c) for a, b, c in zip(x, y, z)])
    b, a = signal.butter(2, 80.0, fs=1000.0)
    for axis, data in enumerate((x, y, z)):
        np.testing.assert_allclose(out[:, axis], signal.lfilter(b, a, data), atol=1e-12)
    assert out[-1, 1] == pytest.approx(1.0, abs=1e-9)
    assert np.abs(out[100:, 2]).max() < 0.2


def test_biquad_reset_starts_settled():
    lpf = LowPass3(1000.0, 30.0)
    assert lpf.reset(9.81, -1.0, 0.5) == pytest.approx((9.81, -1.0, 0.5), abs=1e-12)
    for _ in range(50):
        assert lpf.apply(9.81, -1.0, 0.5) == pytest.approx((9.81, -1.0, 0.5), abs=1e-12)


# -- gyro bias calibration ------------------------------------------------------------------

#: Per-sample gyro noise of the SITL IMU (rad/s): 0.014 °/s/√Hz at 1 kHz.
GYRO_SIGMA = math.radians(0.44)


def still_gyro(bias, n, rng, sigma=GYRO_SIGMA, motion=lambda k: 0.0):
    return [ImuReading(k * 1_000_000, tuple(b + motion(k) + sigma * rng.standard_normal()
                                            for b in bias), (0.0, 0.0, G0))
            for k in range(1, n + 1)]


def test_gyro_bias_calibration_removes_a_known_constant_bias():
    bias = (0.012, -0.017, 0.009)  # rad/s, ~1 °/s: the BMI088's turn-on offset
    sigma = GYRO_SIGMA
    front = ImuFrontEnd()
    samples = still_gyro(bias, 3000, np.random.default_rng(5), sigma)
    ready_at = next(s.t_ns for s in samples if front.push(s))
    # 512 samples and more than 1 s (sensors_bmi088_bmp3xx.c): the first chance is 1.002 s.
    assert ready_at == 1_002_000_000
    np.testing.assert_allclose(front.gyro_bias, bias, atol=4 * sigma / math.sqrt(512))
    filtered = []
    for s in samples[1100:]:
        front.push(s)
        filtered.append(front.gyro)
    np.testing.assert_allclose(np.mean(filtered, axis=0), 0.0, atol=4 * sigma / math.sqrt(512))


def test_gyro_bias_calibration_waits_until_the_drone_is_still():
    bias = (0.01, 0.0, -0.01)
    calibration = GyroBiasCalibration(ImuFilterConfig())
    rng = np.random.default_rng(6)
    moving = still_gyro(bias, 2000, rng, motion=lambda k: 0.3 * math.sin(k / 50.0))
    assert not any(calibration.add(s.t_ns, *s.gyro) for s in moving)
    assert calibration.bias is None
    rest = [ImuReading(s.t_ns + 2_000_000_000, s.gyro, s.accel)
            for s in still_gyro(bias, 600, rng)]
    found = [calibration.add(s.t_ns, *s.gyro) for s in rest]
    assert found.index(True) == 511  # as soon as the buffer holds only still samples
    np.testing.assert_allclose(calibration.bias, bias, atol=4 * GYRO_SIGMA / math.sqrt(512))


@pytest.mark.parametrize("name", ["kalman", "mahony"])
def test_estimators_are_not_ready_before_calibration(name):
    e = make_estimator(name)
    for s in still_gyro((0.01, 0.0, 0.0), 999, np.random.default_rng(1)):
        e.imu(s)
    assert not e.ready


# -- the Kalman filter on synthetic flights ------------------------------------------------

@pytest.mark.slow
def test_ekf_level_hover_converges_to_truth():
    """Hovering still at 0.5 m, accelerometer reading +g: level, 0.5 m, at rest."""
    ekf = KalmanEstimator()
    run = synthetic_flight(still(0.5), lambda t: (0.0, 0.0, 0.0), 8.0, [ekf], flying=True)
    pairs = after(run, 0, 3.0)
    assert rmse(pairs, roll_err) < ATTITUDE_BOUND
    assert rmse(pairs, pitch_err) < ATTITUDE_BOUND
    assert rmse(pairs, z_err) < HEIGHT_BOUND
    assert rmse(pairs, vxy_err) < VXY_BOUND
    assert rmse(pairs, vz_err) < VXY_BOUND
    final = run[-1][1][0]
    assert all(v > 0 for v in final.position_var + final.velocity_var + final.attitude_var)
    assert not ekf.diverged() and ekf.resets == 0


@pytest.mark.slow
def test_ekf_follows_a_constant_yaw_rate():
    """Hover spinning at 0.5 rad/s after the calibration: constant body rates."""
    rate = 0.5

    def attitude(t):
        return 0.0, 0.0, math.remainder(rate * max(0.0, t - 1.5), math.tau)

    ekf = KalmanEstimator()
    run = synthetic_flight(still(0.5), attitude, 8.0, [ekf], flying=True)
    pairs = after(run, 0, 3.0)
    assert rmse(pairs, yaw_err) < ATTITUDE_BOUND
    assert rmse(pairs, roll_err) < ATTITUDE_BOUND and rmse(pairs, pitch_err) < ATTITUDE_BOUND
    assert rmse(pairs, vxy_err) < VXY_BOUND
    rates = np.array([e.body_rates for _, e in pairs])
    np.testing.assert_allclose(rates.mean(axis=0), (0.0, 0.0, rate), atol=0.01)


def sway(t: float) -> np.ndarray:
    """Still until 1.5 s, then forward/sideways sinusoids (tilts up to ~7°) at 0.5 m."""
    env = smoothstep(t, 1.5, 1.0)
    return np.array([0.5 * env * math.sin(math.pi / 2 * (t - 1.5)),
                     0.4 * env * math.sin(2 * math.pi * 0.2 * (t - 1.5)), 0.5])


@pytest.mark.slow
def test_ekf_tracks_velocity_height_and_tilt_of_a_thrust_only_flight():
    ekf = KalmanEstimator()
    run = synthetic_flight(sway, thrust_attitude(sway, lambda t: 0.0), 14.0, [ekf],
                           flying=True)
    peak_tilt = max(max(abs(t.euler[0]), abs(t.euler[1])) for t, _ in run)
    assert peak_tilt > 5 * DEG  # the flight does tilt
    pairs = after(run, 0, 3.0)
    assert rmse(pairs, roll_err) < ATTITUDE_BOUND
    assert rmse(pairs, pitch_err) < ATTITUDE_BOUND
    assert rmse(pairs, vxy_err) < VXY_BOUND
    assert rmse(pairs, z_err) < HEIGHT_BOUND
    peak_speed = max(math.hypot(*t.velocity[:2]) for t, _ in pairs)
    assert peak_speed > 0.6


@pytest.mark.slow
def test_ekf_hand_held_rocking_uses_the_gyro_in_the_flow_model():
    """Carried (not flying), rocked ±10° at 1 Hz about a fixed point: the flow sees the
    rotation, which the filter must take out with the right sign to keep v ≈ 0."""
    def attitude(t):
        env = smoothstep(t, 1.5, 1.0)
        return (10 * DEG * env * math.sin(2 * math.pi * (t - 1.5)),
                8 * DEG * env * math.sin(2 * math.pi * 0.7 * (t - 1.5)), 0.3)

    ekf = KalmanEstimator(KalmanConfig(initial_yaw=0.3))
    run = synthetic_flight(still(0.6), attitude, 10.0, [ekf], flying=False)
    pairs = after(run, 0, 3.0)
    # Rotation misread as motion would show as ±ω·h = ±0.4 m/s.
    assert rmse(pairs, vxy_err) < VXY_BOUND
    assert rmse(pairs, roll_err) < ATTITUDE_BOUND
    assert rmse(pairs, pitch_err) < ATTITUDE_BOUND
    assert rmse(pairs, z_err) < HEIGHT_BOUND


def test_ekf_resets_itself_when_out_of_bounds():
    """kalman_supervisor.c: position beyond max_position → re-initialise (here at 0.2 m,
    so that hovering at 0.5 m trips it)."""
    ekf = KalmanEstimator(KalmanConfig(max_position=0.2))
    run = synthetic_flight(still(0.5), lambda t: (0.0, 0.0, 0.0), 1.5, [ekf], flying=True)
    assert ekf.resets > 0  # it keeps tripping: each ToF update pulls z back to 0.5 m
    t = run[-1][0].t_ns
    ekf.range(RangeReading(t, 0.5))
    assert ekf.diverged()
    resets = ekf.resets
    ekf.predict(t + 10_000_000)
    assert not ekf.diverged() and ekf.resets == resets + 1
    assert ekf.estimate().position == (0.0, 0.0, 0.0)


def test_ekf_gates_flow_outliers_and_far_tof():
    ekf = KalmanEstimator()
    run = synthetic_flight(still(0.5), lambda t: (0.0, 0.0, 0.0), 2.0, [ekf], flying=True)
    before = ekf.estimate()
    t = run[-1][0].t_ns
    ekf.flow(FlowReading(t, 150.0, 0.0, 0.01))   # flowdeck_v1v2.c: |counts| ≥ 100 dropped
    ekf.range(RangeReading(t, 5.0))              # zranger2.c: ≥ 5 m dropped
    assert ekf.estimate() == before


# -- the Mahony filter -------------------------------------------------------------------------

@pytest.mark.slow
def test_mahony_converges_to_a_known_tilt_and_height():
    """Held still at roll 10°, pitch −6°, 0.4 m: converges from level within ~6 time
    constants of 1/Kp = 2.5 s."""
    mahony = MahonyEstimator()
    run = synthetic_flight(still(0.4), lambda t: (10 * DEG, -6 * DEG, 0.0), 18.0, [mahony],
                           flying=False)
    final = after(run, 0, 17.0)
    assert rmse(final, roll_err) < ATTITUDE_BOUND
    assert rmse(final, pitch_err) < ATTITUDE_BOUND
    assert rmse(final, z_err) < HEIGHT_BOUND  # ToF distance · R22
    e = final[-1][1]
    assert e.position[:2] == (0.0, 0.0) and e.position_var[0] >= 1e4  # no x/y: "unknown"


def test_mahony_follows_a_constant_yaw_rate():
    def attitude(t):
        return 0.0, 0.0, math.remainder(0.5 * max(0.0, t - 1.5), math.tau)

    mahony = MahonyEstimator(MahonyConfig())
    run = synthetic_flight(still(0.5), attitude, 8.0, [mahony], flying=True)
    pairs = after(run, 0, 3.0)
    assert rmse(pairs, yaw_err) < ATTITUDE_BOUND
    assert rmse(pairs, roll_err) < ATTITUDE_BOUND and rmse(pairs, pitch_err) < ATTITUDE_BOUND


# -- the factory and the boundary -----------------------------------------------------------------

def test_make_estimator_by_name_and_config():
    assert isinstance(make_estimator("kalman"), KalmanEstimator)
    assert isinstance(make_estimator("mahony", {"kp": 0.8}), MahonyEstimator)
    ekf = make_estimator("kalman", {"initial_yaw": 1.0, "imu": {"gyro_cutoff_hz": 50.0}})
    assert ekf.config.initial_yaw == 1.0 and ekf.config.imu.gyro_cutoff_hz == 50.0
    assert ekf.estimate().euler[2] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="unknown estimator"):
        make_estimator("complementary")
    with pytest.raises(ValueError, match="unknown keys"):
        make_estimator("kalman", {"kp": 0.4})
    with pytest.raises(TypeError):
        make_estimator("mahony", KalmanConfig())


@pytest.mark.slow
@pytest.mark.process
def test_flight_estimators_do_not_import_sitl():
    code = ("import sys, flight.estimator.factory;"
            "bad = [m for m in sys.modules if m == 'sitl' or m.startswith('sitl.')];"
            "sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


# -- the JSBSim SITL flight -------------------------------------------------------------------------

@pytest.fixture(scope="module")
def waypoints() -> dict[str, dict]:
    return accuracy_table("waypoints", ("kalman", "mahony"))


@pytest.mark.slow
def test_kalman_accuracy_in_the_waypoints_flight(waypoints):
    r = waypoints["kalman"]
    assert r["roll"] < 1.0 * DEG
    assert r["pitch"] < 1.0 * DEG
    assert r["yaw"] < 1.0 * DEG
    assert r["height"] < 0.01
    assert r["velocity_xy"] < 0.1
    assert r["velocity_z"] < 0.1
    assert r["samples"] > 1000


@pytest.mark.slow
def test_mahony_converges_in_the_waypoints_flight(waypoints):
    r = waypoints["mahony"]
    assert r["roll"] < 4.5 * DEG
    assert r["pitch"] < 4.5 * DEG
    assert r["height"] < 0.02


@pytest.mark.slow
def test_sitl_accuracy_is_deterministic_and_estimators_independent(waypoints):
    # A second flight with the EKF alone: same seed, same samples, same numbers.
    assert estimator_accuracy("waypoints", "kalman") == waypoints["kalman"]
