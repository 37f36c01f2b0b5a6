"""The Crazyflie's error-state extended Kalman filter (``estimator_kalman.c``, ``kalman_core.c``;
Mueller, Hamer and D'Andrea, "A Covariance Correction Step for Kalman Filtering with an
Attitude", J. Guidance, Control, and Dynamics 40(9), 2017), fed by the IMU, the Flow deck's
optical flow (``mm_flow.c``) and its downward ToF (``mm_tof.c``).

State (9, indices ``X``… below): world position (m), **body** velocity (m/s) and a body-axis
attitude error (rad). The attitude itself is a quaternion kept outside the state; after
every measurement update the error is folded into it and reset to zero, and the covariance
is rotated to the new attitude (the paper's covariance correction, :meth:`_fold_attitude`).

Frames and units (docs/design.md): ``world`` z up, ``body`` x forward, y left, z up; quaternion
(w, x, y, z) rotates body vectors into world; gyro rad/s, accelerometer m/s² of specific
force.

One cycle, as the firmware's ``kalmanTask``:

- :meth:`imu` (1 kHz): front end (bias calibration, low-pass), then the filtered samples are
  summed for the next prediction (``axis3fSubSampler``);
- :meth:`predict` (100 Hz, ``PREDICT_RATE``): dynamics on the mean IMU sample; covariance
  ``A P Aᵀ``; process noise; covariance bounds;
- :meth:`flow` / :meth:`range`: scalar updates (the Joseph form's result, written for
  the optimal gain: :meth:`KalmanEstimator._scalar_update`), then the attitude fold (the
  firmware folds once per 1 ms loop, after all queued readings; we fold after each
  reading, which is the same whenever at most one reading arrives per millisecond).

``flying`` (set by the stabilizer, the supervisor's "motors above idle") switches the
model as the firmware's ``quadIsFlying`` does: in flight only the accelerometer's z is
integrated (thrust), on the ground all three axes are, and the attitude reverts towards
the initial one. Leave it False in flight and the horizontal accelerometer readings — rotor
drag and bias — are taken for tilt: in the SITL waypoints flight roll/pitch RMSE grows from
0.3–0.4° to 1–3° (``tools.estimator_accuracy``).

Deliberate differences from the firmware, each because the SITL's sensors are modelled so
(``sitl/sensors``): the ToF is predicted along the sensor axis, ``z / R22``, where
``mm_tof.c`` uses ``z / cos(tilt − 7.5°)`` (nearest point of its 15° cone); the flow deck
sits at the centre of mass (``FLOWDECK_POS`` = 0, the firmware default, so no lever arm);
the accelerometer scale calibration (``processAccScale``) is left out: it averages |a| just
after the gyro calibration assuming the drone is still, which a scenario that takes off at
0.5 s violates, and the simulated accelerometer has no scale error to remove.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import KalmanFilter

from flight.estimator.base import Estimator
from flight.estimator.lowpass import ImuFilterConfig, ImuFrontEnd
from flight.estimator.quaternion import (
    body_to_world,
    euler_from_quaternion,
    normalised,
    rotate_by,
)
from flight.messages import (
    FlowReading,
    ImuReading,
    Quat,
    RangeReading,
    StateEstimate,
    Vec3,
)

#: physicalConstants.h GRAVITY_MAGNITUDE (m/s²), the firmware's value.
GRAVITY = 9.81
#: kalman_core.c: attitude errors below this (rad) are not worth folding in; above the
#: upper limit they are garbage and skipped.
_FOLD_MIN_RAD = 0.1e-3
_FOLD_MAX_RAD = 10.0

# State indices (kalman_core.h KC_STATE_*).
X, Y, Z, PX, PY, PZ, D0, D1, D2 = range(9)
_DIM = 9
#: Flat (row-major) indices of the prediction Jacobian F's entries that change: position
#: rows (R·dt and the attitude coupling), velocity rows (ω× and gravity; their diagonal is
#: 1), the attitude block. predictDt, kalman_core.c.
_F_ENTRIES = np.array(
    [row * _DIM + col for row in (X, Y, Z) for col in range(PX, D2 + 1)]
    + [PX * _DIM + col for col in (PY, PZ, D1, D2)]
    + [PY * _DIM + col for col in (PX, PZ, D0, D2)]
    + [PZ * _DIM + col for col in (PX, PY, D0, D1)]
    + [row * _DIM + col for row in (D0, D1, D2) for col in (D0, D1, D2)])
#: Flat indices of the covariance entries the output needs: the upper triangle of the
#: body-velocity block, then the position and attitude variances (fetched in one call).
_SNAPSHOT_P = np.array([PX * _DIM + PX, PX * _DIM + PY, PX * _DIM + PZ, PY * _DIM + PY,
                        PY * _DIM + PZ, PZ * _DIM + PZ]
                       + [i * _DIM + i for i in (X, Y, Z, D0, D1, D2)])


@dataclass(frozen=True)
class KalmanConfig:
    """Firmware defaults (``kalman_core_params_defaults.h`` unless noted)."""

    imu: ImuFilterConfig = field(default_factory=ImuFilterConfig)
    #: stdDevInitialPosition_xy (m): the firmware knows nothing of x, y at start. Its
    #: variance, 10⁴ m², exceeds max_covariance, so the first covariance bound (the first
    #: prediction) clamps it to 100 m² (10 m std) — the firmware behaves the same.
    std_initial_position_xy: float = 100.0
    #: stdDevInitialPosition_z (m).
    std_initial_position_z: float = 1.0
    #: stdDevInitialVelocity (m/s): "we know we're stationary".
    std_initial_velocity: float = 0.01
    #: stdDevInitialAttitude_rollpitch (rad): "roughly flat".
    std_initial_attitude_roll_pitch: float = 0.01
    #: stdDevInitialAttitude_yaw (rad), KALMAN_INITIAL_YAW_STD.
    std_initial_attitude_yaw: float = 0.01
    #: procNoiseAcc_xy (m/s²).
    proc_noise_acc_xy: float = 0.5
    #: procNoiseAcc_z (m/s²); 0.5 with CONFIG_ESTIMATOR_KALMAN_GENERAL_PURPOSE.
    proc_noise_acc_z: float = 1.0
    #: procNoiseVel (m/s), procNoisePos (m), procNoiseAtt (rad): 0.
    proc_noise_vel: float = 0.0
    proc_noise_pos: float = 0.0
    proc_noise_att: float = 0.0
    #: measNoiseGyro_rollpitch, measNoiseGyro_yaw (rad/s).
    meas_noise_gyro_roll_pitch: float = 0.1
    meas_noise_gyro_yaw: float = 0.1
    #: initialX/Y/Z (m, world) and initialYaw (rad).
    initial_position: Vec3 = (0.0, 0.0, 0.0)
    initial_yaw: float = 0.0
    #: attitudeReversion: while not flying, each prediction blends this fraction of the
    #: initial attitude (level, initial yaw) into the quaternion — a small pull that stops
    #: roll/pitch from wandering on the ground. The firmware blends the whole quaternion,
    #: so the yaw is pulled towards the initial yaw too; we do the same.
    attitude_reversion: float = 0.001
    #: The firmware adds process noise once per estimator loop (the stabilizer's 1 kHz
    #: tick, ``kalmanCoreAddProcessNoise`` with that loop's dt), not once per prediction;
    #: the noise terms are (σ·dt)², so the loop rate sets their total.
    process_noise_rate_hz: float = 1000.0
    #: kalman_core.c MAX_COVARIANCE / MIN_COVARIANCE: bounds on P's entries / diagonal.
    max_covariance: float = 100.0
    min_covariance: float = 1e-6
    #: kalman_supervisor.c maxPosition (m) and maxVelocity (m/s): beyond, reset.
    max_position: float = 100.0
    max_velocity: float = 10.0
    #: mm_flow.c Npix (pixels) and thetapix (rad, 2·sin(42°/2)).
    flow_npix: float = 35.0
    flow_theta_pix: float = 0.71674
    #: mm_flow.c FLOW_RESOLUTION: model pixels per reported count.
    flow_resolution: float = 0.1
    #: flowdeck_v1v2.c flowStdFixed (counts; the update scales it by FLOW_RESOLUTION).
    flow_std_counts: float = 2.0
    #: flowdeck_v1v2.c OULIER_LIMIT (counts): larger readings are dropped.
    flow_outlier_counts: float = 100.0
    #: mm_flow.c: height clamped to at least this (m) to keep v/z finite.
    flow_min_height_m: float = 0.1
    #: zranger2.c RANGE_OUTLIER_LIMIT (5000 mm): readings at or above are dropped.
    tof_outlier_m: float = 5.0
    #: zranger2.c noise model std = a·(1 + exp(k·(d − d_a))), k = ln(std_b/a)/(d_b − d_a).
    tof_std_a_m: float = 0.0025
    tof_point_a_m: float = 2.5
    tof_std_b_m: float = 0.2
    tof_point_b_m: float = 4.0
    #: mm_tof.c: no ToF update unless R22 (cos tilt) exceeds this.
    tof_min_r22: float = 0.1

    def __post_init__(self) -> None:
        for name in ("std_initial_position_xy", "std_initial_position_z", "std_initial_velocity",
                     "std_initial_attitude_roll_pitch", "std_initial_attitude_yaw",
                     "process_noise_rate_hz", "max_covariance", "min_covariance",
                     "flow_npix", "flow_theta_pix", "flow_resolution", "flow_std_counts",
                     "flow_min_height_m", "tof_std_a_m", "tof_std_b_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.attitude_reversion < 1.0:
            raise ValueError(f"attitude_reversion must be in [0, 1), got {self.attitude_reversion}")
        if not self.tof_point_b_m > self.tof_point_a_m:
            raise ValueError("tof_point_b_m must exceed tof_point_a_m")

    def tof_std_m(self, distance_m: float) -> float:
        """zranger2.c's std (m) of a ToF reading at ``distance_m``."""
        k = math.log(self.tof_std_b_m / self.tof_std_a_m) / (self.tof_point_b_m - self.tof_point_a_m)
        return self.tof_std_a_m * (1.0 + math.exp(k * (distance_m - self.tof_point_a_m)))


