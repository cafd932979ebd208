"""ReplayIRL learns to reach its goal from demonstrations alone, through the whole pipeline.

The scene is the empty one of the SAC navigation test: each pedestrian walks 1.2 m straight, and
its true path is the demonstration. No hand-crafted reward reaches the learner: SAC only sees
R_theta, learned from the expert and replay episodes.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from distributed_irl.config import DataConfig, EnvConfig, load_config
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.dynamics import CrowdCore
from distributed_irl.envs.rollouts import run_episodes
from distributed_irl.runtime.serial import SerialTrainer

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_default_replay_irl_reaches_the_goal_more_often_than_random(tmp_path: Path, empty_scene: DataConfig) -> None:
    data = empty_scene
    overrides = [
        "train.iterations=4000",
        "train.warmup_steps=300",
        "train.log_every=4000",
        "train.checkpoint_every=4000",
        "sac.hidden_sizes=[64, 64]",
        "sac.batch_size=128",
        "sac.lr=1e-3",
        "irl.hidden_sizes=[32, 32]",
        "irl.lr=1e-3",
        "irl.num_expert_episodes=4",
        "irl.num_agent_episodes=4",
        f"train.runs_dir={tmp_path / 'runs'}",
        "train.name=empty",
    ]
    # Everything else is the default ReplayIRL config.
    base = load_config(REPO / "configs" / "replayirl.yaml", overrides)
    cfg = dataclasses.replace(base, data=data, env=EnvConfig(scene="empty", max_steps=80))
    core = CrowdCore(load_scene("empty", data), cfg.env, cfg.features)
    pedestrians = np.arange(core.scene.num_pedestrians)
    uniform = np.random.default_rng(0)
    random = run_episodes(core, pedestrians, lambda obs, state: uniform.uniform(-1, 1, (len(obs), 2)))

    trainer = SerialTrainer(cfg, tmp_path / "runs" / "empty", progress=False)
    while trainer.iteration < cfg.train.iterations:
        trainer.iterate()
    learned = run_episodes(core, pedestrians, lambda obs, state: trainer.sac.sac.act(obs, deterministic=True))
    # Measured: random 0 of 12, the learned policy 11 of 12 (seeds 0 and 1).
    assert random.terminated.mean() <= 0.2
    assert learned.terminated.mean() >= random.terminated.mean() + 0.4, (
        learned.terminated,
        learned.closest_goal_distance,
    )
    assert np.median(learned.closest_goal_distance) < np.median(random.closest_goal_distance)
