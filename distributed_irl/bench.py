"""Benchmarks behind `distributed-irl bench`: figures are measured here, never in timed tests."""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from distributed_irl.config import ExperimentConfig
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.crowd_nav import CrowdNavEnv
from distributed_irl.envs.crowd_nav_vec import CrowdNavVectorEnv


def pin_to_one_core() -> int | None:
    """Pin this process to one CPU (Linux) so figures are per core; returns the core or None."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    core = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    return core


def bench_env(cfg: ExperimentConfig, num_envs: int = 64, seconds: float = 3.0) -> dict[str, Any]:
    """Random-action steps per second of one env and of a vector of `num_envs`, features included."""
    pin_to_one_core()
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
    import torch

    from distributed_irl.algos.reward_model import RewardModel
    from distributed_irl.algos.sac import SAC
    from distributed_irl.data.demos import load_demos
    from distributed_irl.types import TransitionBatch

    pin_to_one_core()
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
