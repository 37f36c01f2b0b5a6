"""Flight-log analysis: what one StateFly flight log holds, the MAE of its predictions,
groups of flights, the paper's in-field figure, the paired model comparison, exports.

Every function reads logs through :mod:`tools.logreader`, so truncated logs of killed runs
are recovered (``FlightMeta.recovered``, with the readable bytes); bad files raise its
one-line ``LogError``, analyses that cannot be done raise :class:`FlightlogError`.

Flight metadata (the ``"statefly"`` record of ``sitl.flightlog``): ``scenario`` (the
resolved scenario: its ``name``, ``subject.behaviour``, ``mission.cnn_enable_s``),
``subject``, ``model``, ``seed``, optionally ``flight`` (index within a campaign group).

**MAE** (:func:`flight_mae`). Each ``/perception/prediction`` is matched with the
``/perception/truth`` record of the same ``capture_time_ns`` (exactly: both come from the
same camera frame, and docs/reference.md §9 says to align by capture, never by arrival). A
prediction with ``valid`` false or a null output is *invalid*; a valid one without a truth
record is *unmatched*; both are counted and left out. Errors are prediction − truth, x y z
in m, phi in rad wrapped to (−π, π]. A group's MAE is pooled: the mean over every matched
prediction of its flights (each frame weighs the same, as a test set's MAE does). The
window (:data:`WINDOWS`): ``experiment`` (the default) scores the frames captured from t = 0,
the moment the CNN output was enabled, as the paper scores its in-field flights (the CNN
in the loop, from the enable to the end); ``whole`` scores every frame, the hover before
the enable too (what ``sitl run`` prints: the node runs from take-off, but its output is
not used until the enable).

**The in-field figure** (:func:`follow_curves`). Per flight, t = 0 is the moment the CNN
output was enabled: the ``/events`` line containing "follow enabled" (the moment the flight
stack started following), else the scenario's planned ``mission.cnn_enable_s``. The target
is, by default, the paper's: 1.3 m in front of the subject's true head (``/truth/subject``)
along its facing direction, at eye level; ``target="follow"`` uses ``/follow/target``
instead, the flight stack's own target, built from the predictions and the *estimated*
drone state (so it measures how well the drone tracked what it believed, not the subject).
Drone and target are resampled linearly on a 10 Hz grid (no value across gaps > 0.1 s);
horizontal distance = |(drone − target)_xy|, vertical delta = drone z − target z. Per model
and scenario: mean over flights and the 90 % t-interval of the mean,
mean ± t(0.95, n−1)·s/√n (docs/reference.md §9), where at least two flights have data. Where some
flights have no data (they ended earlier), the mean is over those that do (``Band.n``).

**The comparison** (:func:`compare`). Baseline (stateless) and new (stateful) flights are
paired by (scenario, subject, flight), the flight being the ``flight`` metadata index, else
the seed. Per output: each model's mean of the per-flight MAEs over the pairs (the paired
test's unit is the flight), the change in %, and the two-sided paired Wilcoxon signed-rank
p (``scipy.stats.wilcoxon``, exact for small n). With n pairs the smallest possible
two-sided p is 2/2ⁿ: n ≤ 5 can never reach p < 0.05, which the result says.

**CSV export** (:func:`export_csv`). One file per topic group (:data:`CSV_GROUPS`), all
on one grid: multiples of 1/rate (default 100 Hz, the truth-log rate, so grid points fall
on the 100 Hz topics' own log times) from the log's first to its last message. Each
column holds the latest message of its topic at or before the grid time (zero-order hold:
it never invents a value, and works for strings and booleans), empty before the topic's
first message and once it has been silent for more than twice its median interval (e.g.
``/follow/target`` after following stops). Columns are Foxglove-style message paths
(``/truth/drone.pose.position.x``, ``/truth/state.euler[1]``); the ``timestamp`` and
``frame_id`` fields are left out (the grid is the time; every pose is in ``world``).
``/sensors/imu`` batches are split into their 1 kHz samples (held by sample time).
``perception.csv`` is *not* resampled: one row per prediction with its matched truth (a
grid would pair a prediction with the truth of another frame); ``events.csv`` has one
row per event. ``/tf``, ``/scene``, ``/camera/image`` and ``/link/raw`` (see the tlog) are
not exported. Floats are written in full (Python's shortest round-trip form).

**tlog export** (:func:`export_tlog`). The ``/link/raw`` bytes of each direction are
parsed with ``link.parser.FrameParser``; every accepted frame is written, both directions
interleaved in arrival order, as pymavlink's ``.tlog``: an 8-byte big-endian timestamp
(µs) then the frame exactly as it crossed the wire. The timestamp is the arrival of the
frame's last byte in *simulated* time, so tools that print dates show 1970-01-01 plus the
flight time. Bytes that were not a frame (line noise) are counted, not written.

pymavlink decodes StateFly messages only with the dialect among its own dialect modules.
In Python, :func:`register_pymavlink_dialect` registers ``link.dialect.statefly`` for the
process (nothing is written), then
``mavutil.mavlink_connection("f.tlog", dialect="statefly")``. For ``mavlogdump.py``, copy
the generated module (the output of mavgen for ``link/dialect/statefly.xml``, wire
protocol 2.0) into pymavlink's dialect directory once, then name the dialect::

    cp link/dialect/statefly.py "$(python -c 'import os, pymavlink.dialects.v20 as d; print(os.path.dirname(d.__file__))')/"
    mavlogdump.py --dialect statefly flight.tlog

mavutil looks dialects up only there (``pymavlink.dialects.v20``, as mavlogdump sets
``MAVLINK20``); without the copy it tries to generate the module from a
``message_definitions/v1.0/statefly.xml`` next to the package and fails. The
``MAVLINK_DIALECT`` variable is not enough for mavlogdump: its own ``--dialect`` default
(ardupilotmega) wins, and the StateFly messages print as ``UNKNOWN_53000``.
"""

