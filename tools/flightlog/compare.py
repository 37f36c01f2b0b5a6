"""The paired comparison of two models (``flightlog compare``).

Baseline (stateless) and new (stateful) flights are paired by (scenario, subject,
flight), the flight being the ``flight`` metadata index, else the seed. Per output: each
model's mean of the per-flight MAEs over the pairs (the paired test's unit is the
flight), the change in %, and the two-sided paired Wilcoxon signed-rank p
(``scipy.stats.wilcoxon``, exact for small n). With n pairs the smallest possible
two-sided p is 2/2ⁿ: n ≤ 5 can never reach p < 0.05, which the result says.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from link.camera_geometry import OUTPUTS
from perception.node.model_names import BASELINE, NEW
from tools.flightlog import FlightlogError
from tools.flightlog.mae import FlightMae, change_pct


@dataclass(frozen=True)
class Pair:
    scenario: str
    subject: str
    index: int
    baseline: FlightMae
    new: FlightMae


@dataclass(frozen=True)
class OutputComparison:
    baseline_mae: float  # mean over the pairs of the per-flight MAE
    new_mae: float
    change_pct: float | None
    p: float             # two-sided paired Wilcoxon signed-rank


@dataclass(frozen=True)
class Comparison:
    baseline: str
    new: str
    pairs: list[Pair]
    unpaired: list[FlightMae]  # of the two models, flights without a partner (or a score)
    outputs: dict[str, OutputComparison]

    @property
    def min_p(self) -> float:
        """The smallest two-sided p the exact test can give with this many pairs."""
        return 2.0 / 2 ** len(self.pairs)

    @property
    def note(self) -> str | None:
        if self.min_p < 0.05:
            return None
        return (f"with {len(self.pairs)} pairs the smallest possible two-sided p is "
                f"{self.min_p:.3g}: p < 0.05 cannot be reached (needs at least 6 pairs)")


def pair_flights(flights: Sequence[FlightMae], baseline: str = BASELINE,
                 new: str = NEW) -> tuple[list[Pair], list[FlightMae]]:
    """Pairs of (baseline, new) flights by (scenario, subject, index); the rest of the
    two models' flights are unpaired. Two flights of one model with one key: error."""
    slots: dict[tuple[str, str, int], dict[str, FlightMae]] = defaultdict(dict)
    unpaired: list[FlightMae] = []
    for f in flights:
        if f.meta.model not in (baseline, new):
            continue
        if f.meta.index is None or f.mae is None:
            unpaired.append(f)
            continue
        key = (f.meta.scenario, f.meta.subject, f.meta.index)
        other = slots[key].get(f.meta.model)
        if other is not None:
            raise FlightlogError(
                f"two {f.meta.model} flights of scenario {key[0]}, subject {key[1]}, flight "
                f"{key[2]}: {other.meta.path} and {f.meta.path}")
        slots[key][f.meta.model] = f
    pairs = []
    for key in sorted(slots):
        both = slots[key]
        if baseline in both and new in both:
            pairs.append(Pair(*key, both[baseline], both[new]))
        else:
            unpaired.extend(both.values())
    return pairs, unpaired


def compare(flights: Sequence[FlightMae], baseline: str = BASELINE,
            new: str = NEW) -> Comparison:
    """Paired comparison of ``new`` against ``baseline`` (module docstring)."""
    from scipy.stats import wilcoxon  # scipy.stats costs ~0.9 s to import: only here

    pairs, unpaired = pair_flights(flights, baseline, new)
    if not pairs:
        raise FlightlogError(f"no {baseline}/{new} pairs: flights pair by scenario, subject "
                             "and flight index (or seed), and both need scored predictions")
    outputs = {}
    for o in OUTPUTS:
        old = np.array([p.baseline.mae[o] for p in pairs])
        now = np.array([p.new.mae[o] for p in pairs])
        difference = now - old
        # No difference at all is no evidence of one (scipy would warn and say 1.0 too).
        p = 1.0 if not difference.any() else float(wilcoxon(now, old).pvalue)
        outputs[o] = OutputComparison(float(old.mean()), float(now.mean()),
                                      change_pct(float(old.mean()), float(now.mean())), p)
    return Comparison(baseline, new, pairs, unpaired, outputs)
