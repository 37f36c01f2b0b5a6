"""The EKF's compiled kernels (``flight.estimator.ekf_kernels``) against independent
implementations: filterpy's ``KalmanFilter`` (``predict`` with F and Q, ``update`` with H
and R in the Joseph form) for the covariance algebra, numpy for the bounds, the
kinematics written out for the state propagation, and the Mahony filter's quaternion
helpers (``flight.estimator.quaternion``) for the kernels' copies of them.

Tolerance 1e-12 of each quantity's scale: the kernels and filterpy's BLAS calls sum in
different orders, and entries that an update nearly cancels carry the rounding of the
larger terms either way.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from flight.estimator import ekf_kernels as kernels
from flight.estimator import quaternion
from flight.estimator.ekf import KalmanConfig, KalmanEstimator
from flight.estimator.ekf_kernels import D0, PX, PY, PZ, X, Z

GRAVITY = 9.81  # the firmware's constant (physicalConstants.h)
TOLERANCE = 1e-12


def _limits(config: KalmanConfig = KalmanConfig()) -> np.ndarray:
    return KalmanEstimator(config)._limits


def _bounded(p: np.ndarray) -> np.ndarray:
    """kalman_core.c's covariance bounds, written independently: symmetrise, every entry
    at most MAX_COVARIANCE (NaN included), the diagonal at least MIN_COVARIANCE."""
    p = 0.5 * (p + p.T)
    p = np.where(np.isnan(p) | (p > 100.0), 100.0, p)
    np.fill_diagonal(p, np.maximum(np.diagonal(p), 1e-6))
    return p


def _random_covariance(rng: np.random.Generator) -> np.ndarray:
    """A symmetric positive-definite 9×9 matrix well inside the EKF's covariance bounds."""
    a = rng.normal(size=(9, 9)) * rng.uniform(0.01, 1.0, size=9)
    return a @ a.T + 1e-3 * np.eye(9)


