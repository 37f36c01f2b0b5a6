"""Which way the follow target lies from the subject's head: a world-frame facing held
still until the CNN shows a real turn (issue 12).

The Frontnet app places its target 1.3 m along the facing that each prediction's phi gives,
and phi is relative to the drone's own view (phi = 0: the subject faces the drone). So a
model whose phi carries little about the facing — a near-constant output, or one that
follows the bearing — turns the target around the head on every update by the offset, and
the drone circles the person (about 0.8·offset degrees per second was measured). Offline
the paper's own models barely learn phi (R² near zero or below), so the flight cannot take
every phi at face value.

:class:`FacingAnchor` holds a facing yaw in ``world`` (rad) and moves it only on evidence:

* it starts on the line of sight from the head to the drone at the first pose (the subject
  of the paper's test faces the drone when the CNN is enabled);
* while the filtered facing (the follower's phi filter, in world) stays within
  ``engage_rad`` of the held one, the held facing does not move: noise and any constant
  offset below the threshold cost nothing, and the drone holds its station;
* when it stays beyond ``engage_rad`` for ``dwell_s`` (a real turn, not a noise spike)
  while the drone holds its station (within ``station_m`` of its target), the filtered
  facing of that moment becomes the goal, and the held facing turns to it at
  ``slew_radps`` at most; once there it is held again. No turn starts on the approach:
  there the subject is small in the image and its phi least reliable, and a turn taken on
  a passing error (seen at ~2 m: +20° for a second) left the drone 20° off the front,
  which the threshold then never undid. The goal is fixed when the move
  begins: a phi that is relative to the drone moves with the drone, and chasing it
  (instead of a goal taken once) is exactly the orbit.

A turn of the subject by more than ``engage_rad`` therefore brings the drone round to the
new front within the filter's error; smaller turns are ignored. ``mode = "direct"`` is the
Frontnet app's behaviour (the filtered facing used as it is), for comparison.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class FacingConfig:
    """How the follow target's facing moves; see the module docstring. Angles rad, s."""

    mode: Literal["anchored", "direct"] = "anchored"
    #: A sustained difference beyond this between the filtered and the held facing is a
    #: turn. 25°: above the offset of a model that ignores the facing (the shipped models
    #: of issue 12 carried ~8°) and the filtered noise, below the turns worth following.
    engage_rad: float = math.radians(25.0)
    #: How long the difference must last: several filter time constants of the phi filter.
    dwell_s: float = 0.5
    #: Turn rate of the held facing towards a new goal: at 1.3 m, 0.6 rad/s moves the
    #: target at ~0.8 m/s, inside the follow's 1.2 m/s.
    slew_radps: float = 0.6
    #: A turn starts only while the drone is this close to its target (horizontal, m).
    station_m: float = 0.5

    def __post_init__(self) -> None:
        if self.mode not in ("anchored", "direct"):
            raise ValueError(f"facing mode must be 'anchored' or 'direct', got {self.mode!r}")
        for name in ("engage_rad", "dwell_s", "slew_radps", "station_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"facing {name} must be a positive number, got {value!r}")


class FacingAnchor:
    """The held facing yaw (world, rad) of the subject; :meth:`update` at the follow rate."""

    def __init__(self, config: FacingConfig = FacingConfig()) -> None:
        self.config = config
        self.held: float | None = None
        self.goal: float | None = None       # set while turning to a new facing
        self._beyond_since_ns: int | None = None
        self._t_ns: int | None = None
        #: Turns taken (a goal accepted): what the tests check the anchor by.
        self.turns = 0

    def update(self, t_ns: int, filtered: float, line_of_sight: float,
               at_station: bool = True) -> float:
        """The facing to place the target on at ``t_ns``, from the filtered facing in world
        and the line of sight from the head to the drone (both rad); ``at_station``: the
        drone is within ``station_m`` of its target (a turn may start)."""
        cfg = self.config
        if cfg.mode == "direct":
            return filtered
        if self.held is None:
            self.held, self._t_ns = line_of_sight, t_ns
            return self.held
        dt = max(0.0, (t_ns - self._t_ns) / 1e9)
        self._t_ns = t_ns
        if self.goal is None:
            if at_station and abs(math.remainder(filtered - self.held, math.tau)) > (
                    cfg.engage_rad):
                if self._beyond_since_ns is None:
                    self._beyond_since_ns = t_ns
                elif t_ns - self._beyond_since_ns >= cfg.dwell_s * 1e9:
                    self.goal, self._beyond_since_ns = filtered, None
                    self.turns += 1
            else:
                self._beyond_since_ns = None
        if self.goal is not None:
            step = math.remainder(self.goal - self.held, math.tau)
            limit = cfg.slew_radps * dt
            if abs(step) <= limit:
                self.held, self.goal = self.goal, None
            else:
                self.held = math.remainder(self.held + math.copysign(limit, step), math.tau)
        return self.held
