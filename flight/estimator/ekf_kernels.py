"""The EKF's numeric core (``flight.estimator.ekf``), compiled with numba: one kernel per
firmware function of ``kalman_core.c``, working in place on the filter's arrays.

Why compiled: on 9×9 matrices each numpy call costs ~1 µs of dispatch against a few ns
of arithmetic, and a prediction or a flow update is 10-20 such steps; a kernel call costs
~0.1-0.3 µs and its loops are a few thousand flops (~1 µs).

The filter's arrays (all float64, owned by the estimator, changed in place):

- ``x`` (9,): the state, indices ``X``… (kalman_core.h KC_STATE_*): world position (m),
  body velocity (m/s), body-axis attitude error (rad);
- ``p`` (9, 9): its covariance;
- ``q`` (4,): the attitude quaternion (w, x, y, z), body → world;
- ``r`` (3, 3): the body → world rotation matrix of ``q`` (kept: every step reads it).

Every kernel sums in a fixed index order (plain loops, row by column), so its results do
not depend on the BLAS build, and differ from numpy's BLAS products by rounding only:
``tests/flight/test_ekf_kernels.py`` compares the kernels with filterpy's KalmanFilter
to 1e-12 relative, and a whole flight's estimates stay within ~1e-15 of the numpy
algebra's. The quaternion helpers are the formulas of
``flight.estimator.quaternion`` (the Mahony filter's, on tuples), repeated here because
numba can only inline compiled functions of the same module into a cached kernel (its
cache checks only the file of the kernel it compiled); a test checks that both agree
bit for bit.

Compiled settings: ``cache=True`` (machine code kept between processes in this
package's ``__pycache__``, or numba's per-user cache where that is read-only), ``error_model="numpy"`` (a division by zero gives inf/NaN as numpy does, so a
diverging filter trips the supervisor's bounds instead of raising), no fastmath (IEEE
order of operations, as the firmware's C without -ffast-math). A kernel compiles on its
first call in a process that finds no cached code for it (after an install or an edit of
this file: ~3 s of one core, said in one line on stderr), and loads in ~0.2 s otherwise;
``flight.estimator.ekf.warm_up`` does either for all of them up front.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from link.compile_notice import announce_compiles

#: physicalConstants.h GRAVITY_MAGNITUDE (m/s²), the firmware's value.
GRAVITY = 9.81
#: kalman_core.c: attitude errors below this (rad) are not worth folding in; above the
#: upper limit they are garbage and skipped.
FOLD_MIN_RAD = 0.1e-3
FOLD_MAX_RAD = 10.0
#: kalman_core.c EPS: keeps the rotation axis defined at zero rotation.
_EPS = 1e-6

# State indices (kalman_core.h KC_STATE_*).
X, Y, Z, PX, PY, PZ, D0, D1, D2 = range(9)
DIM = 9

#: Indices into ``limits``, the float64 array of the filter's bounds: kalman_core.c
#: MAX_COVARIANCE / MIN_COVARIANCE (on P's entries / diagonal), kalman_supervisor.c
#: maxPosition (m) / maxVelocity (m/s). An array rather than a NamedTuple: numba takes
#: an array argument in ~0.05 µs, a NamedTuple in ~0.5 µs.
MAX_COVARIANCE, MIN_COVARIANCE, MAX_POSITION, MAX_VELOCITY = range(4)


def _kernel(function):
    return numba.njit(cache=True, error_model="numpy")(function)


# The pause of a first compile is said in one line on stderr (module docstring).
announce_compiles(__name__, f"{__name__}: compiling the EKF's kernels (once after an install "
                            "or a change, ~3 s)")


# -- quaternion helpers (flight.estimator.quaternion's formulas) ----------------------------

@_kernel
def normalised(w, x, y, z):
    """q / (|q| + EPS), as ``quaternion.normalised``."""
    norm = math.sqrt(w * w + x * x + y * y + z * z) + _EPS
    return w / norm, x / norm, y / norm, z / norm


@_kernel
def rotate_by(q, vx, vy, vz):
    """q ⊗ exp(v/2), normalised, as ``quaternion.rotate_by``: the array q turned by the
    body-axis rotation vector v (rad); returns the new quaternion as a tuple."""
    angle = math.sqrt(vx * vx + vy * vy + vz * vz) + _EPS
    ca = math.cos(angle / 2.0)
    sa = math.sin(angle / 2.0) / angle
    dw, dx, dy, dz = ca, sa * vx, sa * vy, sa * vz
    w, x, y, z = q[0], q[1], q[2], q[3]
    return normalised(w * dw - x * dx - y * dy - z * dz,
                      w * dx + x * dw + y * dz - z * dy,
                      w * dy - x * dz + y * dw + z * dx,
                      w * dz + x * dy - y * dx + z * dw)


@_kernel
def set_attitude(q, r, w, x, y, z):
    """q ← (w, x, y, z) and r ← its body → world matrix (``quaternion.body_to_world``)."""
    q[0], q[1], q[2], q[3] = w, x, y, z
    r[0, 0] = w * w + x * x - y * y - z * z
    r[0, 1] = 2 * (x * y - w * z)
    r[0, 2] = 2 * (x * z + w * y)
    r[1, 0] = 2 * (x * y + w * z)
    r[1, 1] = w * w - x * x + y * y - z * z
    r[1, 2] = 2 * (y * z - w * x)
    r[2, 0] = 2 * (x * z - w * y)
    r[2, 1] = 2 * (y * z + w * x)
    r[2, 2] = w * w - x * x - y * y + z * z


@_kernel
def euler(q):
    """(roll, pitch, yaw) in rad, ZYX, of the array q (``quaternion.euler_from_quaternion``)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    sin_pitch = -2.0 * (x * z - w * y)
    # Python's max(-1, min(1, s)) spelled out (numba's min/max differ from it on NaN).
    sin_pitch = sin_pitch if sin_pitch < 1.0 else 1.0
    sin_pitch = sin_pitch if sin_pitch > -1.0 else -1.0
    return (math.atan2(2.0 * (y * z + w * x), w * w - x * x - y * y + z * z),
            math.asin(sin_pitch),
            math.atan2(2.0 * (x * y + w * z), w * w + x * x - y * y - z * z))


