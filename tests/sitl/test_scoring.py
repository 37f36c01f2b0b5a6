"""``scene.scoring`` and ``sitl.scoring`` on small cases computed by hand."""

import math

import numpy as np
import pytest

from scene import scoring as pose_scoring
from sitl import scoring


def test_matching_is_by_exact_capture_time() -> None:
    truth_ns = np.array([100, 200, 300])
    index = pose_scoring.match_by_capture(np.array([200, 250, 100, 300, 301, 99]), truth_ns)
    assert index.tolist() == [1, -1, 0, 2, -1, -1]
    assert pose_scoring.match_by_capture(np.array([5, 6]), np.array([], dtype=np.int64)).tolist() \
        == [-1, -1]


def test_phi_errors_wrap_to_minus_pi_plus_pi() -> None:
    predicted = np.array([[0.0, 0.0, 0.0, math.pi - 0.1],
                          [0.0, 0.0, 0.0, -math.pi + 0.1],
                          [0.0, 0.0, 0.0, math.pi]])
    truth = np.array([[0.0, 0.0, 0.0, -math.pi + 0.1],   # error 2π − 0.2 → −0.2
                      [0.0, 0.0, 0.0, math.pi - 0.1],    # error −2π + 0.2 → +0.2
                      [0.0, 0.0, 0.0, 0.0]])             # error π stays π: (−π, π]
    errors = pose_scoring.pose_errors(predicted, truth)
    assert errors[:, 3] == pytest.approx([-0.2, 0.2, math.pi])
    assert pose_scoring.mae(errors)["phi"] == pytest.approx((0.2 + 0.2 + math.pi) / 3)


def test_score_counts_unmatched_and_invalid_and_averages_the_rest() -> None:
    truth_ns = np.array([10, 20, 30])
    truth = np.array([[1.0, 0.0, 0.5, 0.0], [2.0, 0.5, 0.5, 0.1], [3.0, -0.5, 0.4, 3.0]])
    capture = np.array([10, 20, 30, 40, 20])
    predicted = np.array([[1.5, 0.0, 0.5, 0.0],     # errors 0.5, 0, 0, 0
                          [1.0, 0.0, 1.0, 0.3],     # −1, −0.5, 0.5, 0.2
                          [3.0, -0.5, 0.4, -3.0],   # 0, 0, 0, −6 + 2π
                          [9.0, 9.0, 9.0, 9.0],     # no truth at 40: unmatched
                          [np.nan, 0.0, 0.0, 0.0]])  # a null output: invalid
    valid = np.array([True, True, True, True, True])
    scored = pose_scoring.score_predictions(capture, predicted, valid, truth_ns, truth)
    assert (scored.n, scored.unmatched, scored.invalid) == (3, 1, 1)
    assert scored.mae == pytest.approx({"x": 0.5, "y": 0.5 / 3, "z": 0.5 / 3,
                                        "phi": (0.2 + (2 * math.pi - 6.0)) / 3})
    flagged = pose_scoring.score_predictions(capture, predicted, [True, False, True, True, True],
                                        truth_ns, truth)
    assert (flagged.n, flagged.unmatched, flagged.invalid) == (2, 1, 2)
    assert flagged.mae["x"] == pytest.approx(0.25)


def test_no_match_has_no_mae() -> None:
    scored = pose_scoring.score_predictions(np.array([1]), np.zeros((1, 4)), np.array([True]),
                                       np.array([2]), np.zeros((1, 4)))
    assert (scored.n, scored.unmatched, scored.mae) == (0, 1, None)


def test_regression_metrics_mae_and_r2() -> None:
    target = np.array([[1.0, 0.0, 0.0, 0.5], [2.0, 0.0, 1.0, 0.5], [3.0, 0.0, 2.0, 0.5]])
    prediction = target + np.array([[0.5, 0.1, 0.0, 0.1], [-0.5, 0.1, 0.0, -0.1],
                                    [0.0, 0.1, 0.0, 0.1]])
    m = pose_scoring.regression_metrics(prediction, target)
    assert m["n"] == 3
    assert m["mae"] == pytest.approx({"x": 1 / 3, "y": 0.1, "z": 0.0, "phi": 0.1})
    # x: SS_res 0.5, SS_tot 2 → 0.75; z perfect → 1; y and phi constant labels → None.
    assert m["r2"]["x"] == pytest.approx(0.75) and m["r2"]["z"] == pytest.approx(1.0)
    assert m["r2"]["y"] is None and m["r2"]["phi"] is None


def test_phi_slope_sees_through_the_wrap() -> None:
    truth = np.zeros((3, 4))
    truth[:, 3] = [3.0, 3.1, -3.1]
    predicted = truth.copy()
    predicted[:, 3] = [3.0 - 0.05, 3.1 - 0.05, -3.1 - 0.05]  # slope 1 once unwrapped
    errors = pose_scoring.pose_errors(predicted, truth)
    assert pose_scoring.bias(errors)["phi"] == pytest.approx(-0.05)
    assert pose_scoring.phi_slope(errors, truth) == pytest.approx(1.0)
    assert pose_scoring.phi_slope(errors[:1], truth[:1]) is None


def test_true_target_and_follow_errors() -> None:
    head = np.array([[1.0, 2.0, 1.6], [0.0, 0.0, 1.0]])
    target = scoring.true_target(head, np.array([0.0, math.pi / 2]), 1.3)
    assert target == pytest.approx(np.array([[2.3, 2.0, 1.6], [0.0, 1.3, 1.0]]))
    drone = np.array([[2.3 + 0.3, 2.0 + 0.4, 1.5], [np.nan, 0.0, 0.0]])
    horizontal, vertical = scoring.follow_errors(drone, target)
    assert horizontal[0] == pytest.approx(0.5) and vertical[0] == pytest.approx(-0.1)
    assert math.isnan(horizontal[1])


def test_the_follow_distance_comes_from_the_log_else_the_flight_stack() -> None:
    from flight.follow import FollowConfig

    assert scoring.follow_distance_m({"follow_distance_m": "1.1"}) == 1.1
    assert scoring.follow_distance_m({"follow_distance_m": 0.9}) == 0.9
    for bad in ({}, {"follow_distance_m": "-1"}, {"follow_distance_m": "nope"},
                {"follow_distance_m": "true"}):
        assert scoring.follow_distance_m(bad) == FollowConfig().distance_m == 1.3
