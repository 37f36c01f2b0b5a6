"""How well the STM32 app's estimators track the truth in a SITL flight.

The truth-fed test pilot (``sitl.testpilot``) flies a built-in scenario in the SITL
world, so the trajectory does not depend on the estimators; they ride along on the world's
own sensor samples (``World.taps``: IMU 1 kHz, flow 100 Hz, ToF 40 Hz), predict at 100 Hz
and are compared with the truth at 100 Hz. Several estimators can ride along on one
flight: they see the same samples.

    python -m tools.estimator_accuracy [--scenario waypoints] [--json]

prints roll, pitch, yaw, height and velocity RMSE for the Kalman and the Mahony filter.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence

from flight.estimator.base import Estimator
from flight.estimator.factory import ESTIMATORS, make_estimator
from flight.messages import FlowReading, ImuReading, RangeReading, StateEstimate
from scene.truth import DroneTruth
from sitl.clock import period_ns
from sitl.flightspec import FlightSpec
from sitl.scenario import Scenario, load_scenario
from sitl.world import World

#: Errors are averaged from this long (s) after the estimator became ready: the EKF starts
#: with z = 0 and v = 0 while the drone is already climbing (the scenario takes off at
#: 0.5 s, the gyro calibration ends at ~1 s), and needs this to lock onto the ToF.
SETTLE_S = 1.0
#: Truth and estimates are compared at this rate (Hz), the STATE frame rate.
COMPARE_RATE_HZ = 100.0


def fly(scenario: Scenario, estimators: dict[str, Estimator]
        ) -> tuple[list[DroneTruth], dict[str, list[StateEstimate | None]]]:
    """Fly ``scenario`` in the world with the test pilot, every estimator riding along on
    the world's own sensor samples; returns the truth and each estimator's estimate (None
    while not ready) at :data:`COMPARE_RATE_HZ`."""
    if scenario.mission.kind not in ("hover", "waypoints"):
        raise ValueError(f"scenario {scenario.name!r}: only hover and waypoints missions "
                         f"fly without a subject, not {scenario.mission.kind!r}")
    world = World(FlightSpec(scenario, pilot="test"))
    feed = list(estimators.values())
    truths: list[DroneTruth] = []
    outputs: dict[str, list[StateEstimate | None]] = {name: [] for name in estimators}
    readers = {"imu": lambda s: ImuReading(s.t_ns, s.gyro, s.accel),
               "flow": lambda s: FlowReading(s.t_ns, s.dpixel_x, s.dpixel_y, s.dt_s),
               "range": lambda s: RangeReading(s.t_ns, s.distance_m)}

    def tap(kind: str, sample) -> None:
        reading = readers[kind](sample)
        for e in feed:
            getattr(e, kind)(reading)

    def predict_and_record(t: int) -> None:
        truths.append(world.truth())
        for name, e in estimators.items():
            e.flying = world.pilot.armed  # the supervisor's "flying": motors above idle
            e.predict(t)
            outputs[name].append(e.estimate() if e.ready else None)

    world.taps.append(tap)
    world.clock.add_task("estimators", period_ns(COMPARE_RATE_HZ), predict_and_record)
    world.run()
    return truths, outputs


def errors(truths: Sequence[DroneTruth], estimates: Sequence[StateEstimate | None],
           settle_s: float = SETTLE_S) -> dict:
    """RMSE of one estimator against the truth, from ``settle_s`` after it became ready.

    Keys: ``roll``/``pitch``/``yaw`` (rad; yaw wrapped), ``height`` (m), ``velocity_xy``
    (m/s, norm of the horizontal world-velocity error), ``velocity_z`` (m/s),
    ``position_xy`` (m, drift of the integrated flow), ``start_s`` and ``samples``.
    """
    ready = next((i for i, e in enumerate(estimates) if e is not None), None)
    if ready is None:
        raise ValueError("the estimator never became ready")
    t0 = estimates[ready].t_ns / 1e9 + settle_s
    pairs = [(t, e) for t, e in zip(truths, estimates) if e is not None and t.t_ns / 1e9 >= t0]
    if not pairs:
        raise ValueError("no samples after the settling time")
    sq: dict[str, float] = dict.fromkeys(
        ("roll", "pitch", "yaw", "height", "velocity_xy", "velocity_z", "position_xy"), 0.0)
    for t, e in pairs:
        sq["roll"] += (e.euler[0] - t.euler[0]) ** 2
        sq["pitch"] += (e.euler[1] - t.euler[1]) ** 2
        sq["yaw"] += math.remainder(e.euler[2] - t.euler[2], math.tau) ** 2
        sq["height"] += (e.position[2] - t.position[2]) ** 2
        sq["velocity_xy"] += (e.velocity[0] - t.velocity[0]) ** 2 + (e.velocity[1] - t.velocity[1]) ** 2
        sq["velocity_z"] += (e.velocity[2] - t.velocity[2]) ** 2
        sq["position_xy"] += (e.position[0] - t.position[0]) ** 2 + (e.position[1] - t.position[1]) ** 2
    n = len(pairs)
    result: dict = {key: math.sqrt(value / n) for key, value in sq.items()}
    result["start_s"] = t0
    result["samples"] = n
    return result


def accuracy_table(scenario_name: str = "waypoints",
                   estimators: Sequence[str] = ESTIMATORS) -> dict[str, dict]:
    """:func:`errors` of each named estimator, all riding along on one flight."""
    scenario = load_scenario(scenario_name)
    built = {name: make_estimator(name, _config_for(name, scenario)) for name in estimators}
    truths, outputs = fly(scenario, built)
    return {name: errors(truths, outputs[name]) for name in estimators}


def estimator_accuracy(scenario_name: str = "waypoints", estimator: str = "kalman") -> dict:
    """RMSE of one estimator in a SITL flight of the scenario (see :func:`errors`)."""
    return accuracy_table(scenario_name, (estimator,))[estimator]


def _config_for(name: str, scenario: Scenario) -> dict:
    """The EKF starts where the drone stands, as the firmware's initialX/Y/Z and initialYaw
    are set for a known take-off point; the Mahony filter has nothing to set."""
    if name != "kalman":
        return {}
    return {"initial_position": scenario.drone.position_m, "initial_yaw": scenario.drone.yaw_rad}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.estimator_accuracy",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="waypoints", help="built-in name or TOML path")
    parser.add_argument("--json", action="store_true", help="print the numbers as JSON")
    args = parser.parse_args(argv)
    table = accuracy_table(args.scenario)
    if args.json:
        print(json.dumps(table, indent=2))
        return 0
    deg = math.degrees
    print(f"estimator RMSE vs truth, scenario {args.scenario!r}, "
          f"from {SETTLE_S:.0f} s after the estimator is ready")
    print(f"{'estimator':<10}{'roll°':>8}{'pitch°':>8}{'yaw°':>8}{'z m':>8}"
          f"{'vxy m/s':>9}{'vz m/s':>8}{'xy m':>7}")
    for name, r in table.items():
        print(f"{name:<10}{deg(r['roll']):>8.2f}{deg(r['pitch']):>8.2f}{deg(r['yaw']):>8.2f}"
              f"{r['height']:>8.3f}{r['velocity_xy']:>9.3f}{r['velocity_z']:>8.3f}"
              f"{r['position_xy']:>7.2f}")
    if "mahony" in table:
        print("mahony reports x = y = 0 and no horizontal velocity: its vxy and xy columns "
              "are the truth's own RMS")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
