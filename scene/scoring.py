"""Scoring pose estimates against the truth: the errors, MAE, bias and R² of (x, y, z, phi)
predictions of the target's pose in the drone's ``base`` frame.

Pure functions of numpy arrays (no log reading, no torch, no MCAP), so that the world's
summary (``sitl.world``), the flight-log tools (``tools.flightlog``) and
the held-out evaluation (``perception.evaluate``) all compute the same numbers.

**Poses** are (x, y, z, phi) of the target in the drone's ``base`` frame: m, m, m, rad, in
the order of :data:`link.camera_geometry.OUTPUTS`; arrays are N x 4.

**Matching** (docs/reference.md §9): a prediction is scored against the truth of the same
camera frame, found by *capture time*, exactly (integer ns), never by arrival time
(:func:`match_by_capture`). A prediction not flagged valid, or with a null (NaN) output,
is *invalid*; a valid one with no truth of its capture time is *unmatched*; both are
counted and left out (:func:`score_predictions`).

**Errors** are prediction − truth; phi's is wrapped to (−π, π] (an error of 2π − 0.1 rad
is one of −0.1 rad). **MAE** per axis = mean |error|; **bias** = mean error; **R²** =
1 − SS_res / SS_tot with SS_res = Σ error², SS_tot = Σ (truth − mean truth)² (for phi the
plain mean of the wrapped truths, the paper's offline metric); no R² (None) when SS_tot = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from link.camera_geometry import OUTPUTS, wrap_angle

#: Index of phi in a pose.
PHI = OUTPUTS.index("phi")

PerAxis = dict[str, float]


def match_by_capture(capture_ns: np.ndarray, truth_capture_ns: np.ndarray) -> np.ndarray:
    """(N,) index into ``truth_capture_ns`` (sorted, unique, int ns) of the truth with each
    prediction's capture time, −1 where there is none."""
    capture_ns = np.asarray(capture_ns, dtype=np.int64)
    times = np.asarray(truth_capture_ns, dtype=np.int64)
    if not len(times):
        return np.full(len(capture_ns), -1)
    where = np.minimum(np.searchsorted(times, capture_ns), len(times) - 1)
    return np.where(times[where] == capture_ns, where, -1)


def pose_errors(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """N x 4 errors, prediction − truth, phi wrapped to (−π, π]."""
    errors = np.asarray(predicted, dtype=np.float64) - np.asarray(truth, dtype=np.float64)
    errors = errors.reshape(-1, len(OUTPUTS))
    errors[:, PHI] = wrap_angle(errors[:, PHI])
    return errors


def per_axis(values: np.ndarray) -> PerAxis:
    """``{x, y, z, phi: float}`` of four numbers."""
    return {o: float(v) for o, v in zip(OUTPUTS, values)}


def mae(errors: np.ndarray) -> PerAxis | None:
    """Per-axis mean absolute error of N x 4 errors; None for none."""
    errors = np.asarray(errors, dtype=np.float64).reshape(-1, len(OUTPUTS))
    return per_axis(np.abs(errors).mean(axis=0)) if len(errors) else None


def bias(errors: np.ndarray) -> PerAxis | None:
    """Per-axis mean signed error of N x 4 errors; None for none."""
    errors = np.asarray(errors, dtype=np.float64).reshape(-1, len(OUTPUTS))
    return per_axis(errors.mean(axis=0)) if len(errors) else None


@dataclass(frozen=True)
class Scored:
    """Predictions scored against the truth (module docstring)."""

    errors: np.ndarray  # (n, 4) of the valid matched predictions, phi wrapped
    unmatched: int      # valid, but no truth of their capture time
    invalid: int        # flagged invalid or with a NaN output

    @property
    def n(self) -> int:
        return len(self.errors)

    @property
    def mae(self) -> PerAxis | None:
        return mae(self.errors)


def score_predictions(capture_ns: np.ndarray, predicted: np.ndarray, valid: np.ndarray,
                      truth_capture_ns: np.ndarray, truth: np.ndarray) -> Scored:
    """N predictions (capture times, N x 4 poses, valid flags) against M truths (sorted
    unique capture times, M x 4 poses): matched by capture time (module docstring)."""
    predicted = np.asarray(predicted, dtype=np.float64).reshape(-1, len(OUTPUTS))
    ok = np.asarray(valid, dtype=bool) & ~np.isnan(predicted).any(axis=1)
    index = match_by_capture(capture_ns, truth_capture_ns)
    matched = ok & (index >= 0)
    truth = np.asarray(truth, dtype=np.float64).reshape(-1, len(OUTPUTS))
    return Scored(pose_errors(predicted[matched], truth[index[matched]]),
                  int((ok & (index < 0)).sum()), int((~ok).sum()))


def r2(errors: np.ndarray, truth: np.ndarray) -> dict[str, float | None]:
    """Per-axis R² of N x 4 errors against the N x 4 truths they are errors of."""
    truth = np.asarray(truth, dtype=np.float64).reshape(-1, len(OUTPUTS))
    ss_res = (np.asarray(errors, dtype=np.float64) ** 2).sum(axis=0)
    ss_tot = ((truth - truth.mean(axis=0)) ** 2).sum(axis=0)
    return {o: (float(1.0 - r / t) if t > 0 else None)
            for o, r, t in zip(OUTPUTS, ss_res, ss_tot)}


def regression_metrics(prediction: np.ndarray, target: np.ndarray) -> dict:
    """``{"mae": {x, y, z, phi}, "r2": {...}, "n": N}`` of N x 4 predictions against N x 4
    labels (module docstring; every sample counts, none is matched or left out)."""
    errors = pose_errors(prediction, target)
    n = len(errors)
    return {"mae": mae(errors) if n else per_axis(np.full(len(OUTPUTS), np.nan)),
            "r2": r2(errors, target), "n": n}


def phi_slope(errors: np.ndarray, truth: np.ndarray) -> float | None:
    """Least-squares slope of the predicted phi against the true phi (1 for a model that
    sees the facing, 0 for one that ignores it); None for fewer than two samples or a
    constant true phi. The predicted phi is taken next to the truth (truth + wrapped
    error), so a wrap does not fake a slope."""
    truth_phi = np.asarray(truth, dtype=np.float64).reshape(-1, len(OUTPUTS))[:, PHI]
    if len(truth_phi) < 2 or not np.ptp(truth_phi) > 0:
        return None
    predicted_phi = truth_phi + np.asarray(errors, dtype=np.float64)[:, PHI]
    return float(np.polyfit(truth_phi, predicted_phi, 1)[0])
