"""The course of a flight: its /events lines and the moment the CNN output was enabled.

t = 0 of the analyses is the moment the CNN output was enabled: the ``/events`` line
containing "follow enabled" (the moment the flight stack started following), else the
scenario's planned ``mission.cnn_enable_s``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sitl.schemas import NS_PER_S, LogLevel
from tools.flightlog.meta import FlightMeta

#: The /events line that marks the CNN output being enabled.
ENABLE_EVENT = "follow enabled"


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
