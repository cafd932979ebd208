"""A tiny training config (small nets, short episodes) shared by the runtime tests."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import pytest

from distributed_irl.config import ExperimentConfig, load_config

REPO = Path(__file__).resolve().parents[2]
TINY_MODEL = (
    "sac.hidden_sizes=[32, 32]",
    "sac.batch_size=32",
    "irl.hidden_sizes=[16, 16]",
    "irl.num_expert_episodes=2",
    "irl.num_agent_episodes=2",
    "env.max_steps=60",
    "train.warmup_steps=100",
)


class TinyConfig:
    """Builds quickstart configs with `TINY_MODEL`, runs under tmp_path and the session's data cache."""

    def __init__(self, experiment_cfg: ExperimentConfig, tmp_path: Path) -> None:
        self.experiment_cfg = experiment_cfg
        self.tmp_path = tmp_path

    def overrides(self, *extra: str) -> list[str]:
        """The same config as command-line overrides (for the CLI and for subprocesses)."""
        data = self.experiment_cfg.data
        return [*TINY_MODEL, f"train.runs_dir={self.tmp_path}", f"data.cache_dir={data.cache_dir}", *extra]

    def __call__(self, *extra: str) -> ExperimentConfig:
        cfg = load_config(
            REPO / "configs" / "quickstart.yaml", [*TINY_MODEL, f"train.runs_dir={self.tmp_path}", *extra]
        )
        return dataclasses.replace(cfg, data=self.experiment_cfg.data)


@pytest.fixture
def tiny_cfg(experiment_cfg: ExperimentConfig, tmp_path: Path) -> Callable[..., ExperimentConfig]:
    return TinyConfig(experiment_cfg, tmp_path)