# -- covariance algebra -----------------------------------------------------------------------

@_kernel
def attitude_block(m, row, d0, d1, d2):
    """Write into ``m[row:row+3, row:row+3]`` the second-order approximation of exp([−d]×)
    for Rodrigues parameters d (half angles): it rotates the attitude-error covariance into
    a body frame turned by 2d (the paper's covariance correction; kalman_core.c uses it
    both after the gyro integration and after folding an update into the attitude)."""
    m[row, row] = 1 - d1 * d1 / 2 - d2 * d2 / 2
    m[row, row + 1] = d2 + d0 * d1 / 2
    m[row, row + 2] = -d1 + d0 * d2 / 2
    m[row + 1, row] = -d2 + d0 * d1 / 2
    m[row + 1, row + 1] = 1 - d0 * d0 / 2 - d2 * d2 / 2
    m[row + 1, row + 2] = d0 + d1 * d2 / 2
    m[row + 2, row] = d1 + d0 * d2 / 2
    m[row + 2, row + 1] = -d0 + d1 * d2 / 2
    m[row + 2, row + 2] = 1 - d0 * d0 / 2 - d1 * d1 / 2


@_kernel
def sandwich(p, a):
    """P ← (A P) Aᵀ in place (9×9; sums over k in index order)."""
    ap = np.empty((DIM, DIM))
    for i in range(DIM):
        for j in range(DIM):
            acc = 0.0
            for k in range(DIM):
                acc += a[i, k] * p[k, j]
            ap[i, j] = acc
    for i in range(DIM):
        for j in range(DIM):
            acc = 0.0
            for k in range(DIM):
                acc += ap[i, k] * a[j, k]
            p[i, j] = acc


