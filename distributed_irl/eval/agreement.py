"""Whether a cheap budget ranks options as a full budget does.

Each option is measured as its effect on one metric against the default trained beside it (the
option's mean over seeds minus the default's, with a Welch standard error from both seed spreads),
once under each budget. The budgets agree when the effects rank alike (Spearman's rho, Kendall's
tau-b) and when every option the full budget tells apart from the default lands on the same side
under the cheap one. Effects rather than raw means, so that options measured against different
defaults (another commit, another host) can be pooled.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy import stats

SEPARATED_Z = 1.96
"""|effect| / standard error above which a budget tells an option apart from the default."""


@dataclasses.dataclass(frozen=True)
class Effect:
    """An option's mean minus the default's, and its standard error."""

    mean: float
    se: float

    @property
    def verdict(self) -> int:
        """+1 better than the default, -1 worse, 0 not told apart (at SEPARATED_Z)."""
        if not self.se > 0:  # NaN (one seed) or zero spread: a difference without a spread tells nothing
            return 0
        z = self.mean / self.se
        return int(np.sign(z)) if abs(z) > SEPARATED_Z else 0


def _standard_error(summary: dict[str, Any]) -> float:
    """The standard error of a mean from its 95 % t-interval half-width and seed count."""
    n = int(summary["num_seeds"])
    if n < 2:
        return float("nan")
    return float(summary["ci95"]) / float(stats.t.ppf(0.975, n - 1))


def effect(option: dict[str, Any], default: dict[str, Any]) -> Effect:
    """The effect of `option` against `default`, each an ablation metric ({"mean", "ci95", "num_seeds"})."""
    se = float(np.hypot(_standard_error(option), _standard_error(default)))
    return Effect(mean=float(option["mean"]) - float(default["mean"]), se=se)


def _rank_correlation(method: Any, a: np.ndarray, b: np.ndarray) -> float:
    """scipy's `spearmanr` or `kendalltau` (tau-b, ties corrected); NaN where either side is constant."""
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(method(a, b).statistic)


def rank_agreement(cheap: dict[str, Effect], full: dict[str, Effect]) -> dict[str, Any]:
    """How the cheap budget's effects agree with the full budget's, over the options both measured.

    `same_side`: options the full budget tells apart from the default whose cheap effect has the
    same sign; `also_separated`: of those, how many the cheap budget tells apart too;
    `false_alarms`: options the full budget does not tell apart that the cheap one does.
    """
    options = [name for name in full if name in cheap]
    if len(options) < 2:
        raise ValueError(f"rank agreement needs at least 2 options measured under both budgets, got {options}")
    a = np.array([cheap[o].mean for o in options])
    b = np.array([full[o].mean for o in options])
    separated = [o for o in options if full[o].verdict != 0]
    same_side = [o for o in separated if np.sign(cheap[o].mean) == full[o].verdict]
    return {
        "options": options,
        "spearman": _rank_correlation(stats.spearmanr, a, b),
        "kendall_tau_b": _rank_correlation(stats.kendalltau, a, b),
        "separated_by_full": separated,
        "same_side": same_side,
        "also_separated": [o for o in same_side if cheap[o].verdict == full[o].verdict],
        "false_alarms": [o for o in options if full[o].verdict == 0 and cheap[o].verdict != 0],
        "best_full": options[int(np.argmax(b))],
        "best_cheap": options[int(np.argmax(a))],
    }
