"""The EKF's speed per call beside filterpy doing the same covariance algebra, in one run.

    python -m bench.estimator [--repeats N]

Rows, µs per call (each call timed on its own, ``perf_counter_ns`` around it; the median
over repeats of a block's mean; the two sides alternate within each repeat, so machine
noise hits both alike):

* predict: ``KalmanEstimator.predict`` after ten IMU samples (one 100 Hz cycle of the
  firmware's: F from the mean sample, P ← F P Fᵀ + Q, the nonlinear state and quaternion,
  the covariance bounds), against filterpy's ``KalmanFilter.predict`` on the same 9×9 F
  and Q (x ← F x, P ← F P Fᵀ + Q, nothing else);
* flow update: ``KalmanEstimator.flow`` (two scalar updates, the attitude fold, the
  bounds), against two filterpy ``update`` calls with a 1×9 H (the Joseph form);
* ToF update: ``KalmanEstimator.range`` (one scalar update and the fold), against one
  filterpy ``update``.

The estimator does more per call than its anchor, so a ratio above 1 is a lower bound on
what the compiled kernels (``flight.estimator.ekf_kernels``) gain over numpy/BLAS calls.
The IMU samples before each predict are not timed.
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time
from collections.abc import Callable

import numpy as np
from filterpy.kalman import KalmanFilter

from flight.estimator.ekf import GRAVITY, KalmanEstimator, warm_up
from flight.messages import FlowReading, ImuReading, RangeReading

BLOCK = 200        # calls timed together
REPEATS = 15
_PERIOD_NS = 10_000_000   # the 100 Hz prediction
_IMU_NS = 1_000_000


def _ready_estimator() -> tuple[KalmanEstimator, int]:
    """An estimator past its gyro calibration, flying, and its clock (ns)."""
    ekf = KalmanEstimator()
    t_ns = 0
    while not ekf.ready:
        t_ns += _IMU_NS
        ekf.imu(ImuReading(t_ns, (0.0, 0.0, 0.0), (0.0, 0.0, GRAVITY)))
    ekf.flying = True
    return ekf, t_ns


def _filterpy_twin() -> KalmanFilter:
    """filterpy's filter on a 9-state covariance, F and Q of a prediction's size (seeded
    values: the time does not depend on them)."""
    kf = KalmanFilter(dim_x=9, dim_z=1)
    rng = np.random.default_rng(0)
    a = rng.normal(size=(9, 9))
    kf.P = a @ a.T * 1e-3 + np.eye(9) * 1e-2
    kf.F = np.eye(9) + rng.normal(size=(9, 9)) * 0.01
    kf.Q = np.eye(9) * 1e-6
    kf.R = np.array([[0.04]])
    return kf


def _timed(call: Callable[[], object], before: Callable[[], object] = lambda: None
           ) -> Callable[[], int]:
    """``call`` timed alone (ns), after the untimed ``before``."""
    def run() -> int:
        before()
        start = time.perf_counter_ns()
        call()
        return time.perf_counter_ns() - start
    return run


def _cases() -> dict[str, tuple[Callable[[], int], Callable[[], int]]]:
    """name → (the estimator's call, filterpy's), each returning its own time (ns)."""
    ekf, clock = _ready_estimator()
    kf = _filterpy_twin()
    p0 = kf.P.copy()

    def fresh_covariance() -> None:  # filterpy's P would grow without bound over the calls
        kf.P = p0.copy()
    h = np.zeros((1, 9))
    h[0, 2], h[0, 3] = -0.5, 3.0
    z = np.array([[0.1]])
    state = {"t_ns": clock}

    def predict() -> int:
        t0 = state["t_ns"]
        for k in range(1, 11):  # the cycle's IMU samples, untimed
            ekf.imu(ImuReading(t0 + k * _IMU_NS, (0.01, -0.02, 0.03), (0.1, -0.1, GRAVITY)))
        state["t_ns"] = t0 + _PERIOD_NS
        start = time.perf_counter_ns()
        ekf.predict(state["t_ns"])
        return time.perf_counter_ns() - start

    def update_twice() -> None:
        kf.update(z, H=h)
        kf.update(z, H=h)

    # Readings that alternate, so that every update moves the state and folds the attitude.
    flows = itertools.cycle([FlowReading(clock, 1.5, -0.5, 0.01),
                             FlowReading(clock, -1.5, 0.5, 0.01)])
    tofs = itertools.cycle([RangeReading(clock, 0.8), RangeReading(clock, 1.2)])
    return {"predict": (predict, _timed(kf.predict, fresh_covariance)),
            "flow update (2 scalar updates)": (_timed(lambda: ekf.flow(next(flows))),
                                               _timed(update_twice, fresh_covariance)),
            "ToF update (1 scalar update)": (_timed(lambda: ekf.range(next(tofs))),
                                             _timed(lambda: kf.update(z, H=h),
                                                    fresh_covariance))}


def run_bench(repeats: int = REPEATS, block: int = BLOCK) -> list[dict]:
    """One row per case: µs per call of ours and filterpy's, and filterpy / ours."""
    warm_up()
    rows = []
    for name, (ours, theirs) in _cases().items():
        times: dict[str, list[float]] = {"ours": [], "filterpy": []}
        for timed in [False] + [True] * repeats:
            for side, call in (("ours", ours), ("filterpy", theirs)):
                total_ns = sum(call() for _ in range(block))
                if timed:
                    times[side].append(total_ns / 1e3 / block)
        us = {side: statistics.median(v) for side, v in times.items()}
        rows.append({"case": name, "ours_us": us["ours"], "filterpy_us": us["filterpy"],
                     "speedup": us["filterpy"] / us["ours"]})
    return rows


def format_table(rows: list[dict], repeats: int) -> str:
    lines = [f"EKF per call, median of {repeats} repeats of {BLOCK} calls",
             f"{'':34}{'ours µs':>9}{'filterpy µs':>13}{'ratio':>7}"]
    for r in rows:
        lines.append(f"{r['case']:34}{r['ours_us']:>9.2f}{r['filterpy_us']:>13.2f}"
                     f"{r['speedup']:>7.2f}")
    lines.append("ratio = filterpy / ours; ours does more per call than filterpy's step "
                 "(the state, quaternion, fold and bounds besides the covariance)")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.estimator", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=REPEATS)
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats must be positive")
    print(format_table(run_bench(args.repeats), args.repeats))


if __name__ == "__main__":
    main()