@_kernel
def clamp_covariance(p, limits):
    """Every entry of P at most MAX_COVARIANCE (NaN included), the diagonal at least
    MIN_COVARIANCE (kalman_core.c's bounds; P already symmetric)."""
    top, floor = limits[MAX_COVARIANCE], limits[MIN_COVARIANCE]
    for i in range(DIM):
        for j in range(DIM):
            if not p[i, j] <= top:  # "not ≤" so that NaN is clamped too
                p[i, j] = top
        if p[i, i] < floor:
            p[i, i] = floor


@_kernel
def bound_covariance(p, limits):
    """Symmetrise P, (P + Pᵀ)/2, then clamp it (:func:`clamp_covariance`)."""
    for i in range(DIM):
        for j in range(i + 1, DIM):
            mean = (p[i, j] + p[j, i]) * 0.5
            p[i, j] = mean
            p[j, i] = mean
    clamp_covariance(p, limits)


@_kernel
def within_bounds(x, limits):
    """Position and body velocity inside the supervisor's bounds (False for NaN)."""
    for i in range(X, Z + 1):
        if not abs(x[i]) <= limits[MAX_POSITION]:
            return False
    for i in range(PX, PZ + 1):
        if not abs(x[i]) <= limits[MAX_VELOCITY]:
            return False
    return True


# -- kalman_core.c ----------------------------------------------------------------------------

@_kernel
def transition(f, x, r, gyro, dt):
    """F ← the linearised dynamics over ``dt`` s with mean body rates ``gyro`` (rad/s)
    (kalman_core.c predictDt's A; the drag coefficients dragB are 0 for the Crazyflie
    2.x, platform_defaults.h): rows X..Z position, PX..PZ body velocity, D0..D2 attitude
    error; every entry of ``f`` is written."""
    gx, gy, gz = gyro
    px, py, pz = x[PX], x[PY], x[PZ]
    gdt = GRAVITY * dt
    f[:, :] = 0.0
    for i in range(DIM):
        f[i, i] = 1.0
    for i in range(3):
        # Position from body velocity (R·dt) and from the attitude error (−R [v]× dt).
        ri0, ri1, ri2 = r[i, 0], r[i, 1], r[i, 2]
        f[X + i, PX] = ri0 * dt
        f[X + i, PY] = ri1 * dt
        f[X + i, PZ] = ri2 * dt
        f[X + i, D0] = (py * ri2 - pz * ri1) * dt
        f[X + i, D1] = (pz * ri0 - px * ri2) * dt
        f[X + i, D2] = (px * ri1 - py * ri0) * dt
    # Body velocity: −ω × v and gravity seen from the tilted body.
    f[PX, PY], f[PX, PZ], f[PX, D1], f[PX, D2] = gz * dt, -gy * dt, gdt * r[2, 2], -gdt * r[2, 1]
    f[PY, PX], f[PY, PZ], f[PY, D0], f[PY, D2] = -gz * dt, gx * dt, -gdt * r[2, 2], gdt * r[2, 0]
    f[PZ, PX], f[PZ, PY], f[PZ, D0], f[PZ, D1] = gy * dt, -gx * dt, gdt * r[2, 1], -gdt * r[2, 0]
    attitude_block(f, D0, gx * dt / 2.0, gy * dt / 2.0, gz * dt / 2.0)