from __future__ import annotations

import base64
import csv
import json
import math
import os
import struct
import sys
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from link.parser import FrameParser
from perception.data import OUTPUTS
from sitl import scoring
from sitl.schemas import LogLevel
from tools.logreader import METADATA_NAME, FlightLog, LogError, LogSummary

#: Keys flights can be grouped by.
GROUP_KEYS = ("model", "scenario", "subject")
DEFAULT_GROUP_BY = ("model", "scenario")
#: The paper's two models: the relative change is new against baseline.
BASELINE_MODEL = "stateless"
NEW_MODEL = "stateful"
#: The /events line that marks the CNN output being enabled.
ENABLE_EVENT = "follow enabled"
WINDOWS = ("experiment", "whole")
DEFAULT_WINDOW = "experiment"
CONFIDENCE = 0.90
PLOT_RATE_HZ = 10.0
#: Linear resampling never bridges a gap longer than this (ns).
PLOT_MAX_GAP_NS = 100_000_000
CSV_RATE_HZ = 100.0
#: A held CSV value expires after this many median intervals of its topic.
CSV_HOLD_INTERVALS = 2.0
#: Topic groups of the CSV export, one file each.
CSV_GROUPS: dict[str, tuple[str, ...]] = {
    "truth": ("/truth/drone", "/truth/state", "/truth/subject"),
    "estimate": ("/estimate/state",),
    "control": ("/control/setpoint", "/control/motors", "/follow/target"),
    "sensors": ("/sensors/imu", "/sensors/flow", "/sensors/range"),
    "link": ("/link/stats",),
}
#: Fields the CSV export leaves out (module docstring).
CSV_SKIPPED_FIELDS = frozenset({"timestamp", "frame_id"})
LINK_DIRECTIONS = ("stm32_to_gap8", "gap8_to_stm32")
PYMAVLINK_DIALECT = "statefly"

_TLOG_TIMESTAMP = struct.Struct(">Q")
NS_PER_S = 1_000_000_000

Mae = dict[str, float]


class FlightlogError(Exception):
    """An analysis that cannot be done on the given logs (one-line message)."""


# --- flights and their metadata ---------------------------------------------------------