def _random_attitude(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random unit quaternion (array) and its rotation matrix, set by the kernel."""
    q, r = np.empty(4), np.empty((3, 3))
    kernels.set_attitude(q, r, *quaternion.normalised(tuple(rng.normal(size=4))))
    return q, r


def _attitude_block(d0: float, d1: float, d2: float) -> np.ndarray:
    """The covariance correction's exp([−d]×) to second order (Mueller et al. 2017, eq. 16
    as kalman_core.c writes it)."""
    return np.array([[1 - d1 * d1 / 2 - d2 * d2 / 2, d2 + d0 * d1 / 2, -d1 + d0 * d2 / 2],
                     [-d2 + d0 * d1 / 2, 1 - d0 * d0 / 2 - d2 * d2 / 2, d0 + d1 * d2 / 2],
                     [d1 + d0 * d2 / 2, -d0 + d1 * d2 / 2, 1 - d0 * d0 / 2 - d1 * d1 / 2]])


def _transition(x: np.ndarray, r: np.ndarray, gyro: np.ndarray, dt: float) -> np.ndarray:
    """kalman_core.c predictDt's A, built in blocks with numpy: position rows R·dt and
    −R [v]× dt; velocity rows −[ω]× dt and the gravity coupling g·dt·[Rᵀe3]×; the
    attitude block."""
    def cross(v):  # [v]×
        return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])

    v = x[PX:PZ + 1]
    f = np.eye(9)
    f[0:3, 3:6] = r * dt
    f[0:3, 6:9] = -r @ cross(v) * dt
    f[3:6, 3:6] += -cross(gyro) * dt
    f[3:6, 6:9] = -GRAVITY * dt * cross(r[2])
    f[6:9, 6:9] = _attitude_block(*(gyro * dt / 2.0))
    return f


def test_quaternion_kernels_are_the_quaternion_helpers_bit_for_bit():
    rng = np.random.default_rng(4)
    for _ in range(200):
        q = quaternion.normalised(tuple(rng.normal(size=4)))
        v = tuple(rng.normal(size=3) * 10.0 ** rng.uniform(-5.0, 0.0))
        qa, r = np.empty(4), np.empty((3, 3))
        kernels.set_attitude(qa, r, *q)
        assert r.tolist() == [list(row) for row in quaternion.body_to_world(q)]
        assert kernels.rotate_by(qa, *v) == quaternion.rotate_by(q, *v)
        assert kernels.euler(qa) == quaternion.euler_from_quaternion(q)
        assert kernels.normalised(*v, 0.5) == quaternion.normalised((*v, 0.5))


@pytest.mark.parametrize("flying", [False, True])
def test_predict_is_filterpys_predict_and_the_kinematics(flying):
    """Covariance: filterpy's KalmanFilter.predict with the firmware's F (built here in
    blocks) and n loops of Q, then bounded. State: p ← p + R(v dt + a dt²/2) − g dt²/2 e3,
    v ← v + dt (a − ω × v − g Rᵀe3), with a_x = a_y = 0 in flight; the quaternion turned
    by ω dt (and, on the ground, pulled towards the initial one)."""
    rng = np.random.default_rng(21)
    ekf = KalmanEstimator()
    limits, reversion, initial_q = ekf._limits, 0.001, (math.cos(0.2), 0.0, 0.0, math.sin(0.2))
    for _ in range(100):
        x = np.concatenate([rng.normal(size=6), np.zeros(3)])
        p = _random_covariance(rng)
        q, r = _random_attitude(rng)
        accel = np.array([0.0, 0.0, GRAVITY]) + rng.normal(size=3)
        gyro = rng.normal(size=3)
        dt = float(rng.uniform(0.002, 0.02))
        noise = round(dt * 1000.0) * ekf.process_noise
        x1, p1, q1, r1 = x.copy(), p.copy(), q.copy(), r.copy()
        inside = kernels.predict(x1, p1, q1, r1, tuple(accel), tuple(gyro), dt, noise,
                                 flying, initial_q, reversion, limits)
        assert inside

        ref = KalmanFilter(dim_x=9, dim_z=1)
        ref.P, ref.F, ref.Q = p.copy(), _transition(x, r, gyro, dt), np.diag(noise)
        ref.predict()
        assert np.abs(p1 - _bounded(ref.P)).max() <= TOLERANCE * np.abs(p).max()
        assert np.array_equal(p1, p1.T)

        force = accel * (0.0, 0.0, 1.0) if flying else accel
        v = x[PX:PZ + 1]
        position = (x[X:Z + 1] + r @ (v * dt + force * dt * dt / 2)
                    - (0, 0, GRAVITY * dt * dt / 2))
        velocity = v + dt * (force - np.cross(gyro, v) - GRAVITY * r[2])
        np.testing.assert_allclose(x1[:6], np.concatenate([position, velocity]),
                                   rtol=0, atol=TOLERANCE * np.abs(x).max())
        assert np.array_equal(x1[D0:], np.zeros(3))
        turned = quaternion.rotate_by(tuple(q), *(gyro * dt))
        if not flying:
            turned = quaternion.normalised(tuple((1 - reversion) * a + reversion * b
                                                 for a, b in zip(turned, initial_q)))
        np.testing.assert_allclose(q1, turned, rtol=0, atol=1e-15)
        np.testing.assert_allclose(r1, quaternion.body_to_world(tuple(q1)), rtol=0, atol=1e-15)


def test_scalar_update_is_filterpys_joseph_update():
    """The hand-specialised update against filterpy's own KalmanFilter.update (the Joseph
    form) on random states, covariances, noises and sparse Jacobian rows (one or two
    entries, as the ToF and flow rows): the same posterior x and P (then bounded as the
    firmware does), and P exactly symmetric."""
    rng = np.random.default_rng(11)
    limits = _limits()
    for _ in range(200):
        p, x = _random_covariance(rng), rng.normal(size=9)
        h = np.zeros(9)
        columns = rng.choice(9, size=int(rng.integers(1, 3)), replace=False)
        h[columns] = rng.normal(size=columns.size) * 10.0
        innovation, std = float(rng.normal()), float(10.0 ** rng.uniform(-4.0, 0.0))
        x1, p1 = x.copy(), p.copy()
        kernels.scalar_update(x1, p1, h, innovation, std, limits)
        ref = KalmanFilter(dim_x=9, dim_z=1)
        ref.P, ref.x = p.copy(), x[:, None].copy()
        ref.update(innovation + h @ x, R=std * std, H=h[None, :])
        assert np.abs(x1 - ref.x[:, 0]).max() <= TOLERANCE * np.abs(ref.x).max()
        assert np.abs(p1 - _bounded(ref.P)).max() <= TOLERANCE * np.abs(p).max()
        assert np.array_equal(p1, p1.T)


def test_flow_and_tof_updates_are_filterpys_updates_of_the_sensor_models():
    """The flow update as two filterpy updates with the flow model's Jacobian rows, both
    linearised at the state before either (mm_flow.c); the ToF update as one with
    h(x) = z / R22."""
    rng = np.random.default_rng(12)
    limits = _limits()
    for _ in range(100):
        p, x = _random_covariance(rng), rng.normal(size=9)
        x[Z] = rng.uniform(0.2, 2.0)
        q, r = _random_attitude(rng)
        k, wx, wy, std = 0.49, *rng.normal(size=2), 0.2
        measured = rng.normal(size=2)
        z, vx, vy, r22 = x[Z], x[PX], x[PY], r[2, 2]
        predicted = (k * (vx * r22 / z - wy), k * (vy * r22 / z + wx))
        rows = np.zeros((2, 9))
        rows[0, Z], rows[0, PX] = -k * r22 * vx / z ** 2, k * r22 / z
        rows[1, Z], rows[1, PY] = -k * r22 * vy / z ** 2, k * r22 / z
        ref = KalmanFilter(dim_x=9, dim_z=1)
        ref.P, ref.x = p.copy(), x[:, None].copy()
        for row, meas, pred in zip(rows, measured, predicted):
            # filterpy's residual is z − H x: hand it the nonlinear residual that way.
            ref.update(meas - pred + row @ ref.x[:, 0], R=std * std, H=row[None, :])
        x1, p1 = x.copy(), p.copy()
        kernels.update_with_flow(x1, p1, r, *measured, k, wx, wy, std, 0.1, limits)
        assert np.abs(x1 - ref.x[:, 0]).max() <= TOLERANCE * np.abs(ref.x).max()
        assert np.abs(p1 - _bounded(ref.P)).max() <= TOLERANCE * np.abs(p).max()

        if r22 <= 0.1:
            assert not kernels.update_with_tof(x1, p1, r, 1.0, 0.01, 0.1, limits)
            continue
        distance, std = float(rng.uniform(0.2, 2.0)), 0.005
        row = np.zeros(9)
        row[Z] = 1.0 / r22
        ref.update(distance - x1[Z] / r22 + row @ ref.x[:, 0], R=std * std, H=row[None, :])
        assert kernels.update_with_tof(x1, p1, r, distance, std, 0.1, limits)
        assert np.abs(x1 - ref.x[:, 0]).max() <= TOLERANCE * np.abs(ref.x).max()
        assert np.abs(p1 - _bounded(ref.P)).max() <= TOLERANCE * np.abs(p).max()


def test_finalize_folds_the_error_into_the_attitude_as_a_filterpy_prediction():
    """The fold: q turned by the error, P ← A P Aᵀ (filterpy's predict with F = A, no
    noise) with A the covariance correction, the error zeroed; errors outside
    (0.1 mrad, 10 rad) leave q and P alone."""
    rng = np.random.default_rng(13)
    limits = _limits()
    for scale in (1e-2, 1e-1, 1e-5):
        p, x = _random_covariance(rng), rng.normal(size=9) * 0.1
        x[D0:] = rng.normal(size=3) * scale
        q, r = _random_attitude(rng)
        x1, p1, q1, r1 = x.copy(), p.copy(), q.copy(), r.copy()
        assert kernels.finalize(x1, p1, q1, r1, limits)
        assert np.array_equal(x1[:D0], x[:D0]) and np.array_equal(x1[D0:], np.zeros(3))
        if scale < kernels.FOLD_MIN_RAD:
            assert np.array_equal(p1, p) and np.array_equal(q1, q)
            continue
        a = np.eye(9)
        a[D0:, D0:] = _attitude_block(*(x[D0:] / 2.0))
        ref = KalmanFilter(dim_x=9, dim_z=1)
        ref.P, ref.F, ref.Q = p.copy(), a, np.zeros((9, 9))
        ref.predict()
        assert np.abs(p1 - _bounded(ref.P)).max() <= TOLERANCE * np.abs(p).max()
        assert tuple(q1) == quaternion.rotate_by(tuple(q), *x[D0:])


def test_covariance_bounds_clamp_entries_and_the_diagonal():
    """kalman_core.c's bounds: symmetric, every entry ≤ MAX_COVARIANCE (NaN too), the
    diagonal ≥ MIN_COVARIANCE, everything else untouched."""
    rng = np.random.default_rng(2)
    p = rng.normal(size=(9, 9)) * 50.0
    p[2, 5] = math.nan
    np.fill_diagonal(p, [1e-9, 150.0, -3.0, 0.5, 1e-7, 2.0, 1e-6, 99.0, math.nan])
    bounded = p.copy()
    kernels.bound_covariance(bounded, _limits())
    assert np.array_equal(bounded, _bounded(p))


def test_supervisor_bounds_on_position_and_velocity():
    limits = _limits(KalmanConfig(max_position=2.0, max_velocity=1.0))
    assert kernels.within_bounds(np.array([2.0, -2.0, 0, 1.0, -1.0, 0, 5, 5, 5]), limits)
    for index, value in ((X, 2.01), (Z, -3.0), (PY, 1.01), (PZ, math.nan)):
        x = np.zeros(9)
        x[index] = value
        assert not kernels.within_bounds(x, limits)


def test_snapshot_variances_are_those_of_the_covariance():
    """The world-velocity variance is diag(R Σ Rᵀ) of the body-velocity block Σ, the
    world velocity R v."""
    rng = np.random.default_rng(5)
    p, x = _random_covariance(rng), rng.normal(size=9)
    q, r = _random_attitude(rng)
    position, velocity, q_out, euler, pos_var, vel_var, att_var = kernels.snapshot(x, p, q, r)
    np.testing.assert_allclose(vel_var, np.diagonal(r @ p[3:6, 3:6] @ r.T), rtol=1e-13)
    np.testing.assert_allclose(velocity, r @ x[3:6], rtol=1e-13)
    assert position == tuple(x[:3]) and q_out == tuple(q)
    assert euler == quaternion.euler_from_quaternion(tuple(q))
    assert pos_var == tuple(np.diagonal(p)[:3])
    assert att_var == tuple(np.diagonal(p)[6:])


_WARM_UP_AND_FLY = """
import json
from flight.estimator import ekf_kernels, ekf
from flight.estimator.factory import make_estimator
from flight.messages import FlowReading, ImuReading, RangeReading
ekf.warm_up()
# A config as TOML gives it (ints), a flight on the ground then in the air.
e = make_estimator("kalman", {"attitude_reversion": 0, "max_position": 100,
                              "flow_min_height_m": 1, "tof_min_r22": 0})
