"""Shared fixtures: a seeded generator, single-threaded torch, scenes cached once per session, tiny configs."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Generator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from distributed_irl.config import CleaningConfig, DataConfig, ExperimentConfig, SceneConfig, load_config

REPO = Path(__file__).resolve().parents[1]

# One intra-op thread: with two, OpenMP spin-waits turn a busy second core into 50x slowdowns.
torch.set_num_threads(1)


def pytest_report_header(config: pytest.Config) -> str | None:
    """This host's one-core fp32 GEMM rate, before any test runs: the suite's times compare across hosts of one
    kind (measured 52-138 GFLOP/s) only beside it. Once, in the process that reports (xdist's controller)."""
    if hasattr(config, "workerinput"):
        return None
    from distributed_irl.runtime.bench.speed import HOST_GEMM_SHAPE, host_gemm_gflop_per_s

    rows, width = HOST_GEMM_SHAPE
    rate = host_gemm_gflop_per_s()
    return f"host: one core's fp32 GEMM ({rows}x{width} @ {width}x{width}) at {rate} GFLOP/s"


@pytest.hookimpl(wrapper=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> Generator[None, None, None]:
    """The Ray tests in two xdist groups (`make test` runs `-n 2 --dist loadgroup`), each run in order on one
    worker: those on the session's Ray instance (`ray_local`), and those whose Ray lives in processes they
    start. So at most two Ray instances run at once, and no test's Ray outlives it. A wrapper: the groups are
    marked before xdist reads them."""
    for item in items:
        if item.get_closest_marker("ray"):
            in_session = "ray_local" in getattr(item, "fixturenames", ())
            item.add_marker(pytest.mark.xdist_group("ray-session" if in_session else "ray-processes"))
    return (yield)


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
    """A real local Ray instance with 2 CPUs, started once and shared by the session's Ray tests (in-process
    `train`, `evaluate` and `sweep` calls reuse it), with the runtime env the CLI's own instance has."""
    import ray

    if not ray.is_initialized():
        one_thread = {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "RAY_CHDIR_TO_TRIAL_DIR": "0"}}
        ray.init(
            address="local",
            num_cpus=2,
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            log_to_driver=False,
            runtime_env=one_thread,
        )
    wait_for_free_cpus(ray)
    return ray


@pytest.fixture
def settle_ray() -> Callable[[Any], None]:
    """`wait_for_free_cpus`, for a test that checks a run gave its CPUs back."""
    return wait_for_free_cpus


def wait_for_free_cpus(ray: Any, timeout_s: float = 60.0) -> None:
    """Until every CPU of the session's Ray is free again: the actors an earlier run killed (`ray.kill` does not
    wait) may still be holding theirs, and a test that counts free CPUs, or needs them all, would see theirs."""
    deadline = time.monotonic() + timeout_s
    while ray.available_resources().get("CPU", 0) < ray.cluster_resources()["CPU"] and time.monotonic() < deadline:
        time.sleep(0.2)


TINY_MODEL = (
    "sac.hidden_sizes=[32, 32]",
    "sac.batch_size=32",
    "irl.hidden_sizes=[16, 16]",
    "irl.num_expert_episodes=2",
    "irl.num_agent_episodes=2",
    "env.max_steps=60",
    "train.warmup_steps=100",
    # Algorithm 1 step for step (one env per iteration), the schedule the runtime tests count in.
    "train.num_envs=1",
    "train.sac_every=1",
    "train.reward_every=3",
    # Tiny nets make the env and the reward learner the bottleneck, not the SAC update: a core kept for the
    # SAC learner would squeeze the rest of a local run (and its restarts) onto the other one.
    "runtime.pin_sac_learner=false",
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


@pytest.fixture(scope="module")
def module_tiny_cfg(experiment_cfg: ExperimentConfig, tmp_path_factory: pytest.TempPathFactory) -> TinyConfig:
    """`tiny_cfg` for module-scoped fixtures: a run trained once and read by several tests."""
    return TinyConfig(experiment_cfg, tmp_path_factory.mktemp("module"))


Track = tuple[tuple[float, float], tuple[float, float], int, int]
"""A straight walk: start and end in metres, first and last frame."""


def write_scene(root: Path, name: str, tracks: list[Track]) -> DataConfig:
    """A synthetic scene of straight walks (`Track`s) as a .vsp file, with a 0.02 m/px homography (the origin at
    the image centre, y up), as scene `name` of the returned data config."""
    lines = [f"{len(tracks)} - the number of splines"]
    for start, end, first, last in tracks:
        lines += ["2 - Num of control points"]
        points = ((np.asarray(start) / 0.02, first), (np.asarray(end) / 0.02, last))
        lines += [f"{x:.6f} {y:.6f} {frame} 0.0 - (2D point, m_id)" for (x, y), frame in points]
    (root / f"{name}.vsp").write_text("\r\n".join(lines) + "\r\n")
    (root / "H.txt").write_text("0 0.02 -7.2\n-0.02 0 5.76\n0 0 1\n")
    scene = SceneConfig((f"{name}.vsp",), "H.txt", "none.png", (-50.0, -50.0, 50.0, 50.0))
    return DataConfig(
        ucy_dir=str(root),
        cache_dir=str(root / "cache"),
        cleaning=CleaningConfig(min_duration_s=0.0),
        scenes={name: scene},
    )


def write_empty_scene(root: Path, num_pedestrians: int = 12) -> DataConfig:
    """Pedestrians walking 1.2 m straight, one at a time, so every episode's scene is empty (scene "empty")."""
    rng = np.random.default_rng(3)
    tracks: list[Track] = []
    for i in range(num_pedestrians):
        start = rng.uniform(-2.0, 2.0, size=2)
        angle = rng.uniform(-np.pi, np.pi)
        end = start + 1.2 * np.array([np.cos(angle), np.sin(angle)])
        tracks.append((tuple(start), tuple(end), 100 * i, 100 * i + 40))
    return write_scene(root, "empty", tracks)


def write_crossing_scene(root: Path, num_pairs: int = 6) -> DataConfig:
    """Pairs of people, one pair at a time, crossing each other's path 1 m from their starts and walking on 0.6 m
    (scene "crossing"): one at 1.25 m/s, at the crossing 0.8 s in, the other at 0.8 m/s, passing 0.3 m behind it.
    An agent in the slower one's place that walks straight at its goal at 1.25 m/s collides."""
    rng = np.random.default_rng(4)
    tracks: list[Track] = []
    for i in range(num_pairs):
        centre = rng.uniform(-2.0, 2.0, size=2)
        angle = rng.uniform(-np.pi, np.pi)
        along, across = np.array([np.cos(angle), np.sin(angle)]), np.array([-np.sin(angle), np.cos(angle)])
        first = 100 * i
        tracks.append((tuple(centre - across), tuple(centre + 0.6 * across), first, first + 32))  # 1.25 m/s
        tracks.append((tuple(centre - along), tuple(centre + 0.6 * along), first, first + 50))  # 0.8 m/s
    return write_scene(root, "crossing", tracks)


@pytest.fixture
def empty_scene(tmp_path: Path) -> DataConfig:
    """The data config of an empty scene (see `write_empty_scene`) under tmp_path, as scene "empty"."""
    return write_empty_scene(tmp_path)


@pytest.fixture
def crossing_scene(tmp_path: Path) -> DataConfig:
    """The data config of the crossing scene (see `write_crossing_scene`) under tmp_path, as scene "crossing"."""
    return write_crossing_scene(tmp_path)
