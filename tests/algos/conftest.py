"""Fixtures of the learning tests: training in a synthetic scene (tests/conftest.py) against a random policy."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from distributed_irl.config import DataConfig, load_config
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.rollouts import Rollouts, run_episodes
from distributed_irl.envs.simulator import CrowdCore
from distributed_irl.runtime.serial import SerialTrainer

REPO = Path(__file__).resolve().parents[2]


def train_in_scene(
    preset: str, overrides: list[str], data: DataConfig, scene: str, runs: Path
) -> tuple[Rollouts, Rollouts]:
    """Train a preset (with overrides) serially in a synthetic scene (`write_scene`), 80-step episodes.

    Returns the episodes of every pedestrian under a uniform-random policy and under the trained policy's mean
    action.
    """
    base = load_config(REPO / "configs" / preset, [*overrides, f"train.runs_dir={runs}", f"train.name={scene}"])
    cfg = dataclasses.replace(base, data=data, env=dataclasses.replace(base.env, scene=scene, max_steps=80))
    core = CrowdCore(load_scene(scene, data), cfg.env, cfg.features)
    pedestrians = np.arange(core.scene.num_pedestrians)
    uniform = np.random.default_rng(0)
    random = run_episodes(core, pedestrians, lambda obs, state: uniform.uniform(-1, 1, (len(obs), 2)))
    trainer = SerialTrainer(cfg, runs / scene, progress=False)
    while trainer.iteration < cfg.train.iterations:
        trainer.iterate()
    learned = run_episodes(core, pedestrians, lambda obs, state: trainer.sac.sac.act(obs, deterministic=True))
    return random, learned


@pytest.fixture
def train_on_empty_scene(
    tmp_path: Path, empty_scene: DataConfig
) -> Callable[[str, list[str]], tuple[Rollouts, Rollouts]]:
    """`train_in_scene` in the empty scene (`write_empty_scene`)."""
    return lambda preset, overrides: train_in_scene(preset, overrides, empty_scene, "empty", tmp_path / "runs")


@pytest.fixture
def train_on_crossing_scene(
    tmp_path: Path, crossing_scene: DataConfig
) -> Callable[[str, list[str]], tuple[Rollouts, Rollouts]]:
    """`train_in_scene` in the crossing scene (`write_crossing_scene`)."""
    return lambda preset, overrides: train_in_scene(preset, overrides, crossing_scene, "crossing", tmp_path / "runs")
