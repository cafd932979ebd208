"""`bench faults`' plan for each shipped config, without Ray: its budget, the faults that apply, the budget check."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from distributed_irl.config import load_config
from distributed_irl.runtime.bench.faults import FAULTS, _budget_met, applicable_faults, default_iterations

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["base", "bc", "quickstart", "replayirl", "replayirl_literal", "sac"])
def test_the_budget_is_6000_iterations_where_each_pays_for_at_most_one_update(name: str) -> None:
    assert default_iterations(load_config(REPO / "configs" / f"{name}.yaml")) == 6000


def test_det_medirls_budget_is_the_fewest_iterations_that_pay_for_6000_sac_updates() -> None:
    cfg = load_config(REPO / "configs" / "det_medirl.yaml")
    # An iteration is 4,000 env steps of 8 envs, a SAC update per 8 after a 1,000-step warm-up:
    # 12 iterations pay for (48,000 - 1,000) // 8 = 5,875 updates, 13 for 6,375.
    assert (cfg.train.det_medirl_env_steps, cfg.train.sac_every, cfg.train.warmup_steps) == (4000, 8, 1000)
    assert default_iterations(cfg) == 13
    assert default_iterations(cfg, updates=5875) == 12


def test_faults_without_a_target_are_left_out_with_the_reason() -> None:
    faults, skipped = applicable_faults(load_config(REPO / "configs" / "bc.yaml"))
    assert faults == ("replay", "sac_learner", "driver")
    assert skipped == {
        "rollout_worker": "bc takes no env step: no call ever goes to a rollout worker",
        "reward_learner": "bc learns no reward: there is no reward learner",
    }
    faults, skipped = applicable_faults(load_config(REPO / "configs" / "sac.yaml"))
    assert faults == ("rollout_worker", "replay", "sac_learner", "driver") and list(skipped) == ["reward_learner"]
    for name in ("replayirl", "det_medirl"):
        assert applicable_faults(load_config(REPO / "configs" / f"{name}.yaml")) == (FAULTS, {})


def _last_line(tmp_path: Path, **line: int) -> Path:
    (tmp_path / "metrics.jsonl").write_text(json.dumps(line) + "\n")
    return tmp_path


def test_the_budget_check_counts_updates_and_the_replays_env_steps(tmp_path: Path) -> None:
    cfg = load_config(REPO / "configs" / "replayirl.yaml", ["train.iterations=100"])
    # 800 env steps, a 1,000-step warm-up: no update.
    exact = {"iteration": 100, "env_steps": 800, "sac_updates": 0, "reward_updates": 0}
    assert _budget_met(_last_line(tmp_path, **exact), cfg)
    assert not _budget_met(_last_line(tmp_path, **{**exact, "env_steps": 808}), cfg)
    det = load_config(REPO / "configs" / "det_medirl.yaml", ["train.iterations=2"])
    # det-MEDIRL's env steps also count its roll-outs: only its iterations and updates are exact.
    line = {"iteration": 2, "env_steps": 8000 + 3117, "sac_updates": (8000 - 1000) // 8, "reward_updates": 2}
    assert _budget_met(_last_line(tmp_path, **line), det)
    assert not _budget_met(_last_line(tmp_path, **{**line, "sac_updates": 874}), det)
