"""``sitl``: fly the simulated Crazyflie.

    sitl run [--scenario NAME|FILE] [--subject stand|kneel] [--seed S] [--duration SEC]
             [--out FILE.mcap] [--realtime] [--json]
    sitl scenarios [--json]
    sitl bench [--duration SEC] [--repeats N] [--json]

Exit status: 0 success, 1 the flight crashed, 2 bad input (one-line error), 130 Ctrl-C
(the log is closed and kept).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

from sitl.config import ConfigError
from sitl.scenario import builtin_scenarios, load_scenario

DEFAULT_SCENARIO = "kneel"
FLIGHTS_DIR = Path("flights")


def _scenario(args: argparse.Namespace):
    scenario = load_scenario(args.scenario or args.subject or DEFAULT_SCENARIO)
    if args.subject and args.scenario:
        scenario = replace(scenario, subject=replace(scenario.subject, behaviour=args.subject,
                                                     keyframes=()))
    if args.subject_id is not None:
        try:
            scenario = replace(scenario, subject=replace(scenario.subject, id=args.subject_id))
        except ValueError as exc:
            raise ConfigError(f"--subject-id: {exc}") from None
    if args.seed is not None:
        scenario = replace(scenario, seed=args.seed)
    if args.duration is not None:
        if args.duration <= 0:
            raise ConfigError(f"--duration must be positive, got {args.duration}")
        scenario = replace(scenario, duration_s=args.duration)
    return scenario


def _default_log_path(scenario) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    return FLIGHTS_DIR / f"{stamp}_{scenario.name}_s{scenario.seed}.mcap"


def cmd_run(args: argparse.Namespace) -> int:
    from sitl.world import World

    scenario = _scenario(args)
    out = Path(args.out) if args.out else _default_log_path(scenario)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        world = World(scenario, out)
    except OSError as exc:
        raise ConfigError(f"cannot write the log {out}: {exc.strerror}") from None
    try:
        summary = world.run(realtime=args.realtime, progress=not args.json)
    except KeyboardInterrupt:
        print(f"sitl: interrupted at t = {world.clock.now_ns / 1e9:.2f} s; log kept: {out}",
              file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(asdict(summary)))
    else:
        x, y, z = summary.final_position_m
        print(f"{summary.scenario} (seed {summary.seed}): {summary.duration_s:.1f} s simulated "
              f"in {summary.wall_s:.2f} s, {summary.realtime_factor:.1f}x real time")
        print(f"  final position ({x:.3f}, {y:.3f}, {z:.3f}) m"
              f"{'  CRASHED' if summary.crashed else ''}")
        print(f"  log: {summary.log} ({summary.messages} messages)")
    return 1 if summary.crashed else 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    rows = [(name, load_scenario(name).description) for name in builtin_scenarios()]
    if args.json:
        print(json.dumps([{"name": n, "description": d} for n, d in rows]))
    else:
        for name, description in rows:
            print(f"{name:12} {description}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from sitl.bench import format_table, run_bench

    result = run_bench(duration_s=args.duration, repeats=args.repeats)
    print(json.dumps(result) if args.json else format_table(result))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sitl", description="StateFly software-in-the-loop.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("run", help="fly one scenario and write its MCAP log",
                       description="Fly one scenario (built-in name or TOML file) and write "
                                   "its MCAP flight log.")
    p.add_argument("--scenario", metavar="NAME|FILE",
                   help=f"built-in ({', '.join(builtin_scenarios())}) or a scenario TOML file "
                        f"(default: {DEFAULT_SCENARIO})")
    p.add_argument("--subject", choices=("stand", "kneel"),
                   help="the subject's behaviour (alone: the scenario of that name)")
    p.add_argument("--subject-id", type=int, help="built-in subject 1, 2 or 3")
    p.add_argument("--seed", type=int)
    p.add_argument("--duration", type=float, metavar="SEC", help="simulated seconds")
    p.add_argument("--out", metavar="FILE.mcap",
                   help=f"log file (default: {FLIGHTS_DIR}/TIME_SCENARIO_sSEED.mcap)")
    p.add_argument("--realtime", action="store_true", help="pace to the wall clock")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("bench", help="real-time factor of the world against a bare JSBSim loop",
                       description="Real-time factor of the world (physics + sensors + logging, "
                                   "no perception) beside a bare JSBSim loop, in one run.")
    p.add_argument("--duration", type=float, default=10.0, metavar="SEC")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
