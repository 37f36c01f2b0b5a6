"""Speed of the closed loop with the CNN in it (``sitl bench --closed-loop``).

Measured side by side in one run, over ``repeats``:

- the flight loop's real-time factor (median) with the perception node in the loop: the
  kneel flight flown for two lengths with one warm node process, (T2 − T1) simulated seconds over
  the difference of their wall times, so start-up (processes, model load, JSBSim) cancels;
  the truth-fed oracle GAP8 is measured the same way beside it, to show what the camera,
  the renderer and the node cost;
- the whole ``sitl run --subject kneel`` command (median), wall clock, start-up included
  (a fresh process each time, as a user runs it);
- where the loop's time goes, from one more (instrumented) kneel flight per repeat, the
  one of median pace shown: the time in each of the world's clock tasks and the node's
  CPU, per simulated second, beside what the 20× target leaves: 50 ms of wall time per
  simulated second, so at most 50 ms of CPU in the world (one process, one thread) and
  100 ms in the two processes together (2 cores).

Anchors: the issue's targets (≥ 20× for the loop, ≤ 5 s for the command) and docs/reference.md
§10 (PX4 lockstep SITL 6-10×, gym-pybullet-drones ~16×, both without a camera).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from perception.node.model_names import ORACLE
from sitl.clock import Task
from sitl.flightspec import FlightSpec
from sitl.gap8 import NodeProcess
from sitl.scenario import load_scenario
from sitl.world import World

SHORT_S, LONG_S = 6.0, 15.0
LOOP_TARGET_X = 20.0
COMMAND_TARGET_S = 5.0
ANCHORS = "PX4 lockstep SITL 6-10x, gym-pybullet-drones ~16x, no camera (docs/reference.md §10)"


def _kneel_world(duration_s: float, node: NodeProcess | None, log_path: Path) -> World:
    """The kneel flight, ``duration_s`` long, with ``node`` as its GAP8 (None: the oracle)."""
    scenario = replace(load_scenario("kneel"), duration_s=duration_s)
    return World(FlightSpec(scenario, "stateful" if node is not None else ORACLE), log_path,
                 node=node)


def _flight_wall(duration_s: float, node: NodeProcess | None, log_dir: Path) -> float:
    return _kneel_world(duration_s, node, log_dir / f"bench-{duration_s:g}.mcap").run().wall_s


def loop_factor(node: NodeProcess | None, log_dir: Path) -> float:
    """(LONG − SHORT) simulated seconds per second of wall time difference."""
    short = _flight_wall(SHORT_S, node, log_dir)
    long = _flight_wall(LONG_S, node, log_dir)
    return (LONG_S - SHORT_S) / (long - short)


def _process_cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system) a process has used so far, from /proc (Linux; None
    elsewhere). Clock-tick resolution: 10 ms, ~2 % of a 15-s flight's node."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _time_task(task: Task, spent_ns: dict[str, int]) -> None:
    """Make ``task`` add the time spent in its callback to ``spent_ns[task.name]``."""
    callback, clock = task.callback, time.perf_counter_ns
    spent_ns[task.name] = 0

    def timed(t_ns: int) -> None:
        start = clock()
        callback(t_ns)
        spent_ns[task.name] += clock() - start

    task.callback = timed


def time_breakdown(node: NodeProcess, log_dir: Path, duration_s: float = LONG_S) -> dict:
    """One kneel flight with every clock task timed, in ms per simulated second: the world's
    wall time (the loop's pace) and CPU, the wall time inside each task's callback and
    outside them all (clock, start, log close), and the node's CPU (None where /proc is
    missing). Wall beyond the world's CPU is waiting: for the node's answers (inside the
    stm32 task, which reads them when due) or for the host. ``node`` should have flown
    before: a node's first flight waits for its model, and the wait counts as outside."""
    world = _kneel_world(duration_s, node, log_dir / "breakdown.mcap")
    spent_ns: dict[str, int] = {}
    for task in world.clock.tasks:
        _time_task(task, spent_ns)
    node_before = _process_cpu_s(node.pid)
    cpu_before = time.process_time()
    wall_ms = world.run().wall_s * 1e3 / duration_s
    world_ms = (time.process_time() - cpu_before) * 1e3 / duration_s
    node_after = _process_cpu_s(node.pid)
    tasks_ms = {name: ns / 1e6 / duration_s
                for name, ns in sorted(spent_ns.items(), key=lambda kv: -kv[1])}
    return {"duration_s": duration_s, "world_wall_ms": wall_ms, "world_cpu_ms": world_ms,
            "tasks_ms": tasks_ms, "outside_tasks_ms": wall_ms - sum(tasks_ms.values()),
            "node_cpu_ms": (None if node_before is None or node_after is None
                            else (node_after - node_before) * 1e3 / duration_s),
            "world_budget_ms": 1e3 / LOOP_TARGET_X, "both_budget_ms": 2e3 / LOOP_TARGET_X}