@dataclass(frozen=True)
class FlightMeta:
    """What the metadata says about one flight, and how its file was read."""

    path: Path
    scenario: str            # scenario name
    behaviour: str | None    # subject behaviour: stand, kneel, ...
    subject: str             # subject id as logged ("1".."3")
    model: str               # "stateful", "stateless", "oracle", a path, ...
    seed: int | None
    flight: int | None       # index within its campaign group, when logged
    cnn_enable_s: float | None  # planned moment the CNN output is enabled (s)
    metadata: Mapping[str, str] = field(repr=False)  # the raw record
    recovered: bool = False  # no footer: read up to the last complete record

    def key(self, by: Sequence[str]) -> tuple[str, ...]:
        """The group key: the values of ``by`` (names from :data:`GROUP_KEYS`)."""
        return tuple(str(getattr(self, name)) for name in by)

    @property
    def index(self) -> int | None:
        """Which flight of its (scenario, subject) it is, for pairing: index, else seed."""
        return self.flight if self.flight is not None else self.seed


def find_logs(paths: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """The logs named: files as given, directories searched for ``*.mcap`` (sorted).
    A directory without logs is an error; a missing file is left to the reader."""
    found: list[Path] = []
    for item in map(Path, paths):
        if item.is_dir():
            logs = sorted(p for p in item.rglob("*.mcap") if p.is_file())
            if not logs:
                raise FlightlogError(f"{item}: no .mcap flight logs in this directory")
            found.extend(logs)
        else:
            found.append(item)
    if not found:
        raise FlightlogError("no flight logs given")
    return found


def _json_value(text: str) -> Any:
    """A metadata value: JSON text for non-strings, the string itself otherwise."""
    if text == "":
        return None
    try:
        return json.loads(text)
    except ValueError:
        return text


def _optional_int(text: str | None) -> int | None:
    value = None if text is None else _json_value(text)
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def read_meta(log: FlightLog) -> FlightMeta:
    """The flight's metadata; LogError if the record is missing."""
    records = log.metadata()
    if METADATA_NAME not in records:
        raise LogError(f"{log.path}: no {METADATA_NAME!r} metadata record "
                       "(not a StateFly flight log)")
    record = records[METADATA_NAME]
    scenario = _json_value(record.get("scenario", ""))
    if isinstance(scenario, dict):
        name = str(scenario.get("name", "unknown"))
        subject_setup = scenario.get("subject")
        behaviour = subject_setup.get("behaviour") if isinstance(subject_setup, dict) else None
        mission = scenario.get("mission")
        enable = mission.get("cnn_enable_s") if isinstance(mission, dict) else None
    else:
        name, behaviour, enable = str(scenario or "unknown"), None, None
    return FlightMeta(
        path=log.path, scenario=name, behaviour=behaviour,
        subject=record.get("subject", ""), model=record.get("model", ""),
        seed=_optional_int(record.get("seed")), flight=_optional_int(record.get("flight")),
        cnn_enable_s=float(enable) if isinstance(enable, (int, float)) else None,
        metadata=record, recovered=log.recovered)


def recovery_note(log: FlightLog) -> str | None:
    """One line on a recovered (truncated) or damaged log, None for an intact one."""
    notes = []
    if log.recovered:
        share = 100.0 * log.valid_bytes / log.file_bytes if log.file_bytes else 0.0
        notes.append(f"truncated log (no footer) recovered up to its last complete record: "
                     f"{log.valid_bytes:,} of {log.file_bytes:,} bytes ({share:.1f} %)")
    if log.damaged:
        s = log.summary()
        lost = "an unknown number of" if s.messages_lost is None else f"{s.messages_lost:,}"
        notes.append(f"damaged log: {len(s.lost)} stretch(es) skipped, {lost} messages lost")
    return f"{log.path}: " + "; ".join(notes) if notes else None


# --- events and the moment the CNN was enabled -------------------------------------------


@dataclass(frozen=True)
class Event:
    """One /events line; ``t_ns`` is the event's own time (its timestamp)."""

    t_ns: int
    level: str
    name: str
    message: str


def _stamp_ns(message: Mapping[str, Any], fallback_ns: int) -> int:
    stamp = message.get("timestamp")
    if isinstance(stamp, dict) and "sec" in stamp and "nsec" in stamp:
        return int(stamp["sec"]) * NS_PER_S + int(stamp["nsec"])
    return fallback_ns


def _level_name(level: Any) -> str:
    try:
        return LogLevel(level).name
    except ValueError:
        return str(level)


def event_of(log_ns: int, message: Mapping[str, Any]) -> Event:
    return Event(_stamp_ns(message, log_ns), _level_name(message.get("level")),
                 str(message.get("name", "")), str(message.get("message", "")))


def enable_time_ns(events: Sequence[Event], meta: FlightMeta) -> int | None:
    """When the CNN output was enabled: the first "follow enabled" event, else the
    scenario's planned time, else None."""
    for event in events:
        if ENABLE_EVENT in event.message:
            return event.t_ns
    return None if meta.cnn_enable_s is None else round(meta.cnn_enable_s * NS_PER_S)


# --- info ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    schema: str
    messages: int
    first_ns: int | None
    last_ns: int | None

    @property
    def rate_hz(self) -> float | None:
        """Mean message rate between the first and the last message."""
        if self.messages < 2 or self.last_ns == self.first_ns:
            return None
        return (self.messages - 1) * NS_PER_S / (self.last_ns - self.first_ns)


@dataclass(frozen=True)
class LogInfo:
    meta: FlightMeta
    summary: LogSummary
    topics: list[TopicInfo]
    events: list[Event]
    enabled_ns: int | None  # when the CNN output was enabled (see enable_time_ns)

    @property
    def duration_s(self) -> float:
        s = self.summary
        return 0.0 if s.start_ns is None else (s.end_ns - s.start_ns) / NS_PER_S


def log_info(log: FlightLog) -> LogInfo:
    """Topics (counts, time spans), metadata, events; one pass over the messages."""
    meta = read_meta(log)
    summary = log.summary()
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    events: list[Event] = []
    for topic, t_ns, message in log.messages():
        first[topic] = min(first.get(topic, t_ns), t_ns)
        last[topic] = max(last.get(topic, t_ns), t_ns)
        if topic == "/events":
            events.append(event_of(t_ns, message))
    events.sort(key=lambda e: e.t_ns)
    topics = [TopicInfo(name, t.schema_name, t.message_count, first.get(name), last.get(name))
              for name, t in summary.topics.items()]
    return LogInfo(meta, summary, topics, events, enable_time_ns(events, meta))


# --- predictions against truth -------------------------------------------------------------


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
        """The predictions scored against the truth (``sitl.scoring``)."""
        return scoring.score_predictions(self.capture_ns, self.predicted, self.valid,
                                         self.truth_capture_ns, self.truth)


def _pose(message: Mapping[str, Any]) -> list[float]:
    return [math.nan if message.get(k) is None else float(message[k]) for k in OUTPUTS]


def read_poses(log: FlightLog, events: list[Event] | None = None) -> PoseSeries:
    """``/perception/prediction`` and ``/perception/truth`` of a log; ``events``, if
    given, collects the ``/events`` lines of the same pass."""
    predictions: list[tuple[int, int, list[float], bool]] = []
    truths: dict[int, list[float]] = {}
    topics = ["/perception/prediction", "/perception/truth"]
    if events is not None:
        topics.append("/events")
    for topic, t_ns, m in log.messages(topics):
        if topic == "/events":
            events.append(event_of(t_ns, m))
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
        events: list[Event] = []
        everything = read_poses(log, events=events)
        enabled = enable_time_ns(sorted(events, key=lambda e: e.t_ns), meta)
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


# --- groups -------------------------------------------------------------------------------


@dataclass(frozen=True)
class GroupMae:
    """Pooled MAE of a group of flights: the mean over all their matched predictions."""

    key: dict[str, str]
    flights: int
    n: int
    mae: Mae | None


def check_group_keys(by: Sequence[str]) -> tuple[str, ...]:
    unknown = [k for k in by if k not in GROUP_KEYS]
    if unknown or not by:
        raise FlightlogError(f"cannot group by {','.join(unknown) or '(nothing)'}: "
                             f"choose from {','.join(GROUP_KEYS)}")
    return tuple(by)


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


def model_changes(groups: Sequence[GroupMae], baseline: str = BASELINE_MODEL,
                  new: str = NEW_MODEL) -> list[ModelChange]:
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


# --- the paired comparison ----------------------------------------------------------------


@dataclass(frozen=True)
class Pair:
    scenario: str
    subject: str
    index: int
    baseline: FlightMae
    new: FlightMae


@dataclass(frozen=True)
class OutputComparison:
    baseline_mae: float  # mean over the pairs of the per-flight MAE
    new_mae: float
    change_pct: float | None
    p: float             # two-sided paired Wilcoxon signed-rank


@dataclass(frozen=True)
class Comparison:
    baseline: str
    new: str
    pairs: list[Pair]
    unpaired: list[FlightMae]  # of the two models, flights without a partner (or a score)
    outputs: dict[str, OutputComparison]

    @property
    def min_p(self) -> float:
        """The smallest two-sided p the exact test can give with this many pairs."""
        return 2.0 / 2 ** len(self.pairs)

    @property
    def note(self) -> str | None:
        if self.min_p < 0.05:
            return None
        return (f"with {len(self.pairs)} pairs the smallest possible two-sided p is "
                f"{self.min_p:.3g}: p < 0.05 cannot be reached (needs at least 6 pairs)")


def pair_flights(flights: Sequence[FlightMae], baseline: str = BASELINE_MODEL,
                 new: str = NEW_MODEL) -> tuple[list[Pair], list[FlightMae]]:
    """Pairs of (baseline, new) flights by (scenario, subject, index); the rest of the
    two models' flights are unpaired. Two flights of one model with one key: error."""
    slots: dict[tuple[str, str, int], dict[str, FlightMae]] = defaultdict(dict)
    unpaired: list[FlightMae] = []
    for f in flights:
        if f.meta.model not in (baseline, new):
            continue
        if f.meta.index is None or f.mae is None:
            unpaired.append(f)
            continue
        key = (f.meta.scenario, f.meta.subject, f.meta.index)
        other = slots[key].get(f.meta.model)
        if other is not None:
            raise FlightlogError(
                f"two {f.meta.model} flights of scenario {key[0]}, subject {key[1]}, flight "
                f"{key[2]}: {other.meta.path} and {f.meta.path}")
        slots[key][f.meta.model] = f
    pairs = []
    for key in sorted(slots):
        both = slots[key]
        if baseline in both and new in both:
            pairs.append(Pair(*key, both[baseline], both[new]))
        else:
            unpaired.extend(both.values())
    return pairs, unpaired


def compare(flights: Sequence[FlightMae], baseline: str = BASELINE_MODEL,
            new: str = NEW_MODEL) -> Comparison:
    """Paired comparison of ``new`` against ``baseline`` (module docstring)."""
    from scipy.stats import wilcoxon  # scipy.stats costs ~0.9 s to import: only here

    pairs, unpaired = pair_flights(flights, baseline, new)
    if not pairs:
        raise FlightlogError(f"no {baseline}/{new} pairs: flights pair by scenario, subject "
                             "and flight index (or seed), and both need scored predictions")
    outputs = {}
    for o in OUTPUTS:
        old = np.array([p.baseline.mae[o] for p in pairs])
        now = np.array([p.new.mae[o] for p in pairs])
        difference = now - old
        # No difference at all is no evidence of one (scipy would warn and say 1.0 too).
        p = 1.0 if not difference.any() else float(wilcoxon(now, old).pvalue)
        outputs[o] = OutputComparison(float(old.mean()), float(now.mean()),
                                      change_pct(float(old.mean()), float(now.mean())), p)
    return Comparison(baseline, new, pairs, unpaired, outputs)


# --- the in-field figure's data -------------------------------------------------------------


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
    events: list[Event] = []
    for topic, t_ns, m in log.messages(("/truth/drone", target_topic, "/events")):
        if topic == "/truth/drone":
            drone.append((t_ns, position_of(m)))
        elif topic == target_topic:
            goal.append((t_ns, position_of(m), yaw_of(m) if target == "truth" else 0.0))
        else:
            events.append(event_of(t_ns, m))
    drone.sort(key=lambda s: s[0])
    goal.sort(key=lambda s: s[0])
    events.sort(key=lambda e: e.t_ns)
    goal_xyz = np.array([s[1] for s in goal], dtype=float).reshape(-1, 3)
    if target == "truth":
        goal_xyz = scoring.true_target(goal_xyz, np.array([s[2] for s in goal]),
                                       scoring.follow_distance_m(meta.metadata))
    return FollowSeries(
        np.array([s[0] for s in drone], dtype=np.int64),
        np.array([s[1] for s in drone], dtype=float).reshape(-1, 3),
        np.array([s[0] for s in goal], dtype=np.int64), goal_xyz,
        enable_time_ns(events, meta))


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


# --- CSV export ---------------------------------------------------------------------------


def flatten(message: Mapping[str, Any], prefix: str,
            skip: frozenset[str] = CSV_SKIPPED_FIELDS) -> dict[str, Any]:
    """``{path: scalar}`` of a message: ``prefix.a.b`` for objects, ``prefix.a[0]`` for
    arrays; null values give no entry (their shape is unknown)."""
    out: dict[str, Any] = {}

    def walk(value: Any, path: str) -> None:
        if isinstance(value, dict):
            for key, item in value.items():
                walk(item, f"{path}.{key}")
        elif isinstance(value, list):
            for i, item in enumerate(value):
                walk(item, f"{path}[{i}]")
        elif value is not None:
            out[path] = value

    for key, value in message.items():
        if key not in skip:
            walk(value, f"{prefix}.{key}")
    return out


def _samples(entries: Sequence[tuple[int, Mapping[str, Any]]]
             ) -> Iterator[tuple[int, Mapping[str, Any]]]:
    """Messages as samples: a batch (``t_ns`` a list, as /sensors/imu) is split into one
    sample per element, at its own time."""
    for t_ns, message in entries:
        times = message.get("t_ns")
        if isinstance(times, list):
            for i, t in enumerate(times):
                yield int(t), {k: (v[i] if isinstance(v, list) else v)
                               for k, v in message.items()}
        else:
            yield t_ns, message


@dataclass
class _HeldTopic:
    """One topic's samples, ready to be read at grid times (zero-order hold)."""

    times: np.ndarray
    rows: list[dict[str, Any]]
    columns: list[str]
    max_age_ns: float

    @classmethod
    def build(cls, topic: str, entries: Sequence[tuple[int, Mapping[str, Any]]],
              period_ns: int) -> _HeldTopic:
        samples = sorted(_samples(entries), key=lambda s: s[0])
        times = np.array([t for t, _ in samples], dtype=np.int64)
        rows = [flatten(m, topic) for _, m in samples]
        columns = list(dict.fromkeys(c for row in rows for c in row))
        gaps = np.diff(times)
        gaps = gaps[gaps > 0]
        max_age = (max(CSV_HOLD_INTERVALS * float(np.median(gaps)), period_ns)
                   if len(gaps) else math.inf)
        return cls(times, rows, columns, max_age)

    def at(self, grid_ns: np.ndarray) -> list[dict[str, Any] | None]:
        index = np.searchsorted(self.times, grid_ns, side="right") - 1
        return [self.rows[i] if i >= 0 and t - self.times[i] <= self.max_age_ns else None
                for i, t in zip(index, grid_ns)]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # shortest round-trip form: read back, it is the logged float
    return str(value)


def _period_ns(rate_hz: float) -> int:
    if not rate_hz > 0:
        raise FlightlogError(f"the CSV rate must be positive, got {rate_hz} Hz")
    return round(NS_PER_S / rate_hz)


def csv_grid(start_ns: int, end_ns: int, rate_hz: float) -> np.ndarray:
    """Multiples of the period (integer ns, rounded) within [start, end]."""
    period = _period_ns(rate_hz)
    first = -(-start_ns // period) * period
    return np.arange(first, end_ns + 1, period, dtype=np.int64)


def export_csv(log: FlightLog, out_dir: str | os.PathLike[str],
               rate_hz: float = CSV_RATE_HZ) -> dict[str, int]:
    """Writes the CSV files (module docstring) into ``out_dir``; returns rows per file."""
    out = Path(out_dir)
    grid_period_ns = _period_ns(rate_hz)
    wanted = {t for topics in CSV_GROUPS.values() for t in topics}
    wanted |= {"/perception/prediction", "/perception/truth", "/events"}
    by_topic: dict[str, list[tuple[int, dict[str, Any]]]] = defaultdict(list)
    start = end = None
    for topic, t_ns, message in log.messages(sorted(wanted)):
        by_topic[topic].append((t_ns, message))
        start = t_ns if start is None else min(start, t_ns)
        end = t_ns if end is None else max(end, t_ns)
    if start is None:
        raise FlightlogError(f"{log.path}: nothing to export (none of the exported topics)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FlightlogError(f"{out}: cannot create the directory ({exc.strerror})") from None
    grid = csv_grid(start, end, rate_hz)
    written: dict[str, int] = {}
    for name, topics in CSV_GROUPS.items():
        held = [_HeldTopic.build(t, by_topic[t], grid_period_ns) for t in topics if by_topic.get(t)]
        if not held:
            continue
        columns = [c for h in held for c in h.columns]
        samples = [h.at(grid) for h in held]
        rows = []
        for i, t in enumerate(grid):
            row = {"t_ns": int(t), "t_s": int(t) / NS_PER_S}
            for column_rows in samples:
                if column_rows[i] is not None:
                    row.update(column_rows[i])
            rows.append(row)
        written[f"{name}.csv"] = _write_csv(out / f"{name}.csv", ["t_ns", "t_s", *columns], rows)
    if by_topic.get("/perception/prediction"):
        written["perception.csv"] = _write_csv(out / "perception.csv", *_perception_table(
            by_topic["/perception/prediction"], by_topic.get("/perception/truth", [])))
    if by_topic.get("/events"):
        events = sorted(((event_of(t, m), t) for t, m in by_topic["/events"]),
                        key=lambda e: (e[0].t_ns, e[1]))
        written["events.csv"] = _write_csv(
            out / "events.csv", ["t_ns", "log_time_ns", "level", "name", "message"],
            [{"t_ns": e.t_ns, "log_time_ns": t, "level": e.level, "name": e.name,
              "message": e.message} for e, t in events])
    return written


_PREDICTION_FIELDS = ("model", *OUTPUTS, "pitch_input", "frame_seq", "valid")


def _perception_table(predictions: Sequence[tuple[int, Mapping[str, Any]]],
                      truths: Sequence[tuple[int, Mapping[str, Any]]]
                      ) -> tuple[list[str], list[dict[str, Any]]]:
    truth_at: dict[int, Mapping[str, Any]] = {}
    for _, m in truths:
        truth_at.setdefault(int(m["capture_time_ns"]), m)
    columns = ["capture_time_ns", "received_ns", *_PREDICTION_FIELDS,
               *(f"truth_{o}" for o in OUTPUTS)]
    rows = []
    for received, m in sorted(predictions, key=lambda p: (p[1]["capture_time_ns"], p[0])):
        row = {"capture_time_ns": m["capture_time_ns"], "received_ns": received,
               **{k: m.get(k) for k in _PREDICTION_FIELDS}}
        truth = truth_at.get(int(m["capture_time_ns"]))
        if truth is not None:
            row.update({f"truth_{o}": truth.get(o) for o in OUTPUTS})
        rows.append(row)
    return columns, rows


def _write_csv(path: Path, columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> int:
    count = 0
    try:
        with open(path, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(columns)
            for row in rows:
                writer.writerow([_cell(row.get(c)) for c in columns])
                count += 1
    except OSError as exc:
        raise FlightlogError(f"{path}: cannot write ({exc.strerror})") from None
    return count


# --- tlog export ----------------------------------------------------------------------------


@dataclass(frozen=True)
class TimedFrame:
    """One frame off the wire: arrival of its last byte (ns, simulated), direction, bytes."""

    arrival_ns: int
    direction: str
    raw: bytes


@dataclass(frozen=True)
class LinkTraffic:
    frames: list[TimedFrame]            # both directions, in arrival order
    bytes_received: dict[str, int]      # per direction
    bytes_discarded: dict[str, int]     # per direction: not in an accepted frame
    crc_errors: dict[str, int]


def link_frames(log: FlightLog) -> LinkTraffic:
    """The frames of ``/link/raw``, each direction parsed as one continuous stream."""
    chunks: dict[str, list[tuple[int, bytes, list[int], list[int]]]] = defaultdict(list)
    for _, t_ns, m in log.messages("/link/raw"):
        chunks[m["direction"]].append(
            (t_ns, base64.b64decode(m["data"]), m["chunk_sizes"], m["arrival_ns"]))
    frames: list[tuple[int, int, int, TimedFrame]] = []
    received, discarded, crc = {}, {}, {}
    for order, direction in enumerate(sorted(chunks, key=_direction_order)):
        pieces = sorted(chunks[direction], key=lambda c: c[0])
        stream = b"".join(p[1] for p in pieces)
        sizes = [s for p in pieces for s in p[2]]
        arrivals = np.array([a for p in pieces for a in p[3]], dtype=np.int64)
        chunk_ends = np.cumsum(sizes)  # exclusive end offset of each delivery chunk
        parser = FrameParser()
        accepted = parser.feed(stream) + parser.finish()
        for frame in accepted:
            last_byte = frame.offset + len(frame.raw) - 1
            chunk = int(np.searchsorted(chunk_ends, last_byte, side="right"))
            arrival = int(arrivals[min(chunk, len(arrivals) - 1)])
            frames.append((arrival, order, frame.offset,
                           TimedFrame(arrival, direction, bytes(frame.raw))))
        received[direction] = len(stream)
        discarded[direction] = parser.stats.bytes_discarded
        crc[direction] = parser.stats.crc_errors
    frames.sort(key=lambda f: f[:3])
    return LinkTraffic([f[3] for f in frames], received, discarded, crc)


def _direction_order(direction: str) -> tuple[int, str]:
    return (LINK_DIRECTIONS.index(direction) if direction in LINK_DIRECTIONS else 2, direction)


def export_tlog(log: FlightLog, out_path: str | os.PathLike[str]) -> LinkTraffic:
    """Writes the link traffic as a MAVLink telemetry log (module docstring)."""
    traffic = link_frames(log)
    if not traffic.bytes_received:
        raise FlightlogError(f"{log.path}: no /link/raw traffic to export")
    try:
        with open(out_path, "wb") as f:
            for frame in traffic.frames:
                f.write(_TLOG_TIMESTAMP.pack(frame.arrival_ns // 1000))
                f.write(frame.raw)
    except OSError as exc:
        raise FlightlogError(f"{out_path}: cannot write ({exc.strerror})") from None
    return traffic


def register_pymavlink_dialect() -> str:
    """Lets pymavlink's ``mavutil`` use the StateFly dialect in this process: registers
    ``link.dialect.statefly`` as ``pymavlink.dialects.v20.statefly`` (nothing is written)
    and sets ``MAVLINK20`` (so mavutil looks among the v2.0 dialects, as mavlogdump does).
    Returns the dialect name for ``mavutil.mavlink_connection(path, dialect=...)``."""
    import pymavlink.dialects.v20 as v20

    from link.dialect import statefly

    sys.modules[f"pymavlink.dialects.v20.{PYMAVLINK_DIALECT}"] = statefly
    setattr(v20, PYMAVLINK_DIALECT, statefly)
    os.environ["MAVLINK20"] = "1"
    return PYMAVLINK_DIALECT

