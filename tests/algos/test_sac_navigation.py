"""SAC learns to reach its goal in an empty scene, through the whole pipeline (.vsp -> env -> trainer)."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from distributed_irl.envs.rollouts import Rollouts


@pytest.mark.slow
def test_sac_reaches_the_goal_in_an_empty_scene(
    train_on_empty_scene: Callable[[str, list[str]], tuple[Rollouts, Rollouts]],
) -> None:
    overrides = [
        "train.algo=sac_handcrafted",
        "train.iterations=4000",
        "train.warmup_steps=300",
        "sac.hidden_sizes=[64, 64]",
        "sac.batch_size=128",
        "sac.lr=1e-3",
        "sac.initial_alpha=0.05",
    ]
    random, learned = train_on_empty_scene("sac.yaml", overrides)
    assert len(learned.success) == 12
    assert random.success.mean() < 0.2
    assert learned.success.mean() >= 0.75, learned.success
    assert learned.length[learned.success].mean() < 40  # straight at the goal: 1.2 m at up to 1.5 m/s is 20 steps
