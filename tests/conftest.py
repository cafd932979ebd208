"""Shared fixtures: a seeded generator, single-threaded torch, and scenes cached once per session."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from distributed_irl.config import DataConfig, ExperimentConfig, load_config

REPO = Path(__file__).resolve().parents[1]

# One intra-op thread: with two, OpenMP spin-waits turn a busy second core into 50x slowdowns.
torch.set_num_threads(1)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def data_cfg(tmp_path_factory: pytest.TempPathFactory) -> DataConfig:
    """The real UCY data with a cache private to this test session."""
    cfg = load_config(REPO / "configs" / "base.yaml").data
    return dataclasses.replace(cfg, ucy_dir=str(REPO / "data" / "ucy"), cache_dir=str(tmp_path_factory.mktemp("cache")))


@pytest.fixture(scope="session")
def experiment_cfg(data_cfg: DataConfig) -> ExperimentConfig:
    return dataclasses.replace(load_config(REPO / "configs" / "base.yaml"), data=data_cfg)


@pytest.fixture
def ray_local() -> object:
    """A real local Ray instance with 2 CPUs, started once and shared by the session's Ray tests."""
    import ray

    if not ray.is_initialized():
        one_thread = {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}
        ray.init(
            num_cpus=2,
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            log_to_driver=False,
            runtime_env=one_thread,
        )
    return ray
