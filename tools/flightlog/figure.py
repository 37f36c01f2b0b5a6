"""The paper's in-field figure (``flightlog plot``): per scenario (rows) the horizontal
distance and the vertical delta from the target (columns) against the time since the CNN
output was enabled, one mean line and confidence band per model (:mod:`.follow`).

A fixed size and resolution (:data:`FIGURE_PX` pixels), drawn on a bare matplotlib
``Figure`` with the Agg canvas: no GUI, no pyplot state.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from perception.node.model_names import BASELINE, NEW
from tools.flightlog import FlightlogError
from tools.flightlog.follow import CONFIDENCE, FollowCurves

FIGURE_SIZE_IN = (11.0, 7.0)
FIGURE_DPI = 100
FIGURE_PX = (round(FIGURE_SIZE_IN[0] * FIGURE_DPI), round(FIGURE_SIZE_IN[1] * FIGURE_DPI))


def render_figure(curves: Sequence[FollowCurves], out: Path, target: str) -> None:
    """The in-field figure: per scenario (rows) horizontal distance and vertical delta
    (columns), one mean line and band per model. Bare Figure on the Agg canvas: no GUI."""
    from matplotlib.figure import Figure

    scenarios = list(dict.fromkeys(c.scenario for c in curves))
    models = sorted({c.model for c in curves})
    palette = {BASELINE: "tab:orange", NEW: "tab:blue"}
    spare = iter(["tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray"])
    colours = {m: palette.get(m) or next(spare, "black") for m in models}
    fig = Figure(figsize=FIGURE_SIZE_IN, dpi=FIGURE_DPI)
    axes = fig.subplots(len(scenarios), 2, squeeze=False, sharex=True)
    letters = iter("ABCDEFGHIJKLMNOPQRSTUVWXYZ")
    what = "target (truth)" if target == "truth" else "/follow/target"
    for row, scenario in zip(axes, scenarios):
        for ax, name, label in ((row[0], "horizontal", f"horizontal distance from {what} [m]"),
                                (row[1], "vertical", "vertical delta, drone − target [m]")):
            for c in (c for c in curves if c.scenario == scenario):
                band = getattr(c, name)
                ax.plot(c.t_s, band.mean, color=colours[c.model],
                        label=f"{c.model} (n = {c.flights})")
                ax.fill_between(c.t_s, band.low, band.high, color=colours[c.model],
                                alpha=0.25, linewidth=0)
            if name == "vertical":
                ax.axhline(0.0, color="k", lw=0.5)
            ax.set_title(f"{next(letters)}) {scenario}: {name}", fontsize=10)
            ax.set_ylabel(label, fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time since the CNN output was enabled [s]")
    fig.suptitle(f"mean and {CONFIDENCE:.0%} confidence interval over flights", fontsize=10)
    fig.tight_layout()
    try:
        fig.savefig(out, dpi=FIGURE_DPI)  # no bbox_inches="tight": it would change the size
    except OSError as exc:
        raise FlightlogError(f"{out}: cannot write ({exc.strerror})") from None
