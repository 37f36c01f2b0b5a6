"""MAE of a flight's predictions, per flight and for groups of flights.

Each ``/perception/prediction`` is matched with the ``/perception/truth`` record of the
same ``capture_time_ns`` (exactly: both come from the same camera frame, and
docs/reference.md §9 says to align by capture, never by arrival). A prediction with
``valid`` false or a null output is *invalid*; a valid one without a truth record is
*unmatched*; both are counted and left out (:func:`scene.scoring.score_predictions`).
Errors are prediction − truth, x y z in m, phi in rad wrapped to (−π, π]. A group's MAE
is pooled: the mean over every matched prediction of its flights (each frame weighs the
same, as a test set's MAE does). The window (:data:`WINDOWS`): ``experiment`` (the
default) scores the frames captured from t = 0, the moment the CNN output was enabled
(:mod:`tools.flightlog.events`), as the paper scores its in-field flights (the CNN in the
loop, from the enable to the end); ``whole`` scores every frame, the hover before the
enable too (what ``sitl run`` prints: the node runs from take-off, but its output is not
used until the enable).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from link.camera_geometry import OUTPUTS
from log.reader import FlightLog
from perception.node.model_names import BASELINE, NEW
from scene import scoring
from tools.flightlog import FlightlogError
from tools.flightlog.events import TIMELINE_TOPICS, Timeline
from tools.flightlog.meta import FlightMeta, check_group_keys, read_meta

WINDOWS = ("experiment", "whole")
DEFAULT_WINDOW = "experiment"

Mae = scoring.PerAxis  # x, y, z (m), phi (rad)


@dataclass(frozen=True)
class PoseSeries:
    """One flight's predictions (as the STM32 received them) and the truth per frame.
    Poses are (x, y, z, phi) in ``base``: m, m, m, rad; NaN for a null value."""

    capture_ns: np.ndarray        # (N,) int64, capture time of each prediction's frame
    predicted: np.ndarray         # (N, 4)
    valid: np.ndarray             # (N,) bool: the valid flag (a null output is invalid too)
    truth_capture_ns: np.ndarray  # (M,) int64, sorted, unique
    truth: np.ndarray             # (M, 4)

    def score(self) -> scoring.Scored:
        """The predictions scored against the truth (``scene.scoring``)."""
        return scoring.score_predictions(self.capture_ns, self.predicted, self.valid,
                                         self.truth_capture_ns, self.truth)


def _pose(message: Mapping[str, Any]) -> list[float]:
    return [math.nan if message.get(k) is None else float(message[k]) for k in OUTPUTS]


def read_poses(log: FlightLog, timeline: Timeline | None = None) -> PoseSeries:
    """``/perception/prediction`` and ``/perception/truth`` of a log; ``timeline``, if
    given, collects the phases and events of the same pass."""
    predictions: list[tuple[int, int, list[float], bool]] = []
    truths: dict[int, list[float]] = {}
    topics = ["/perception/prediction", "/perception/truth"]
    if timeline is not None:
        topics += TIMELINE_TOPICS
    for topic, t_ns, m in log.messages(topics):
        if topic in TIMELINE_TOPICS:
            timeline.add(topic, t_ns, m)
            continue
        pose = _pose(m)
        if topic == "/perception/truth":
            # A truth with a null output cannot score a prediction: as if absent.
            if not any(math.isnan(v) for v in pose):
                truths.setdefault(int(m["capture_time_ns"]), pose)
        else:
            predictions.append((int(m["capture_time_ns"]), t_ns, pose,
                                m.get("valid", True) is not False))
    # In order of receipt (a recovered log comes in file order).
    predictions.sort(key=lambda p: (p[1], p[0]))
    truth_times = np.array(sorted(truths), dtype=np.int64)
    return PoseSeries(
        capture_ns=np.array([p[0] for p in predictions], dtype=np.int64),
        predicted=np.array([p[2] for p in predictions], dtype=float).reshape(-1, 4),
        valid=np.array([p[3] for p in predictions], dtype=bool),
        truth_capture_ns=truth_times,
        truth=np.array([truths[t] for t in truth_times], dtype=float).reshape(-1, 4))


@dataclass(frozen=True)
class FlightMae:
    """MAE of one flight's predictions: x y z (m), phi (rad); None without a match."""

    meta: FlightMeta
    mae: Mae | None
    n: int           # valid predictions matched with a truth record
    unmatched: int   # valid predictions without a truth record of their capture time
    invalid: int     # predictions flagged invalid or with a null output
    predictions: int


