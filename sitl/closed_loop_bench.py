"""Speed of the closed loop with the CNN in it (``sitl bench --closed-loop``).

Two figures, each a median over ``repeats``, measured side by side in one run:

- the flight loop's real-time factor with the perception node in the loop: the kneel
  flight flown for two lengths with one warm node process, (T2 − T1) simulated seconds over
  the difference of their wall times, so start-up (processes, model load, JSBSim) cancels;
  the truth-fed oracle GAP8 is measured the same way beside it, to show what the camera,
  the renderer and the node cost;
- the whole ``sitl run --subject kneel`` command, wall clock, start-up included (a fresh
  process each time, as a user runs it).

Anchors: the issue's targets (≥ 20× for the loop, ≤ 5 s for the command) and REFERENCE
§10 (PX4 lockstep SITL 6-10×, gym-pybullet-drones ~16×, both without a camera).
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from perception.channel import NodeConfig
from sitl.gap8 import NodeProcess
from sitl.scenario import load_scenario
from sitl.world import World

SHORT_S, LONG_S = 6.0, 15.0
LOOP_TARGET_X = 20.0
COMMAND_TARGET_S = 5.0
ANCHORS = "PX4 lockstep SITL 6-10x, gym-pybullet-drones ~16x, no camera (REFERENCE §10)"


def _flight_wall(duration_s: float, node: NodeProcess | None, log_dir: Path) -> float:
    scenario = replace(load_scenario("kneel"), duration_s=duration_s)
    perception = NodeConfig(seed=scenario.seed) if node is not None else None
    world = World(scenario, log_dir / f"bench-{duration_s:g}.mcap", perception=perception,
                  node=node)
    return world.run().wall_s


def loop_factor(node: NodeProcess | None, log_dir: Path) -> float:
    """(LONG − SHORT) simulated seconds per second of wall time difference."""
    short = _flight_wall(SHORT_S, node, log_dir)
    long = _flight_wall(LONG_S, node, log_dir)
    return (LONG_S - SHORT_S) / (long - short)


def command_wall(log_dir: Path) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "sitl.cli", "run", "--subject", "kneel", "--json",
                    "--out", str(log_dir / "command.mcap")],
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def run_closed_loop_bench(repeats: int = 3) -> dict:
    with tempfile.TemporaryDirectory() as tmp, NodeProcess() as node:
        log_dir = Path(tmp)
        _flight_wall(1.0, node, log_dir)      # the node loads its model once
        cnn, oracle, command = [], [], []
        for _ in range(repeats):
            cnn.append(loop_factor(node, log_dir))
            oracle.append(loop_factor(None, log_dir))
            command.append(command_wall(log_dir))
    return {"repeats": repeats, "flight_lengths_s": [SHORT_S, LONG_S],
            "loop_cnn_x": statistics.median(cnn), "loop_oracle_x": statistics.median(oracle),
            "command_s": statistics.median(command), "loop_target_x": LOOP_TARGET_X,
            "command_target_s": COMMAND_TARGET_S}


def format_closed_loop(result: dict) -> str:
    r = result
    rows = [
        ("flight loop, CNN node in the loop", f"{r['loop_cnn_x']:.1f}x",
         f"target {r['loop_target_x']:.0f}x", f"{r['loop_cnn_x'] / r['loop_target_x']:.2f}"),
        ("flight loop, truth-fed oracle GAP8", f"{r['loop_oracle_x']:.1f}x",
         f"target {r['loop_target_x']:.0f}x", f"{r['loop_oracle_x'] / r['loop_target_x']:.2f}"),
        ("sitl run --subject kneel, whole command", f"{r['command_s']:.2f} s",
         f"target {r['command_target_s']:.0f} s", f"{r['command_target_s'] / r['command_s']:.2f}"),
    ]
    lines = [f"closed loop: kneel flight, loop = ({LONG_S:g} s - {SHORT_S:g} s) simulated over "
             f"the wall-time difference; median of {r['repeats']}",
             f"{'':42}{'measured':>10}{'anchor':>12}{'ratio':>8}"]
    lines += [f"{name:42}{value:>10}{anchor:>12}{ratio:>8}" for name, value, anchor, ratio in rows]
    lines.append(f"anchors: {ANCHORS}; ratio > 1 meets the target")
    return "\n".join(lines)
