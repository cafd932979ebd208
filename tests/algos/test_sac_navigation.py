"""SAC learns to reach its goal in an empty scene, through the whole pipeline (.vsp -> env -> trainer)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from distributed_irl.config import CleaningConfig, DataConfig, EnvConfig, SceneConfig, load_config
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.dynamics import CrowdCore
from distributed_irl.envs.rollouts import run_episodes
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


@pytest.mark.slow
def test_sac_reaches_the_goal_in_an_empty_scene(tmp_path: Path) -> None:
    data = write_empty_scene(tmp_path)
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
