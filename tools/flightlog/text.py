"""The text tables of ``flightlog mae`` and ``flightlog compare`` (what ``--json`` gives
as data): aligned columns, m and rad."""

from __future__ import annotations

from collections.abc import Sequence

from link.camera_geometry import OUTPUTS
from tools.flightlog.compare import Comparison
from tools.flightlog.mae import FlightMae, GroupMae, Mae, ModelChange

UNITS = {"x": "m", "y": "m", "z": "m", "phi": "rad"}


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{x:+.0f} %"


def format_mae_table(flights: Sequence[FlightMae], groups: Sequence[GroupMae],
                     changes: Sequence[ModelChange], by: Sequence[str]) -> str:
    """The per-flight table, the grouped table and the paper-style change lines."""
    head = f"{'x [m]':>7} {'y [m]':>7} {'z [m]':>7} {'phi [rad]':>9}"

    def values(mae: Mae | None) -> str:
        if mae is None:
            return f"{'-':>7} {'-':>7} {'-':>7} {'-':>9}"
        return f"{mae['x']:7.3f} {mae['y']:7.3f} {mae['z']:7.3f} {mae['phi']:9.3f}"

    name_width = max([len(str(f.meta.path)) for f in flights] + [6])
    lines = ["MAE per flight (predictions matched to the truth by capture time)",
             f"{'flight':<{name_width}} {'model':<10} {'scenario':<9} {'subj':>4} "
             f"{'n':>6} {'unmat':>5} {'inval':>5} {head}"]
    for f in flights:
        m = f.meta
        lines.append(f"{str(m.path):<{name_width}} {m.model:<10} {m.scenario:<9} "
                     f"{m.subject:>4} {f.n:>6} {f.unmatched:>5} {f.invalid:>5} {values(f.mae)}")
    widths = [max([len(g.key[k]) for g in groups] + [len(k)]) for k in by]
    key_head = " ".join(f"{k:<{w}}" for k, w in zip(by, widths))
    lines += ["", f"MAE by {', '.join(by)} (pooled over the matched predictions)",
              f"{key_head} {'flights':>7} {'n':>7} {head}"]
    for g in groups:
        key = " ".join(f"{g.key[k]:<{w}}" for k, w in zip(by, widths))
        lines.append(f"{key} {g.flights:>7} {g.n:>7} {values(g.mae)}")
    for c in changes:
        where = ", ".join(f"{k} {v}" for k, v in c.context.items())
        parts = [f"{o} {c.baseline.mae[o]:.2f} → {c.new.mae[o]:.2f} {UNITS[o]} "
                 f"({_pct(c.change_pct[o])})" for o in OUTPUTS]
        lines += ["", f"{where + ': ' if where else ''}MAE {c.baseline.key['model']} → "
                      f"{c.new.key['model']}: " + ", ".join(parts)]
    return "\n".join(lines)


def format_comparison(result: Comparison) -> str:
    """The paired comparison: one line per output, then the note and the unpaired."""
    lines = [f"{result.baseline} → {result.new}: {len(result.pairs)} pairs by (scenario, "
             "subject, flight); mean of the per-flight MAE; paired Wilcoxon signed-rank, "
             "two-sided",
             f"{'output':<10} {result.baseline:>10} {result.new:>10} {'change':>8} {'p':>8}"]
    for o, c in result.outputs.items():
        lines.append(f"{o + ' [' + UNITS[o] + ']':<10} {c.baseline_mae:10.3f} "
                     f"{c.new_mae:10.3f} {_pct(c.change_pct):>8} {c.p:8.4f}")
    if result.note:
        lines.append(f"note: {result.note}")
    if result.unpaired:
        lines.append(f"unpaired ({len(result.unpaired)}): "
                     + ", ".join(str(f.meta.path) for f in result.unpaired))
    return "\n".join(lines)