def flight_mae(log: FlightLog, window: str = DEFAULT_WINDOW) -> FlightMae:
    """The MAE of one flight's predictions over ``window`` (module docstring); a flight
    without a t = 0 is scored whole."""
    if window not in WINDOWS:
        raise FlightlogError(f"unknown window {window!r}; choose from {', '.join(WINDOWS)}")
    meta = read_meta(log)
    if window == "whole":
        poses = read_poses(log)
    else:
        timeline = Timeline()
        everything = read_poses(log, timeline)
        enabled = timeline.enable_ns(meta)
        keep = (np.ones(len(everything.capture_ns), bool) if enabled is None
                else everything.capture_ns >= enabled)
        keep_truth = (np.ones(len(everything.truth_capture_ns), bool) if enabled is None
                      else everything.truth_capture_ns >= enabled)
        poses = PoseSeries(everything.capture_ns[keep], everything.predicted[keep],
                           everything.valid[keep], everything.truth_capture_ns[keep_truth],
                           everything.truth[keep_truth])
    scored = poses.score()
    return FlightMae(meta, scored.mae, scored.n, scored.unmatched, scored.invalid,
                     len(poses.capture_ns))


@dataclass(frozen=True)
class GroupMae:
    """Pooled MAE of a group of flights: the mean over all their matched predictions."""

    key: dict[str, str]
    flights: int
    n: int
    mae: Mae | None


def group_mae(flights: Sequence[FlightMae], by: Sequence[str]) -> list[GroupMae]:
    """One pooled MAE per distinct key of ``by``, sorted by key."""
    by = check_group_keys(by)
    members: dict[tuple[str, ...], list[FlightMae]] = defaultdict(list)
    for f in flights:
        members[f.meta.key(by)].append(f)
    groups = []
    for key in sorted(members):
        scored = [f for f in members[key] if f.n]
        n = sum(f.n for f in scored)
        mae = ({o: sum(f.mae[o] * f.n for f in scored) / n for o in OUTPUTS} if n else None)
        groups.append(GroupMae(dict(zip(by, key)), len(members[key]), n, mae))
    return groups


def change_pct(old: float, new: float) -> float | None:
    """Relative change from ``old`` to ``new`` in %; None when ``old`` is 0."""
    return None if old == 0 else 100.0 * (new - old) / old


@dataclass(frozen=True)
class ModelChange:
    """Baseline → new model within the groups sharing the other keys (``context``)."""

    context: dict[str, str]
    baseline: GroupMae
    new: GroupMae
    change_pct: dict[str, float | None]


def model_changes(groups: Sequence[GroupMae], baseline: str = BASELINE,
                  new: str = NEW) -> list[ModelChange]:
    """For every context (the group keys other than ``model``) with both models; none
    when the groups are not by model."""
    if not all("model" in g.key for g in groups):
        return []
    by_context: dict[tuple, dict[str, GroupMae]] = defaultdict(dict)
    for g in groups:
        context = tuple((k, v) for k, v in g.key.items() if k != "model")
        by_context[context][g.key["model"]] = g
    changes = []
    for context, models in by_context.items():
        old, now = models.get(baseline), models.get(new)
        if old is None or now is None or old.mae is None or now.mae is None:
            continue
        changes.append(ModelChange(dict(context), old, now,
                                   {o: change_pct(old.mae[o], now.mae[o]) for o in OUTPUTS}))
    return changes
