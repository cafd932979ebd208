"""Rank agreement between two budgets: analytic cases of the statistics and of the verdicts."""

import importlib.util
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from distributed_irl.eval.agreement import Effect, effect, rank_agreement

REPO = Path(__file__).resolve().parents[2]


def test_effect_is_the_difference_with_a_welch_standard_error():
    t4 = stats.t.ppf(0.975, 4)
    option = {"mean": 0.40, "ci95": 0.3 * t4, "num_seeds": 5}  # se 0.3
    default = {"mean": 0.60, "ci95": 0.4 * t4, "num_seeds": 5}  # se 0.4
    e = effect(option, default)
    assert e.mean == pytest.approx(-0.20)
    assert e.se == pytest.approx(0.5)
    assert e.verdict == 0  # z = -0.4


def test_verdict_needs_a_spread():
    assert Effect(-0.3, 0.1).verdict == -1
    assert Effect(0.3, 0.1).verdict == 1
    assert Effect(0.1, 0.1).verdict == 0
    assert Effect(0.3, float("nan")).verdict == 0  # one seed: no spread, no verdict
    one_seed = {"mean": 0.5, "ci95": float("nan"), "num_seeds": 1}
    assert math.isnan(effect(one_seed, {"mean": 0.4, "ci95": 0.1, "num_seeds": 3}).se)


def _correlations(a, b) -> tuple[float, float]:
    """rank_agreement's Spearman and Kendall tau-b of two effect lists (spreads irrelevant to them)."""
    result = rank_agreement(
        {str(k): Effect(float(x), 1.0) for k, x in enumerate(a)},
        {str(k): Effect(float(y), 1.0) for k, y in enumerate(b)},
    )
    return result["spearman"], result["kendall_tau_b"]


def test_rank_statistics_on_known_orders():
    a = np.array([1.0, 2.0, 3.0, 4.0])
    assert _correlations(a, a * 10)[0] == pytest.approx(1.0)
    assert _correlations(a, -a)[0] == pytest.approx(-1.0)
    assert _correlations(a, a**3)[1] == pytest.approx(1.0)
    assert _correlations(a, -a)[1] == pytest.approx(-1.0)
    # one swapped neighbour pair of 4: 5 concordant, 1 discordant pair
    swapped = np.array([1.0, 3.0, 2.0, 4.0])
    assert _correlations(a, swapped) == pytest.approx((0.8, 4 / 6))
    # ties: tau-b's correction, (concordant - discordant) / sqrt((n0 - n1)(n0 - n2)) = 5 / sqrt(6 * 5)
    ties = np.array([1.0, 1.0, 2.0, 3.0])
    assert _correlations(a, ties)[1] == pytest.approx(5 / np.sqrt(30))
    assert all(math.isnan(c) for c in _correlations(a, np.ones(4)))


def test_rank_agreement_counts_sides_separations_and_false_alarms():
    full = {
        "broken": Effect(-0.30, 0.05),  # told apart: worse
        "better": Effect(0.20, 0.05),  # told apart: better
        "tie": Effect(0.01, 0.05),
        "only_full": Effect(0.0, 0.05),
    }
    cheap = {
        "broken": Effect(-0.10, 0.08),  # same side, not told apart
        "better": Effect(0.15, 0.05),  # same side, told apart
        "tie": Effect(-0.20, 0.05),  # a false alarm
    }
    result = rank_agreement(cheap, full)
    assert result["options"] == ["broken", "better", "tie"]
    assert result["separated_by_full"] == ["broken", "better"]
    assert result["same_side"] == ["broken", "better"]
    assert result["also_separated"] == ["better"]
    assert result["false_alarms"] == ["tie"]
    assert result["best_full"] == result["best_cheap"] == "better"
    assert result["spearman"] == pytest.approx(0.5)  # ranks (2, 3, 1) against (1, 3, 2)
    with pytest.raises(ValueError, match="at least 2 options"):
        rank_agreement({"better": Effect(0.1, 0.1)}, full)


def test_the_committed_screen_agreement_is_what_its_script_computes(tmp_path):
    """scripts/screen_agreement.py on the committed screen ablation gives the committed agreement.json."""
    committed = REPO / "docs" / "results" / "screen"
    shutil.copy(committed / "ablation.json", tmp_path / "ablation.json")
    spec = importlib.util.spec_from_file_location("screen_agreement", REPO / "scripts" / "screen_agreement.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert script.main([str(tmp_path), "--json"]) == 0
    computed = json.loads((tmp_path / "agreement.json").read_text())
    assert computed == json.loads((committed / "agreement.json").read_text())
    success = computed["metrics"]["success"]
    assert -1 <= success["spearman"] <= 1 and set(success["same_side"]) <= set(success["separated_by_full"])
