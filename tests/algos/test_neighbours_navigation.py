"""SAC with the neighbour observation gets through people crossing its way, through the whole pipeline."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from distributed_irl.envs.rollouts import Rollouts


@pytest.mark.slow
def test_sac_with_the_neighbour_observation_gets_through_a_crossing(
    train_on_crossing_scene: Callable[[str, list[str]], tuple[Rollouts, Rollouts]],
) -> None:
    overrides = [
        "train.algo=sac_handcrafted",
        "env.observation=neighbours",
        "env.num_neighbours=2",
        "train.iterations=5000",
        "train.warmup_steps=300",
        "sac.hidden_sizes=[64, 64]",
        "sac.encoder_sizes=[32, 32]",
        "sac.batch_size=128",
        "sac.lr=1e-3",
        "sac.initial_alpha=0.05",
    ]
    random, learned = train_on_crossing_scene("sac.yaml", overrides)
    # Measured (seeds 0, 1, 2): random 1 of 12; the learned policy 10, 11 and 6 of 12, none with a collision, where
    # walking straight at the goal at 1.25 m/s collides in 6 of 12.
    assert learned.success.mean() >= random.success.mean() + 0.3, (learned.success, learned.num_collisions)
