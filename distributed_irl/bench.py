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