def _attitude_block(d0: float, d1: float, d2: float) -> list[list[float]]:
    """Second-order approximation of exp([−d]×) for Rodrigues parameters d (half angles):
    rotates the attitude-error covariance into a body frame turned by 2d (the paper's
    covariance correction; kalman_core.c uses it both after the gyro integration and
    after folding an update into the attitude)."""
    return [[1 - d1 * d1 / 2 - d2 * d2 / 2, d2 + d0 * d1 / 2, -d1 + d0 * d2 / 2],
            [-d2 + d0 * d1 / 2, 1 - d0 * d0 / 2 - d2 * d2 / 2, d0 + d1 * d2 / 2],
            [d1 + d0 * d2 / 2, -d0 + d1 * d2 / 2, 1 - d0 * d0 / 2 - d1 * d1 / 2]]


class KalmanEstimator(Estimator):
    """The firmware's EKF behind the common estimator interface (see the module docstring).

    ``filterpy.kalman.KalmanFilter`` holds x, P, Q and F. The measurement updates are its
    ``update`` specialised to the scalar measurements of this filter (:meth:`_scalar_update`;
    ``tests/flight/test_estimator.py`` checks it against filterpy's own update). What filterpy has
    no model for is written here: the nonlinear prediction of x and of the quaternion, the
    measurement Jacobians, the attitude fold and the firmware's covariance bounds.
    """

    def __init__(self, config: KalmanConfig = KalmanConfig()) -> None:
        self.config = config
        self._front = ImuFrontEnd(config.imu)
        kf = KalmanFilter(dim_x=_DIM, dim_z=1)
        kf.F = np.eye(_DIM)  # predict() fills in its other entries each time
        self._kf = kf
        self._fold = np.eye(_DIM)  # the fold's A: the identity but for the attitude block
        self._covariance_floor = np.full((_DIM, _DIM), -np.inf)
        np.fill_diagonal(self._covariance_floor, config.min_covariance)
        self._flow_k = config.flow_npix / config.flow_theta_pix  # per second of dt
        # kalmanCoreAddProcessNoise for one loop of dt_l = 1/rate; a prediction adds it
        # once per loop it spans (see KalmanConfig.process_noise_rate_hz).
        c = config
        dt_l = 1.0 / c.process_noise_rate_hz
        pos_xy = (c.proc_noise_acc_xy * dt_l * dt_l + c.proc_noise_vel * dt_l + c.proc_noise_pos) ** 2
        pos_z = (c.proc_noise_acc_z * dt_l * dt_l + c.proc_noise_vel * dt_l + c.proc_noise_pos) ** 2
        vel_xy = (c.proc_noise_acc_xy * dt_l + c.proc_noise_vel) ** 2
        vel_z = (c.proc_noise_acc_z * dt_l + c.proc_noise_vel) ** 2
        att_rp = (c.meas_noise_gyro_roll_pitch * dt_l + c.proc_noise_att) ** 2
        att_y = (c.meas_noise_gyro_yaw * dt_l + c.proc_noise_att) ** 2
        kf.Q = np.diag([pos_xy, pos_xy, pos_z, vel_xy, vel_xy, vel_z, att_rp, att_rp, att_y])
        self._noise: dict[int, np.ndarray] = {}  # loops → loops·Q (10 at 100 Hz)
        # Measurement Jacobian rows, kept: an update only rewrites its non-zero entries.
        self._h_range = np.zeros(_DIM)
        self._h_flow = (np.zeros(_DIM), np.zeros(_DIM))
        self._initial_q: Quat = (math.cos(config.initial_yaw / 2.0), 0.0, 0.0,
                                 math.sin(config.initial_yaw / 2.0))
        self._clock_started = False
        #: How often the filter has reset itself after leaving its bounds.
        self.resets = 0
        self._initialise(0)

    # -- set-up ---------------------------------------------------------------------------

    def _initialise(self, t_ns: int) -> None:
        """kalmanCoreInit: initial state and covariance (also the reset after divergence)."""
        c = self.config
        kf = self._kf
        kf.x = np.zeros((_DIM, 1))
        kf.x[X:Z + 1, 0] = c.initial_position
        kf.P = np.diag([c.std_initial_position_xy ** 2] * 2 + [c.std_initial_position_z ** 2]
                       + [c.std_initial_velocity ** 2] * 3
                       + [c.std_initial_attitude_roll_pitch ** 2] * 2
                       + [c.std_initial_attitude_yaw ** 2])
        self._q = self._initial_q
        self._r = body_to_world(self._q)
        self._t_ns = t_ns
        self._out_of_bounds = False
        self._accels: list[Vec3] = []  # filtered samples since the last prediction
        self._gyros: list[Vec3] = []
        self._changed(t_ns)

    # -- interface ------------------------------------------------------------------------

    @property
    def ready(self) -> bool:
        return self._front.calibrated

    def imu(self, reading: ImuReading) -> None:
        """Front end, then keep the filtered sample for the next prediction, which averages
        them (the firmware's axis3fSubSampler). Kept, not summed here: two list appends
        cost a fifth of six running sums in Python, and this runs at 1 kHz."""
        front = self._front
        if not front.push(reading):
            return
        if not self._clock_started:
            # First calibrated sample: the stabilizer (and the filter's clock) starts now.
            self._clock_started = True
            self._t_ns = reading.t_ns
        self._accels.append(front.accel)
        self._gyros.append(front.gyro)

    def predict(self, t_ns: int) -> None:
        """kalmanCorePredict + kalmanCoreAddProcessNoise over (last prediction, t_ns]."""
        if not self.ready:
            return
        if self._out_of_bounds:
            # estimator_kalman.c: a state out of bounds re-initialises the filter at the
            # start of the next loop (resetEstimation).
            self.resets += 1
            self._initialise(t_ns)
            return
        n = len(self._accels)
        dt = (t_ns - self._t_ns) * 1e-9
        if n == 0 or dt <= 0.0:
            return
        # Means of the samples (correctly rounded sums, the same on every Python).
        ax, ay, az = map(math.fsum, zip(*self._accels))
        gx, gy, gz = map(math.fsum, zip(*self._gyros))
        ax, ay, az, gx, gy, gz = ax / n, ay / n, az / n, gx / n, gy / n, gz / n
        self._accels = []
        self._gyros = []
        self._t_ns = t_ns

        kf = self._kf
        x, y, z, px, py, pz, _, _, _ = kf.x.ravel().tolist()
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._r
        gdt = GRAVITY * dt

        # Linearised dynamics (kalman_core.c predictDt; drag coefficients dragB are 0 for
        # the Crazyflie 2.x, platform_defaults.h): rows X..Z position, PX..PZ body
        # velocity, D0..D2 attitude error.
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = _attitude_block(
            gx * dt / 2.0, gy * dt / 2.0, gz * dt / 2.0)
        # F's entries that are not constant, in the row-major order of _F_ENTRIES (the
        # rest of F is the identity's): one numpy call fills them in.
        kf.F.flat[_F_ENTRIES] = (
            r00 * dt, r01 * dt, r02 * dt,
            (py * r02 - pz * r01) * dt, (pz * r00 - px * r02) * dt, (px * r01 - py * r00) * dt,
            r10 * dt, r11 * dt, r12 * dt,
            (py * r12 - pz * r11) * dt, (pz * r10 - px * r12) * dt, (px * r11 - py * r10) * dt,
            r20 * dt, r21 * dt, r22 * dt,
            (py * r22 - pz * r21) * dt, (pz * r20 - px * r22) * dt, (px * r21 - py * r20) * dt,
            gz * dt, -gy * dt, gdt * r22, -gdt * r21,
            -gz * dt, gx * dt, -gdt * r22, gdt * r20,
            gy * dt, -gx * dt, gdt * r21, -gdt * r20,
            a00, a01, a02, a10, a11, a12, a20, a21, a22)
        # filterpy's predict() propagates x linearly (x ← F x); the Crazyflie's x is
        # propagated nonlinearly below, so only the covariance half runs on filterpy's
        # F, P and Q. The firmware's process noise: n loops' worth of its per-loop terms.
        loops = max(1, round(dt * self.config.process_noise_rate_hz))
        noise = self._noise.get(loops)
        if noise is None:
            noise = self._noise[loops] = loops * kf.Q
        # (ndarray.dot rather than @ throughout: the same BLAS call behind less dispatch,
        # which is most of the cost on 9×9 matrices.)
        kf.P = kf.F.dot(kf.P).dot(kf.F.T) + noise

        if self.flying:
            # In flight the accelerometer sees thrust (body z) plus drag; the horizontal
            # components carry no attitude information, so only a_z is integrated.
            ax = ay = 0.0
        dt2 = dt * dt / 2.0
        dx, dy, dz = px * dt + ax * dt2, py * dt + ay * dt2, pz * dt + az * dt2
        new_x = x + r00 * dx + r01 * dy + r02 * dz
        new_y = y + r10 * dx + r11 * dy + r12 * dz
        new_z = z + r20 * dx + r21 * dy + r22 * dz - GRAVITY * dt2
        # Body velocity: specific force − ω × v − gravity in body (Rᵀ e3 = third row of R).
        new_px = px + dt * (ax + gz * py - gy * pz - GRAVITY * r20)
        new_py = py + dt * (ay - gz * px + gx * pz - GRAVITY * r21)
        new_pz = pz + dt * (az + gy * px - gx * py - GRAVITY * r22)
        kf.x[:PZ + 1, 0] = (new_x, new_y, new_z, new_px, new_py, new_pz)

        q = rotate_by(self._q, gx * dt, gy * dt, gz * dt)
        if not self.flying and self.config.attitude_reversion > 0.0:
            keep, pull = 1.0 - self.config.attitude_reversion, self.config.attitude_reversion
            q = normalised(tuple(keep * a + pull * b for a, b in zip(q, self._initial_q)))
        self._q = q
        self._r = body_to_world(q)
        self._bound_covariance()
        self._check_bounds(new_x, new_y, new_z, new_px, new_py, new_pz)
        self._changed(t_ns)

    def range(self, reading: RangeReading) -> None:
        """kalmanCoreUpdateWithTof: distance along body −z to the floor, ``z / R22``."""
        c = self.config
        d = reading.distance_m
        r22 = self._r[2][2]
        if not self.ready or not d < c.tof_outlier_m or not r22 > c.tof_min_r22:
            return
        h = self._h_range
        h[Z] = 1.0 / r22
        self._scalar_update(h, d - self._kf.x[Z, 0] / r22, c.tof_std_m(d))
        self._after_updates(reading.t_ns)

    def flow(self, reading: FlowReading) -> None:
        """kalmanCoreUpdateWithFlow: two scalar updates on the pixel counts.

        Predicted model pixels over dt (the SITL flow sensor's formula, module docstring of
        ``sitl.sensors.flow``): ``nx = dt·Npix/θpix·(v_bx·R22/z − ω_y)``,
        ``ny = dt·Npix/θpix·(v_by·R22/z + ω_x)``; measured = counts · FLOW_RESOLUTION.
        """
        c = self.config
        nx, ny = reading.dpixel_x, reading.dpixel_y
        if (not self.ready or not abs(nx) < c.flow_outlier_counts
                or not abs(ny) < c.flow_outlier_counts):
            return
        _, _, z, px, py, _, _, _, _ = self._kf.x.ravel().tolist()
        z_g = max(z, c.flow_min_height_m)
        r22 = self._r[2][2]
        wx, wy, _ = self._front.gyro
        k = reading.dt_s * self._flow_k
        std = c.flow_std_counts * c.flow_resolution
        # Both rows use the state before either update, as mm_flow.c does.
        hx, hy = self._h_flow
        hx[Z] = -k * r22 * px / (z_g * z_g)
        hx[PX] = k * r22 / z_g
        hy[Z] = -k * r22 * py / (z_g * z_g)
        hy[PY] = k * r22 / z_g
        self._scalar_update(hx, nx * c.flow_resolution - k * (px * r22 / z_g - wy), std)
        self._scalar_update(hy, ny * c.flow_resolution - k * (py * r22 / z_g + wx), std)
        self._after_updates(reading.t_ns)

    def estimate(self) -> StateEstimate:
        if self._snapshot is None:
            self._snapshot = self._take_snapshot()
        t_ns, position, velocity, q, euler, pos_var, vel_var, att_var = self._snapshot
        return StateEstimate(t_ns, position, velocity, q, euler, self._front.gyro,
                             pos_var, vel_var, att_var)

    def diverged(self) -> bool:
        """True from the moment position or body velocity leave the supervisor's bounds
        (kalman_supervisor.c) until the reset at the next :meth:`predict`."""
        return self._out_of_bounds

    # -- internals ------------------------------------------------------------------------

    def _scalar_update(self, h: np.ndarray, innovation: float, std: float) -> None:
        """kalmanCoreScalarUpdate: one update with Jacobian row ``h`` (shape 9), the
        residual ``innovation`` = measured − h(x) of the nonlinear model and noise ``std``.

        The firmware, like filterpy's ``KalmanFilter.update``, evaluates the Joseph form
        (I − K H) P (I − K H)ᵀ + K R Kᵀ. With the optimal gain K = φ/s (φ = P Hᵀ, s =
        H P Hᵀ + R, a scalar) it equals P − φφᵀ/s exactly — expanded, the K H P Hᵀ Kᵀ and
        K R Kᵀ terms sum to φφᵀ/s — and written so it takes half the numpy calls (each
        costs as much as ~40 float operations in Python) and is symmetric by construction
        (φᵢφⱼ = φⱼφᵢ), so the bounds need not symmetrise it. P stays positive semi-definite
        (s > H P Hᵀ); ``tests/flight/test_estimator.py`` checks the posterior against filterpy's
        own update.
        """
        kf = self._kf
        p = kf.P
        ph = p.dot(h)
        s = float(ph.dot(h)) + std * std
        x = kf.x.ravel()  # a view of the (9, 1) state
        x += ph * (innovation / s)
        update = ph.reshape(_DIM, 1) * ph  # φφᵀ, entry by entry φᵢφⱼ
        update *= -1.0 / s
        update += p
        self._clamp_covariance(update)

    def _after_updates(self, t_ns: int) -> None:
        x = self._kf.x.ravel().tolist()
        self._fold_attitude(*x[D0:])
        self._check_bounds(*x[:PZ + 1])  # the fold leaves position and velocity as they are
        self._changed(t_ns)

    def _fold_attitude(self, v0: float, v1: float, v2: float) -> None:
        """kalmanCoreFinalize: turn the quaternion by the attitude error (v0, v1, v2), rotate
        P to the new attitude (the covariance correction), zero the error."""
        kf = self._kf
        big = max(abs(v0), abs(v1), abs(v2))
        if _FOLD_MIN_RAD < big < _FOLD_MAX_RAD:
            self._q = rotate_by(self._q, v0, v1, v2)
            # A P Aᵀ with A the identity but for the attitude block M (rows and columns
            # D0..D2). d = tan(|v|/2)·v/|v| ≈ v/2 for update-sized errors.
            a = self._fold
            a[D0:, D0:] = _attitude_block(v0 / 2.0, v1 / 2.0, v2 / 2.0)
            kf.P = a.dot(kf.P).dot(a.T)
            self._r = body_to_world(self._q)
            # The firmware bounds P here whether it turned or not; unturned, P is as the
            # last update left it, already bounded, and bounding is idempotent.
            self._bound_covariance()
        kf.x[D0:] = 0.0

    def _bound_covariance(self) -> None:
        """Symmetrise P and clamp it as kalman_core.c does (:meth:`_clamp_covariance`)."""
        p = self._kf.P
        p = p + p.T  # a fresh array: the in-place steps of the clamp touch nothing else
        p *= 0.5
        self._clamp_covariance(p)

    def _clamp_covariance(self, p: np.ndarray) -> None:
        """P ← ``p`` (symmetric, not shared: changed in place) with every entry at most
        MAX_COVARIANCE (NaN included) and the diagonal at least MIN_COVARIANCE."""
        np.fmin(p, self.config.max_covariance, out=p)  # fmin, unlike minimum, maps NaN
        # The floor is MIN_COVARIANCE on the diagonal and -inf elsewhere: one call bounds
        # the diagonal and leaves the rest as it is.
        np.fmax(p, self._covariance_floor, out=p)
        self._kf.P = p

    def _check_bounds(self, x: float, y: float, z: float, px: float, py: float,
                      pz: float) -> None:
        """Position (m) and body velocity (m/s) against the supervisor's bounds."""
        c = self.config
        # Written as "within" so that a NaN counts as out of bounds.
        if not (abs(x) <= c.max_position and abs(y) <= c.max_position
                and abs(z) <= c.max_position and abs(px) <= c.max_velocity
                and abs(py) <= c.max_velocity and abs(pz) <= c.max_velocity):
            self._out_of_bounds = True

    def _changed(self, t_ns: int) -> None:
        """The state now describes ``t_ns``; the output is rebuilt when next asked for."""
        self._state_t_ns = t_ns
        self._snapshot = None

    def _take_snapshot(self) -> tuple:
        """The state in the output's frames, built at most once per predict/update so that
        :meth:`estimate` (called at controller rates) mostly just adds the latest body rates.

        Plain floats: the world-velocity variance, diag(R Σ Rᵀ) of the body-velocity block
        Σ, is 3×3 algebra that costs less written out than as numpy calls."""
        kf = self._kf
        x, y, z, px, py, pz, _, _, _ = kf.x.ravel().tolist()
        (vxx, vxy, vxz, vyy, vyz, vzz,
         pxx, pyy, pzz, axx, ayy, azz) = kf.P.ravel()[_SNAPSHOT_P].tolist()
        velocity = []
        vel_var = []
        for a, b, c in self._r:
            # Row (a, b, c) of R: v = R·v_body, and its variance R Σ Rᵀ (Σ symmetric).
            velocity.append(a * px + b * py + c * pz)
            vel_var.append(a * a * vxx + b * b * vyy + c * c * vzz
                           + 2.0 * (a * b * vxy + a * c * vxz + b * c * vyz))
        return (self._state_t_ns, (x, y, z), tuple(velocity), self._q,
                euler_from_quaternion(self._q), (pxx, pyy, pzz), tuple(vel_var),
                (axx, ayy, azz))
