"""The course of a flight: its mission phases, its /events lines, the moment the CNN output
was enabled and whether it crashed (:class:`Timeline`).

``/mission/phase`` (schema ``statefly.MissionPhase``) is logged once per phase change:
``t_ns`` (simulated time of the change, ns; a Foxglove-style ``timestamp`` {sec, nsec} is
read too, else the log time), ``phase`` (idle, takeoff, hover, waypoints, follow, hold,
land, landed, crashed) and ``detail`` (why, in words).

* t = 0 of the analyses, the moment the CNN output was enabled: the first phase
  ``follow``; else the scenario's planned ``mission.cnn_enable_s``.
* Crashed: any phase ``crashed`` (the world saw the drone tip over or hit the room or the
  person; for good).

**Older logs** have no ``/mission/phase``; for them, and only for them, the free text of
``/events`` is read instead: t = 0 is the first line containing "follow enabled"
(:data:`ENABLE_EVENT`), a crash is a line starting with one of :data:`CRASH_PREFIXES`
(the world's wording before the topic existed). A log with the topic is never judged by
its text.
"""

from __future__ import annotations

from bisect import insort
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from log.schemas import NS_PER_S, LogLevel
from tools.flightlog.meta import FlightMeta

PHASE_TOPIC = "/mission/phase"
EVENTS_TOPIC = "/events"
#: The topics a :class:`Timeline` reads.
TIMELINE_TOPICS = (EVENTS_TOPIC, PHASE_TOPIC)
#: The phase in which the CNN output steers the drone, and the one of a crash.
FOLLOW_PHASE = "follow"
CRASHED_PHASE = "crashed"
#: Older logs only: the /events line that marks the CNN output being enabled ...
ENABLE_EVENT = "follow enabled"
#: ... and the starts of the /events lines that mean the world saw a crash.
CRASH_PREFIXES = ("world: the drone", "crash:")


@dataclass(frozen=True)
class Event:
    """One /events line; ``t_ns`` is the event's own time (its timestamp)."""

    t_ns: int
    level: str
    name: str
    message: str


@dataclass(frozen=True)
class Phase:
    """One /mission/phase change: from ``t_ns`` (simulated, ns) on, the mission is in
    ``phase``; ``detail`` says why."""

    t_ns: int
    phase: str
    detail: str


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


def phase_of(log_ns: int, message: Mapping[str, Any]) -> Phase:
    t_ns = message.get("t_ns")
    if not isinstance(t_ns, int) or isinstance(t_ns, bool):
        t_ns = _stamp_ns(message, log_ns)
    return Phase(t_ns, str(message.get("phase", "")), str(message.get("detail", "")))


@dataclass
class Timeline:
    """A flight's phases and events, collected from a pass over :data:`TIMELINE_TOPICS`
    (module docstring). ``events`` are kept sorted by time."""

    events: list[Event] = field(default_factory=list)
    phases: list[Phase] = field(default_factory=list)

    def add(self, topic: str, log_ns: int, message: Mapping[str, Any]) -> None:
        """Takes one message of :data:`TIMELINE_TOPICS`."""
        if topic == PHASE_TOPIC:
            self.phases.append(phase_of(log_ns, message))
        else:
            insort(self.events, event_of(log_ns, message), key=lambda e: e.t_ns)

    @property
    def structured(self) -> bool:
        """Whether the log has /mission/phase (else it is an older log, read by its text)."""
        return bool(self.phases)

    def enable_ns(self, meta: FlightMeta) -> int | None:
        """When the CNN output was enabled (module docstring), else the scenario's planned
        time, else None."""
        if self.structured:
            times = [p.t_ns for p in self.phases if p.phase == FOLLOW_PHASE]
        else:
            times = [e.t_ns for e in self.events if ENABLE_EVENT in e.message]
        if times:
            return min(times)
        return None if meta.cnn_enable_s is None else round(meta.cnn_enable_s * NS_PER_S)

    @property
    def crashed(self) -> bool:
        """Whether the world saw a crash (module docstring)."""
        if self.structured:
            return any(p.phase == CRASHED_PHASE for p in self.phases)
        return any(e.message.startswith(CRASH_PREFIXES) for e in self.events)