for k in range(1, 3001):
    e.imu(ImuReading(k * 1_000_000, (0.001, 0.0, 0.0), (0.0, 0.1, 9.8)))
    e.flying = k > 2000
    if k % 10 == 0:
        e.predict(k * 1_000_000)
        e.flow(FlowReading(k * 1_000_000, 3.0, -2.0, 0.01))
        e.range(RangeReading(k * 1_000_000, 0.01 * k / 10))
        e.estimate()
kernels = [v for v in vars(ekf_kernels).values() if hasattr(v, "signatures")]
print(json.dumps({"kernels": len(kernels),
                  "signatures": {k.__name__: len(k.signatures) for k in kernels},
                  "compiled": sum(sum(k.stats.cache_misses.values()) for k in kernels)}))
"""


@pytest.mark.process
def test_warm_up_compiles_each_kernel_once_and_a_later_process_loads_them():
    """One signature per kernel however the config is written (a second one would
    compile in flight), and the second process compiles nothing: numba's cache."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    runs = [json.loads(subprocess.run([sys.executable, "-c", _WARM_UP_AND_FLY], env=env,
                                      check=True, capture_output=True, text=True,
                                      timeout=300).stdout)
            for _ in range(2)]
    signatures = runs[0]["signatures"]
    called_from_python = ("predict", "update_with_flow", "update_with_tof", "finalize",
                          "snapshot", "set_attitude")
    assert all(signatures[name] == 1 for name in called_from_python)
    # The rest are inlined into those (their dispatchers hold no signature of their own
    # when loaded from the cache).
    assert max(signatures.values()) == 1
    assert runs[1]["compiled"] == 0


@pytest.mark.process
def test_a_compile_says_so_once_and_a_load_is_silent(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), "NUMBA_CACHE_DIR": str(tmp_path)}
    code = "from flight.estimator.ekf import warm_up; warm_up()"
    first, second = (subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                    capture_output=True, text=True, timeout=300).stderr
                     for _ in range(2))
    assert first.count("compiling the EKF's kernels") == 1
    assert "compiling" not in second
