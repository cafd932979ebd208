"""Fixtures of the learning tests: a synthetic empty scene, and training on it against a random policy."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from distributed_irl.config import CleaningConfig, DataConfig, EnvConfig, SceneConfig, load_config
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.rollouts import Rollouts, run_episodes
from distributed_irl.envs.simulator import CrowdCore
from distributed_irl.runtime.serial import SerialTrainer

REPO = Path(__file__).resolve().parents[2]


def write_empty_scene(root: Path, num_pedestrians: int = 12) -> DataConfig:
    """Pedestrians walking 1.2 m straight, one at a time, so every episode's scene is empty."""
    rng = np.random.default_rng(3)
    lines = [f"{num_pedestrians} - the number of splines"]
    for i in range(num_pedestrians):
        start = rng.uniform(-100, 100, size=2)
        angle = rng.uniform(-np.pi, np.pi)
        end = start + 60.0 * np.array([np.cos(angle), np.sin(angle)])  # 60 px = 1.2 m at 0.02 m/px
        first = 100 * i
        lines += ["2 - Num of control points"]
        lines += [f"{x:.6f} {y:.6f} {f} 0.0 - (2D point, m_id)" for (x, y), f in ((start, first), (end, first + 40))]
    (root / "empty.vsp").write_text("\r\n".join(lines) + "\r\n")
    # (row, col) -> metres with 0.02 m/px, the origin at the image centre, y up.
    (root / "H.txt").write_text("0 0.02 -7.2\n-0.02 0 5.76\n0 0 1\n")
    scene = SceneConfig(("empty.vsp",), "H.txt", "none.png", (-50.0, -50.0, 50.0, 50.0))
    return DataConfig(
        ucy_dir=str(root),
        cache_dir=str(root / "cache"),
        cleaning=CleaningConfig(min_duration_s=0.0),
        scenes={"empty": scene},
    )


@pytest.fixture
def empty_scene(tmp_path: Path) -> DataConfig:
    """The data config of an empty scene (see `write_empty_scene`) under tmp_path, as scene "empty"."""
    return write_empty_scene(tmp_path)


@pytest.fixture
def train_on_empty_scene(
    tmp_path: Path, empty_scene: DataConfig
) -> Callable[[str, list[str]], tuple[Rollouts, Rollouts]]:
    """Train a preset (with overrides) serially on the empty scene, 80-step episodes.

    Returns the episodes of every pedestrian under a uniform-random policy and under the trained
    policy's mean action.
    """

    def train(preset: str, overrides: list[str]) -> tuple[Rollouts, Rollouts]:
        paths = [f"train.runs_dir={tmp_path / 'runs'}", "train.name=empty"]
        base = load_config(REPO / "configs" / preset, [*overrides, *paths])
        cfg = dataclasses.replace(base, data=empty_scene, env=EnvConfig(scene="empty", max_steps=80))
        core = CrowdCore(load_scene("empty", empty_scene), cfg.env, cfg.features)
        pedestrians = np.arange(core.scene.num_pedestrians)
        uniform = np.random.default_rng(0)
        random = run_episodes(core, pedestrians, lambda obs, state: uniform.uniform(-1, 1, (len(obs), 2)))
        trainer = SerialTrainer(cfg, tmp_path / "runs" / "empty", progress=False)
        while trainer.iteration < cfg.train.iterations:
            trainer.iterate()
        learned = run_episodes(core, pedestrians, lambda obs, state: trainer.sac.sac.act(obs, deterministic=True))
        return random, learned

    return train
