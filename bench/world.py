"""``sitl bench``: the world's real-time factor beside a bare JSBSim loop, in one run.

Each case flies the same simulated time with a 1 kHz physics step; the runs alternate so
machine noise hits every case alike, and the median is reported:

* bare JSBSim: ``FGFDMExec.run()`` on the Crazyflie model, nothing else;
* airframe: plus the motors and the Python side of the airframe (``step`` + ``inertial``);
* world, open loop: physics, IMU/flow/range and the full MCAP log, motors held at the
  hover PWM with the drone started in the air (no controller: what issue 3 measures);
* world, test pilot: the same with the truth-fed test pilot flying the hover scenario;
* world, flight stack: the STM32 app (EKF, cascaded PID, commander) flying the hover
  scenario on its sensors, with the link to a silent GAP8;
* world, flight stack, follow: the ``kneel`` flight of ``sitl run`` with the truth-fed
  oracle GAP8 (poses over the link at 48 Hz, the follow filter, full logging) — the loop
  that issue 6's CNN runs beside, in its own process. It is timed as the difference of
  two flight lengths, ``duration`` and ``2·duration`` seconds, flown back to back in each
  repeat: start-up and the fixed costs of a flight cancel, and the steady following and
  kneeling are what is measured.

Targets: the world without perception ≥ 50x real time on one core (issue 3); the flight
loop with the CNN in the loop ≥ 20x (issue 6), which leaves the world and flight stack
alone a budget of ≥ 35x (the camera, its log and the CNN's process take the rest).
Anchors from docs/reference.md §10: PX4 lockstep SITL 6–10x, gym-pybullet-drones ~16x (both
without a camera).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from sitl.airframe import Airframe
from sitl.scenario import DroneStart, load_scenario
from sitl.world import World

TARGET_RTF = 50.0
#: Issue 6: `sitl run --subject kneel` with the CNN in the loop, flight loop only.
FOLLOW_TARGET_RTF = 20.0
#: What the world and flight stack may cost so that the follow flight with the CNN stays
#: at FOLLOW_TARGET_RTF (camera rendering, image logging and the CNN's process beside).
FOLLOW_BUDGET_RTF = 35.0
ANCHORS = "PX4 lockstep SITL 6-10x, gym-pybullet-drones ~16x (docs/reference.md §10)"
FOLLOW_CASE = "world + flight stack (follow, oracle GAP8)"


def _bare_jsbsim(duration_s: float) -> float:
    run = Airframe().fdm.run
    steps = round(duration_s * 1000)
    start = time.perf_counter()
    for _ in range(steps):
        run()
    return time.perf_counter() - start


def _airframe(duration_s: float) -> float:
    airframe = Airframe(position=(0.0, 0.0, 0.5))
    hover = airframe.hover_pwm()
    pwm = (hover, hover, hover, hover)
    airframe.settle_motors(pwm)
    step, inertial = airframe.step, airframe.inertial
    start = time.perf_counter()
    for _ in range(round(duration_s * 1000)):
        step(pwm)
        inertial()
    return time.perf_counter() - start


def _world(duration_s: float, pilot: str | None, folder: Path) -> float:
    scenario = load_scenario("hover")
    if pilot is None:
        scenario = replace(scenario, drone=DroneStart(position_m=(0.0, 0.0, 0.5)))
    world = World(scenario, folder / "bench.mcap", pilot=pilot)
    return world.run(duration_s).wall_s


def _follow_difference(duration_s: float, folder: Path) -> float:
    """Wall time (s) of the kneel flight's seconds duration..2·duration: two flights of
    that scenario (oracle GAP8, full log), the longer minus the shorter."""
    walls = []
    for length_s in (duration_s, 2.0 * duration_s):
        world = World(load_scenario("kneel"), folder / "follow.mcap")
        walls.append(world.run(length_s).wall_s)
    return walls[1] - walls[0]


def run_bench(duration_s: float = 10.0, repeats: int = 3) -> dict:
    cases = {
        "bare JSBSim loop": lambda folder: _bare_jsbsim(duration_s),
        "airframe (JSBSim + motors)": lambda folder: _airframe(duration_s),
        "world, open loop (physics + sensors + log)": lambda folder: _world(duration_s, None, folder),
        "world + truth-fed test pilot": lambda folder: _world(duration_s, "test", folder),
        "world + flight stack (EKF, PID, link)": lambda folder: _world(duration_s, "flight", folder),
        FOLLOW_CASE: lambda folder: _follow_difference(duration_s, folder),
    }
    walls: dict[str, list[float]] = {name: [] for name in cases}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            for name, case in cases.items():
                walls[name].append(case(Path(tmp)))
    rows = []
    for name, times in walls.items():
        wall = statistics.median(times)
        rows.append({"case": name, "wall_s": wall, "realtime_factor": duration_s / wall,
                     "us_per_step": wall / (duration_s * 1000) * 1e6})
    world = rows[2]["realtime_factor"]
    follow = rows[-1]["realtime_factor"]
    return {"duration_s": duration_s, "repeats": repeats, "rows": rows,
            "target_realtime_factor": TARGET_RTF, "world_vs_target": world / TARGET_RTF,
            "world_vs_bare_jsbsim": world / rows[0]["realtime_factor"],
            "follow_target_realtime_factor": FOLLOW_TARGET_RTF,
            "follow_budget_realtime_factor": FOLLOW_BUDGET_RTF,
            "follow_vs_target": follow / FOLLOW_TARGET_RTF,
            "follow_vs_budget": follow / FOLLOW_BUDGET_RTF}


def format_table(result: dict) -> str:
    lines = [f"sitl bench: {result['duration_s']:.0f} s simulated at 1 kHz, "
             f"median of {result['repeats']} runs each",
             f"{'':46}{'real-time x':>12}{'us/step':>9}"]
    for row in result["rows"]:
        lines.append(f"{row['case']:46}{row['realtime_factor']:>12.1f}{row['us_per_step']:>9.1f}")
    lines.append(f"world (open loop) vs target {result['target_realtime_factor']:.0f}x: "
                 f"{result['world_vs_target']:.2f}   vs bare JSBSim: {result['world_vs_bare_jsbsim']:.2f}")
    d = result["duration_s"]
    lines.append(f"follow (seconds {d:g}-{2 * d:g} of the kneel flight) vs target "
                 f"{result['follow_target_realtime_factor']:.0f}x with the CNN (issue 6): "
                 f"{result['follow_vs_target']:.2f}   vs its "
                 f"{result['follow_budget_realtime_factor']:.0f}x budget without the CNN: "
                 f"{result['follow_vs_budget']:.2f}")
    lines.append(f"anchors: {ANCHORS}")
    return "\n".join(lines)
