"""Fly a scenario and SIGKILL this very process at a given simulated time.

Usage: python tests/scripts/kill_at.py SCENARIO SEED KILL_AT_S OUT.mcap — the flight is the one
``sitl run`` would fly; the kill lands between two ticks, as a kill from outside would.
"""

import os
import signal
import sys

from sitl.clock import period_ns
from sitl.flightspec import FlightSpec
from sitl.scenario import load_scenario
from sitl.world import World


def main() -> None:
    name, seed, kill_at_s, out = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
    from dataclasses import replace
    world = World(FlightSpec(replace(load_scenario(name), seed=seed)), out)
    world.clock.add_task("kill", period_ns(1 / kill_at_s),
                         lambda t: os.kill(os.getpid(), signal.SIGKILL))
    world.run()


if __name__ == "__main__":
    main()