@_kernel
def predict(x, p, q, r, accel, gyro, dt, noise, flying, initial_q, reversion, limits):
    """kalmanCorePredict + kalmanCoreAddProcessNoise over ``dt`` s from the mean filtered
    IMU sample (``accel`` m/s², ``gyro`` rad/s, body): P ← F P Fᵀ + noise (``noise``:
    the diagonal of the process noise over dt), then the nonlinear propagation of x and
    of the quaternion, then the covariance bounds. Returns whether position and velocity
    stay within the supervisor's bounds."""
    f = np.empty((DIM, DIM))
    transition(f, x, r, gyro, dt)
    sandwich(p, f)
    for i in range(DIM):
        p[i, i] += noise[i]

    ax, ay, az = accel
    gx, gy, gz = gyro
    if flying:
        # In flight the accelerometer sees thrust (body z) plus drag; the horizontal
        # components carry no attitude information, so only a_z is integrated.
        ax = ay = 0.0
    px, py, pz = x[PX], x[PY], x[PZ]
    dt2 = dt * dt / 2.0
    dx, dy, dz = px * dt + ax * dt2, py * dt + ay * dt2, pz * dt + az * dt2
    x[X] = x[X] + r[0, 0] * dx + r[0, 1] * dy + r[0, 2] * dz
    x[Y] = x[Y] + r[1, 0] * dx + r[1, 1] * dy + r[1, 2] * dz
    x[Z] = x[Z] + r[2, 0] * dx + r[2, 1] * dy + r[2, 2] * dz - GRAVITY * dt2
    # Body velocity: specific force − ω × v − gravity in body (Rᵀ e3 = third row of R).
    x[PX] = px + dt * (ax + gz * py - gy * pz - GRAVITY * r[2, 0])
    x[PY] = py + dt * (ay - gz * px + gx * pz - GRAVITY * r[2, 1])
    x[PZ] = pz + dt * (az + gy * px - gx * py - GRAVITY * r[2, 2])

    w, qx, qy, qz = rotate_by(q, gx * dt, gy * dt, gz * dt)
    if not flying and reversion > 0.0:
        keep = 1.0 - reversion
        w, qx, qy, qz = normalised(keep * w + reversion * initial_q[0],
                                   keep * qx + reversion * initial_q[1],
                                   keep * qy + reversion * initial_q[2],
                                   keep * qz + reversion * initial_q[3])
    set_attitude(q, r, w, qx, qy, qz)
    bound_covariance(p, limits)
    return within_bounds(x, limits)


@_kernel
def scalar_update(x, p, h, innovation, std, limits):
    """kalmanCoreScalarUpdate: one update with Jacobian row ``h`` (9,), the residual
    ``innovation`` = measured − h(x) of the nonlinear model and noise ``std``; then the
    covariance clamp.

    The firmware, like filterpy's ``KalmanFilter.update``, evaluates the Joseph form
    (I − K H) P (I − K H)ᵀ + K R Kᵀ. With the optimal gain K = φ/s (φ = P Hᵀ, s =
    H P Hᵀ + R, a scalar) it equals P − φφᵀ/s exactly — expanded, the K H P Hᵀ Kᵀ and
    K R Kᵀ terms sum to φφᵀ/s — which is a ninth of the flops and symmetric by
    construction (φᵢφⱼ = φⱼφᵢ), so the bounds need not symmetrise it. P stays positive
    semi-definite (s > H P Hᵀ).
    """
    phi = np.empty(DIM)
    s = 0.0
    for i in range(DIM):
        acc = 0.0
        for j in range(DIM):
            acc += p[i, j] * h[j]
        phi[i] = acc
        s += acc * h[i]
    s += std * std
    gain = innovation / s
    shrink = -1.0 / s
    for i in range(DIM):
        x[i] += phi[i] * gain
        for j in range(DIM):
            p[i, j] += phi[i] * phi[j] * shrink
    clamp_covariance(p, limits)


@_kernel
def update_with_tof(x, p, r, distance, std, min_r22, limits):
    """kalmanCoreUpdateWithTof: distance (m) along body −z to the floor, predicted as
    ``z / R22``. Returns False (and leaves the filter) when tilted past R22 ≤ ``min_r22``."""
    r22 = r[2, 2]
    if not r22 > min_r22:
        return False
    h = np.zeros(DIM)
    h[Z] = 1.0 / r22
    scalar_update(x, p, h, distance - x[Z] / r22, std, limits)
    return True


