"""SAC learns to reach its goal in an empty scene, through the whole pipeline (.vsp -> env -> trainer)."""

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
def test_sac_reaches_the_goal_in_an_empty_scene(tmp_path: Path, empty_scene: DataConfig) -> None:
    data = empty_scene
    overrides = [
        "train.algo=sac_handcrafted",
        "train.iterations=4000",
        "train.warmup_steps=300",
        "sac.hidden_sizes=[64, 64]",
        "sac.batch_size=128",
        "sac.lr=1e-3",
        "sac.initial_alpha=0.05",
        f"train.runs_dir={tmp_path / 'runs'}",
        "train.name=empty",
    ]
    base = load_config(REPO / "configs" / "sac.yaml", overrides)
    cfg = dataclasses.replace(base, data=data, env=EnvConfig(scene="empty", max_steps=80))
    scene = load_scene("empty", data)
    assert scene.num_pedestrians == 12
    core = CrowdCore(scene, cfg.env, cfg.features)
    pedestrians = np.arange(scene.num_pedestrians)
    random = run_episodes(core, pedestrians, lambda obs, state: np.random.default_rng(0).uniform(-1, 1, (len(obs), 2)))
    assert random.success.mean() < 0.2

    trainer = SerialTrainer(cfg, tmp_path / "runs" / "empty", progress=False)
    while trainer.iteration < cfg.train.iterations:
        trainer.iterate()
    learned = run_episodes(core, pedestrians, lambda obs, state: trainer.sac.sac.act(obs, deterministic=True))
    assert learned.success.mean() >= 0.75, learned.success
    assert learned.length[learned.success].mean() < 40  # straight at the goal: 1.2 m at up to 1.5 m/s is 20 steps
