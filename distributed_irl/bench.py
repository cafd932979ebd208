"""Benchmarks behind `distributed-irl bench`: figures are measured here, never in timed tests."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from distributed_irl.config import ExperimentConfig
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.crowd_nav import CrowdNavEnv
from distributed_irl.envs.crowd_nav_vec import CrowdNavVectorEnv


@contextlib.contextmanager
def one_core() -> Iterator[None]:
    """Run the block pinned to one CPU (Linux) so figures are per core; the affinity is restored after."""
    if not hasattr(os, "sched_setaffinity"):
        yield
        return
    cores = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cores)})
    try:
        yield
    finally:
        os.sched_setaffinity(0, cores)


def bench_env(cfg: ExperimentConfig, num_envs: int = 64, seconds: float = 3.0) -> dict[str, Any]:
    """Random-action steps per second of one env and of a vector of `num_envs`, features included."""
    with one_core():
        return _bench_env(cfg, num_envs, seconds)


def _bench_env(cfg: ExperimentConfig, num_envs: int, seconds: float) -> dict[str, Any]:
    scene = load_scene(cfg.env.scene, cfg.data)
    rng = np.random.default_rng(cfg.seed)

    env = CrowdNavEnv(scene, cfg.env, cfg.features)
    env.reset(seed=cfg.seed)
    actions = rng.uniform(-1, 1, size=(4096, 2)).astype(np.float32)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for action in actions[:512]:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        steps += 512
        actions = np.roll(actions, 512, axis=0)
    single = steps / (time.perf_counter() - start)

    vector = CrowdNavVectorEnv(num_envs, scene, cfg.env, cfg.features)
    vector.reset(seed=cfg.seed)
    batch = rng.uniform(-1, 1, size=(64, num_envs, 2)).astype(np.float32)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for action in batch:
            vector.step(action)
        steps += len(batch) * num_envs
    vectorised = steps / (time.perf_counter() - start)
    return {
        "single_env_steps_per_s": round(single, 1),
        "vector_env_steps_per_s": round(vectorised, 1),
        "num_envs": num_envs,
        "scene": cfg.env.scene,
    }


def bench_learner(cfg: ExperimentConfig, seconds: float = 5.0) -> dict[str, Any]:
    """SAC updates/s (batch `sac.batch_size`) and ReplayIRL reward updates/s (n_E + n_B real-length episodes).

    One core, one torch thread, the configured (paper) network sizes. Replay episodes are stood in
    for by expert trajectories with random actions: the cost depends only on their lengths.
    """
    with one_core():
        return _bench_learner(cfg, seconds)


def _bench_learner(cfg: ExperimentConfig, seconds: float) -> dict[str, Any]:
    import torch

    from distributed_irl.algos.reward_model import RewardModel
    from distributed_irl.algos.sac import SAC
    from distributed_irl.data.demos import load_demos
    from distributed_irl.types import TransitionBatch

    torch.set_num_threads(1)
    rng = np.random.default_rng(cfg.seed)
    demos = load_demos(cfg.env.scene, cfg.data, cfg.env, cfg.features)
    obs_dim = demos.features.shape[1]
    sac = SAC(obs_dim, 2, cfg.sac, seed=cfg.seed)
    size = cfg.sac.batch_size
    rows = rng.integers(len(demos.features) - 1, size=size)
    batch = TransitionBatch(
        obs=demos.features[rows],
        action=rng.uniform(-1, 1, size=(size, 2)).astype(np.float32),
        reward=rng.normal(size=size).astype(np.float32),
        next_obs=demos.features[rows + 1],
        terminated=np.zeros(size, bool),
        truncated=np.zeros(size, bool),
        step=np.zeros(size, np.int64),
        episode_id=np.zeros(size, np.int64),
        policy_version=np.zeros(size, np.int64),
        behaviour_log_prob=np.zeros(size, np.float32),
    )

    def rate(fn: Any) -> float:
        fn()  # warm-up
        count, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            fn()
            count += 1
        return count / (time.perf_counter() - start)

    sac_rate = rate(lambda: sac.update(batch))
    reward = RewardModel(obs_dim, 2, cfg.irl, seed=cfg.seed)
    expert = demos.sample_episodes(cfg.irl.num_expert_episodes, rng)
    agent = demos.sample_episodes(cfg.irl.num_agent_episodes, rng)
    agent = agent._replace(action=rng.uniform(-0.99, 0.99, size=agent.action.shape).astype(np.float32))
    reward_rate = rate(lambda: reward.update_replay_irl(expert, agent, sac.policy))
    return {
        "sac_updates_per_s": round(sac_rate, 2),
        "reward_updates_per_s": round(reward_rate, 2),
        "sac_batch": size,
        "reward_episodes": cfg.irl.num_expert_episodes + cfg.irl.num_agent_episodes,
        "reward_steps_per_update": int(len(expert.obs) + len(agent.obs)),
    }


def bench_system(cfg: ExperimentConfig, iterations: int = 3000, warmup_steps: int = 1000) -> dict[str, Any]:
    """ReplayIRL in local mode and in serial mode on this machine, against the standalone SAC update rate.

    Both runs use `cfg` (paper network sizes by default) with the given budget; their rates are
    averaged over the metrics lines after warm-up. Run directories go to a temporary folder.
    """
    import dataclasses
    import tempfile

    from distributed_irl.runtime.ray_runtime import train_ray
    from distributed_irl.runtime.run_dir import read_metrics
    from distributed_irl.runtime.serial import train_serial

    def steady_rate(run_dir: Any) -> float:
        lines = [m for m in read_metrics(run_dir) if m["iteration"] > warmup_steps + cfg.train.log_every]
        first, last = lines[0], lines[-1]
        return (last["iteration"] - first["iteration"]) / max(last["wall_time_s"] - first["wall_time_s"], 1e-9)

    standalone = bench_learner(cfg, seconds=5.0)["sac_updates_per_s"]
    with tempfile.TemporaryDirectory() as root:
        train = dataclasses.replace(
            cfg.train,
            algo="replay_irl",
            iterations=iterations,
            warmup_steps=warmup_steps,
            runs_dir=root,
            checkpoint_every=iterations,
        )
        local_dir, _ = train_ray(
            dataclasses.replace(cfg, train=dataclasses.replace(train, name="local")), mode="local", progress=False
        )
        local = steady_rate(local_dir)
        serial_dir, _ = train_serial(
            dataclasses.replace(cfg, train=dataclasses.replace(train, name="serial")), progress=False
        )
        serial = steady_rate(serial_dir)
    return {
        "local_iterations_per_s": round(local, 2),
        "serial_iterations_per_s": round(serial, 2),
        "standalone_sac_updates_per_s": standalone,
        "ratio_local_to_standalone_sac": round(local / standalone, 3),
        "num_rollout_workers": cfg.runtime.num_rollout_workers,
    }
