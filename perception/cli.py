"""``perception``: the GAP8 side of StateFly.

    perception table [--json] [--state-size N]

Exit status: 0 success, 2 bad input (a one-line error on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

MAX_STATE_SIZE = 16
"""Upper bound of ``--state-size``: the paper uses 1 (pitch) and 2 (pitch, roll)."""


class _Parser(argparse.ArgumentParser):
    """argparse that reports bad input in one line (no usage dump), exit status 2."""

    def error(self, message: str) -> None:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _state_size(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 1 <= value <= MAX_STATE_SIZE:
        raise argparse.ArgumentTypeError(f"must be in 1..{MAX_STATE_SIZE}, got {value}")
    return value


def _si(value: float, resolution: int) -> str:
    """``value`` with a k/M prefix and as many decimals as ``resolution`` allows (54 k, 14.00 M)."""
    for scale, prefix in ((1_000_000, " M"), (1_000, " k")):
        if abs(value) >= scale:
            decimals = max(0, round(math.log10(scale / resolution)))
            return f"{value / scale:.{decimals}f}{prefix}"
    return f"{value:.0f}"


def _format_table(rows, state_size: int) -> str:
    from perception.macs import BASELINE_TOLERANCE, PAPER_STATE_SIZE

    header = ("architecture", "memory [B]", "compute [MAC]", "Δ memory", "Δ MAC",
              "paper mem", "paper MAC", "measured/paper", "match")
    table = [header]
    for row in rows:
        sign = "" if row.is_baseline else "+"
        paper = (f"{sign}{_si(row.paper_params.value, row.paper_params.resolution)}",
                 f"{sign}{_si(row.paper_macs.value, row.paper_macs.resolution)}")
        ratios = " / ".join(f"{r:.3f}" for r in row.ratios())
        match = " / ".join("yes" if ok else "NO" for ok in row.matches())
        table.append((row.architecture, f"{row.cost.memory_bytes:,}", f"{row.cost.macs:,}",
                      "—" if row.is_baseline else f"{row.delta_params:+,}",
                      "—" if row.is_baseline else f"{row.delta_macs:+,}",
                      *paper, ratios,
                      match if state_size == PAPER_STATE_SIZE else "n/a"))
    widths = [max(len(r[i]) for r in table) for i in range(len(header))]
    lines = [(f"Table 1 rebuilt from the modules, state size {state_size}, beside the paper's "
              f"Table 1 (REFERENCE §1; pitch only)")]
    lines += ["  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                        for i, (c, w) in enumerate(zip(r, widths))) for r in table]
    base = rows[0].cost
    lines += [
        (f"memory: 1 B per parameter (int8), BN folded into the convs and not counted "
         f"({base.params_with_bn:,} parameters with BN)"),
        (f"match: baseline within {BASELINE_TOLERANCE:.0%} of the paper; deltas equal at the "
         f"paper's precision (54 k: to the thousand, 3 M: to the million)"),
    ]
    return "\n".join(lines)


def cmd_table(args: argparse.Namespace) -> int:
    # torch is imported here, not at the top, so --help and bad input answer at once.
    from perception.macs import table1

    rows = table1(args.state_size)
    if args.json:
        print(json.dumps([row.to_json() for row in rows]))
    else:
        print(_format_table(rows, args.state_size))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="perception",
                     description="StateFly perception: PULP-Frontnet and its vision-state "
                                 "fusion variants (the GAP8 side).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("table", help="Table 1: memory and MACs of the fusion variants",
                       description="Table 1 of the paper rebuilt from the actual modules: "
                                   "memory (parameters as int8 bytes), MACs per frame "
                                   "(counted by forward hooks) and their deltas against "
                                   "the stateless baseline, beside the paper's values.")
    p.add_argument("--json", action="store_true",
                   help="print a list of objects (architecture, params, macs, delta_params, "
                        "delta_macs, paper_delta_params, paper_delta_macs)")
    p.add_argument("--state-size", type=_state_size, default=1, metavar="N",
                   help="length of the state input: 1 = pitch (the paper's table, default), "
                        "2 = pitch and roll")
    p.set_defaults(func=cmd_table)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:
        # Output piped into e.g. `head`: stop quietly.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