def command_wall(log_dir: Path) -> float:
    """Wall seconds of the whole ``sitl run --subject kneel`` command. A command that fails
    is an error, not a fast run (it once failed on the second repeat, its log already
    there, and the bench reported the time of the error message)."""
    start = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", "sitl.cli", "run", "--subject", "kneel",
                             "--json", "--force", "--out", str(log_dir / "command.mcap")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    if result.returncode not in (0, 1):   # 1: the flight crashed, still a whole command
        last = (result.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"sitl run --subject kneel failed (exit {result.returncode}): "
                           f"{last}")
    return wall


def run_closed_loop_bench(repeats: int = 3) -> dict:
    with tempfile.TemporaryDirectory() as tmp, NodeProcess() as node:
        log_dir = Path(tmp)
        _flight_wall(1.0, node, log_dir)      # the node loads its model once
        cnn, oracle, command, breakdowns = [], [], [], []
        for _ in range(repeats):
            cnn.append(loop_factor(node, log_dir))
            oracle.append(loop_factor(None, log_dir))
            command.append(command_wall(log_dir))
            breakdowns.append(time_breakdown(node, log_dir))
    # The breakdown of the median flight (by wall), whole: its rows add up.
    breakdowns.sort(key=lambda b: b["world_wall_ms"])
    breakdown = breakdowns[(len(breakdowns) - 1) // 2]
    return {"repeats": repeats, "flight_lengths_s": [SHORT_S, LONG_S],
            "loop_cnn_x": statistics.median(cnn), "loop_oracle_x": statistics.median(oracle),
            "command_s": statistics.median(command), "loop_target_x": LOOP_TARGET_X,
            "command_target_s": COMMAND_TARGET_S, "breakdown": breakdown}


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
    return "\n".join(lines) + "\n\n" + format_breakdown(r["breakdown"])


def format_breakdown(b: dict) -> str:
    """The `time_breakdown` table: CPU per simulated second against the 20× budgets."""
    wall, world, node = b["world_wall_ms"], b["world_cpu_ms"], b["node_cpu_ms"]
    lines = [f"where the loop's time goes: a {b['duration_s']:g} s kneel flight with its tasks "
             f"timed (the repeat of median pace), ms per simulated second",
             f"{'':42}{'ms':>10}{'at 20x':>12}{'ratio':>8}",
             f"{'world process, wall (the loop pace)':42}{wall:>10.1f}"
             f"{b['world_budget_ms']:>12.0f}{b['world_budget_ms'] / wall:>8.2f}"]
    lines += [f"{'  task ' + name:42}{ms:>10.1f}" for name, ms in b["tasks_ms"].items()
              if ms >= 0.05]
    lines.append(f"{'  outside the tasks (clock, start, close)':42}{b['outside_tasks_ms']:>10.1f}")
    lines.append(f"{'world process, CPU (one thread)':42}{world:>10.1f}"
                 f"{b['world_budget_ms']:>12.0f}{b['world_budget_ms'] / world:>8.2f}")
    if node is not None:
        lines.append(f"{'node process, CPU (the other core)':42}{node:>10.1f}")
        both = world + node
        lines.append(f"{'both processes, CPU (2 cores)':42}{both:>10.1f}"
                     f"{b['both_budget_ms']:>12.0f}{b['both_budget_ms'] / both:>8.2f}")
    return "\n".join(lines)
