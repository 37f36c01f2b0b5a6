"""The drone against its target over time: the data of the paper's in-field figure.

Per flight, t = 0 is the moment the CNN output was enabled (:mod:`tools.flightlog.events`).
The target is, by default, the paper's: the follow distance (1.3 m) in front of the
subject's true head (``/truth/subject``) along its facing direction, at eye level
(:func:`sitl.scoring.true_target`); ``target="follow"`` uses ``/follow/target`` instead,
the flight stack's own target, built from the predictions and the *estimated* drone
state (so it measures how well the drone tracked what it believed, not the subject).
Drone and target are resampled linearly on a 10 Hz grid (no value across gaps > 0.1 s);
horizontal distance = |(drone − target)_xy|, vertical delta = drone z − target z. Per
model and scenario: mean over flights and the 90 % t-interval of the mean,
mean ± t(0.95, n−1)·s/√n (docs/reference.md §9), where at least two flights have data.
Where some flights have no data (they ended earlier), the mean is over those that do
(``Band.n``).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from log.reader import FlightLog
from log.schemas import NS_PER_S
from sitl import scoring
from tools.flightlog import FlightlogError
from tools.flightlog.events import TIMELINE_TOPICS, Timeline
from tools.flightlog.meta import FlightMeta

CONFIDENCE = 0.90
PLOT_RATE_HZ = 10.0
#: Linear resampling never bridges a gap longer than this (ns).
PLOT_MAX_GAP_NS = 100_000_000


@dataclass(frozen=True)
class FollowSeries:
    """One flight's drone and target positions in ``world`` (m) and its t = 0."""

    drone_ns: np.ndarray   # (N,) int64
    drone: np.ndarray      # (N, 3)
    target_ns: np.ndarray  # (M,) int64
    target: np.ndarray     # (M, 3)
    enabled_ns: int | None


def position_of(message: Mapping[str, Any]) -> list[float]:
    p = message["pose"]["position"]
    return [float(p["x"]), float(p["y"]), float(p["z"])]


def yaw_of(message: Mapping[str, Any]) -> float:
    q = message["pose"]["orientation"]
    # Yaw of a unit quaternion (ZYX), valid for any roll and pitch.
    return math.atan2(2.0 * (q["w"] * q["z"] + q["x"] * q["y"]),
                      1.0 - 2.0 * (q["y"] ** 2 + q["z"] ** 2))


def read_follow(log: FlightLog, meta: FlightMeta,
                target: Literal["truth", "follow"] = "truth") -> FollowSeries:
    """The drone (``/truth/drone``), the target (module docstring) and t = 0."""
    target_topic = "/truth/subject" if target == "truth" else "/follow/target"
    drone: list[tuple[int, list[float]]] = []
    goal: list[tuple[int, list[float], float]] = []  # time, position, yaw
    timeline = Timeline()
    for topic, t_ns, m in log.messages(("/truth/drone", target_topic, *TIMELINE_TOPICS)):
        if topic == "/truth/drone":
            drone.append((t_ns, position_of(m)))
        elif topic == target_topic:
            goal.append((t_ns, position_of(m), yaw_of(m) if target == "truth" else 0.0))
        else:
            timeline.add(topic, t_ns, m)
    drone.sort(key=lambda s: s[0])
    goal.sort(key=lambda s: s[0])
    goal_xyz = np.array([s[1] for s in goal], dtype=float).reshape(-1, 3)
    if target == "truth":
        goal_xyz = scoring.true_target(goal_xyz, np.array([s[2] for s in goal]),
                                       scoring.follow_distance_m(meta.metadata))
    return FollowSeries(
        np.array([s[0] for s in drone], dtype=np.int64),
        np.array([s[1] for s in drone], dtype=float).reshape(-1, 3),
        np.array([s[0] for s in goal], dtype=np.int64), goal_xyz,
        timeline.enable_ns(meta))


def resample(t_ns: np.ndarray, values: np.ndarray, grid_ns: np.ndarray,
             max_gap_ns: int = PLOT_MAX_GAP_NS) -> np.ndarray:
    """``values`` (N, k) at sorted times ``t_ns``, linearly interpolated at ``grid_ns``;
    NaN outside the samples and inside gaps longer than ``max_gap_ns``."""
    out = np.full((len(grid_ns), values.shape[1]), np.nan)
    if len(t_ns) == 0:
        return out
    # The samples bracketing each grid time: t_ns[before] < grid <= t_ns[after].
    after = np.minimum(np.searchsorted(t_ns, grid_ns, side="left"), len(t_ns) - 1)
    before = np.maximum(after - 1, 0)
    exact = t_ns[after] == grid_ns
    bracketed = (t_ns[before] < grid_ns) & (grid_ns < t_ns[after])
    usable = exact | (bracketed & (t_ns[after] - t_ns[before] <= max_gap_ns))
    for k in range(values.shape[1]):
        out[usable, k] = np.interp(grid_ns[usable], t_ns, values[:, k])
    return out