@_kernel
def update_with_flow(x, p, r, measured_x, measured_y, k, wx, wy, std, min_height, limits):
    """kalmanCoreUpdateWithFlow: two scalar updates on the measured model pixels (counts ·
    FLOW_RESOLUTION) over a reading, with ``k`` = dt·Npix/θpix (pixels per rad) and the
    filtered body rates ``wx``, ``wy`` (rad/s); ``std`` in model pixels.

    Predicted pixels (the SITL flow sensor's formula, module docstring of
    ``sitl.sensors.flow``): ``nx = k·(v_bx·R22/z − ω_y)``, ``ny = k·(v_by·R22/z + ω_x)``,
    with z at least ``min_height`` (m). Both rows use the state before either update, as
    mm_flow.c does.
    """
    z = x[Z]
    z_g = min_height if min_height > z else z  # Python's max(z, min_height), NaN included
    px, py = x[PX], x[PY]
    r22 = r[2, 2]
    hx = np.zeros(DIM)
    hy = np.zeros(DIM)
    hx[Z] = -k * r22 * px / (z_g * z_g)
    hx[PX] = k * r22 / z_g
    hy[Z] = -k * r22 * py / (z_g * z_g)
    hy[PY] = k * r22 / z_g
    scalar_update(x, p, hx, measured_x - k * (px * r22 / z_g - wy), std, limits)
    scalar_update(x, p, hy, measured_y - k * (py * r22 / z_g + wx), std, limits)


@_kernel
def finalize(x, p, q, r, limits):
    """kalmanCoreFinalize: turn the quaternion by the attitude error (D0, D1, D2), rotate P
    to the new attitude (the covariance correction), zero the error. Returns whether
    position and velocity are within the supervisor's bounds."""
    v0, v1, v2 = x[D0], x[D1], x[D2]
    # Python's max(|v0|, |v1|, |v2|) spelled out: a NaN first keeps it NaN (no fold).
    big = abs(v0)
    big = abs(v1) if abs(v1) > big else big
    big = abs(v2) if abs(v2) > big else big
    if FOLD_MIN_RAD < big < FOLD_MAX_RAD:
        w, qx, qy, qz = rotate_by(q, v0, v1, v2)
        set_attitude(q, r, w, qx, qy, qz)
        # A P Aᵀ with A the identity but for the attitude block (rows and columns
        # D0..D2). d = tan(|v|/2)·v/|v| ≈ v/2 for update-sized errors.
        a = np.eye(DIM)
        attitude_block(a, D0, v0 / 2.0, v1 / 2.0, v2 / 2.0)
        sandwich(p, a)
        # The firmware bounds P here whether it turned or not; unturned, P is as the
        # last update left it, already bounded, and bounding is idempotent.
        bound_covariance(p, limits)
    x[D0] = x[D1] = x[D2] = 0.0
    return within_bounds(x, limits)


@_kernel
def snapshot(x, p, q, r):
    """The state in the output's frames: position (m, world), world velocity (m/s, R·v),
    the quaternion, Euler angles (rad), and the variances of position, of the world
    velocity (diag(R Σ Rᵀ) of the body-velocity block Σ) and of the attitude error."""
    vx, var_x = world_velocity(x, p, r, 0)
    vy, var_y = world_velocity(x, p, r, 1)
    vz, var_z = world_velocity(x, p, r, 2)
    return ((x[X], x[Y], x[Z]), (vx, vy, vz), (q[0], q[1], q[2], q[3]), euler(q),
            (p[X, X], p[Y, Y], p[Z, Z]), (var_x, var_y, var_z),
            (p[D0, D0], p[D1, D1], p[D2, D2]))


@_kernel
def world_velocity(x, p, r, axis):
    """World velocity along ``axis`` (m/s), row (a, b, c) of R times the body velocity,
    and its variance: that row of R Σ Rᵀ's diagonal (Σ symmetric)."""
    a, b, c = r[axis, 0], r[axis, 1], r[axis, 2]
    vxx, vxy, vxz = p[PX, PX], p[PX, PY], p[PX, PZ]
    vyy, vyz, vzz = p[PY, PY], p[PY, PZ], p[PZ, PZ]
    return (a * x[PX] + b * x[PY] + c * x[PZ],
            a * a * vxx + b * b * vyy + c * c * vzz
            + 2.0 * (a * b * vxy + a * c * vxz + b * c * vyz))