def follow_errors(series: FollowSeries, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(horizontal distance, vertical delta) from the target (m) at ``t_s`` after t = 0;
    NaN where either position is missing."""
    if series.enabled_ns is None:
        raise ValueError("the flight has no CNN enable time")
    grid_ns = series.enabled_ns + np.round(t_s * NS_PER_S).astype(np.int64)
    return scoring.follow_errors(resample(series.drone_ns, series.drone, grid_ns),
                                 resample(series.target_ns, series.target, grid_ns))


@dataclass(frozen=True)
class Band:
    """Mean over flights and its confidence interval at each time; NaN where no flight
    (mean) or fewer than two (interval) have data."""

    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n: np.ndarray  # flights with data at each time


def confidence_band(samples: np.ndarray, confidence: float = CONFIDENCE) -> Band:
    """Per column of ``samples`` (flights × times, NaN = no data): mean and the
    t-interval of the mean, mean ± t((1+c)/2, n−1)·s/√n."""
    from scipy.stats import t as student_t  # ~0.9 s to import: only where needed

    n = np.sum(~np.isnan(samples), axis=0)
    mean = np.full(samples.shape[1], np.nan)
    low = np.full(samples.shape[1], np.nan)
    high = np.full(samples.shape[1], np.nan)
    some = n > 0
    mean[some] = np.nanmean(samples[:, some], axis=0)
    many = n > 1
    if many.any():
        sem = np.nanstd(samples[:, many], axis=0, ddof=1) / np.sqrt(n[many])
        half = student_t.ppf(0.5 + confidence / 2.0, n[many] - 1) * sem
        low[many], high[many] = mean[many] - half, mean[many] + half
    return Band(mean, low, high, n)


@dataclass(frozen=True)
class FollowCurves:
    """The figure's curves of one model in one scenario."""

    scenario: str
    model: str
    flights: int
    t_s: np.ndarray
    horizontal: Band
    vertical: Band


def follow_curves(flights: Sequence[tuple[FlightMeta, FollowSeries]],
                  rate_hz: float = PLOT_RATE_HZ,
                  confidence: float = CONFIDENCE) -> list[FollowCurves]:
    """Per (scenario, model): mean and band of the horizontal and vertical errors on a
    common grid from t = 0 to the last target sample of any flight. Flights without a
    t = 0 or without data after it must be filtered out before (see :func:`plottable`)."""
    if not flights:
        raise FlightlogError("no flights to plot")
    end_s = max((s.target_ns[-1] - s.enabled_ns) / NS_PER_S for _, s in flights)
    t_s = np.arange(0.0, end_s + 1e-9, 1.0 / rate_hz)
    members: dict[tuple[str, str], list[FollowSeries]] = defaultdict(list)
    for meta, series in flights:
        members[(meta.scenario, meta.model)].append(series)
    curves = []
    for (scenario, model) in sorted(members, key=lambda k: (_scenario_order(k[0]), k[1])):
        errors = [follow_errors(s, t_s) for s in members[(scenario, model)]]
        curves.append(FollowCurves(
            scenario, model, len(errors), t_s,
            confidence_band(np.array([e[0] for e in errors]), confidence),
            confidence_band(np.array([e[1] for e in errors]), confidence)))
    return curves


def plottable(series: FollowSeries) -> str | None:
    """Why a flight cannot be on the figure, or None if it can."""
    if series.enabled_ns is None:
        return "no CNN enable time (no 'follow enabled' event, no mission.cnn_enable_s)"
    if not len(series.drone_ns):
        return "no /truth/drone"
    if not len(series.target_ns) or series.target_ns[-1] < series.enabled_ns:
        return "no target after the CNN was enabled"
    return None


def _scenario_order(name: str) -> tuple[int, str]:
    """The paper's order: stand, then kneel, then anything else by name."""
    order = {"stand": 0, "kneel": 1}
    return (order.get(name, 2), name)
