"""How fast one replay actor takes chunks from several writers (`bench system`)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import ray

from distributed_irl.components.builder import Builder
from distributed_irl.config import ExperimentConfig
from distributed_irl.replay import ReplayBuffer
from distributed_irl.runtime.placement import connect, start_actor
from distributed_irl.types import TransitionBatch


def replay_ingest_rate(cfg: ExperimentConfig, num_writers: int = 2, seconds: float = 5.0) -> float:
    """Transitions/s one replay actor stores when `num_writers` actors push chunks at it as fast as it takes them.

    The chunks are `runtime.chunk_steps` x `train.num_envs` transitions of the configured feature
    size (the real shapes; the values do not matter), written with `add_chunk` as the workers do.
    Starts its own local Ray instance unless one is running.
    """
    started = connect(cfg, "local")
    try:
        kwargs = Builder(cfg).replay_kwargs()
        replay = start_actor(ReplayBuffer, {"num_cpus": 0}, **{**kwargs, "limits": {}, "budget": None})
        size = cfg.runtime.chunk_steps * cfg.train.num_envs
        rng = np.random.default_rng(cfg.seed)
        dim = kwargs["obs_dim"]
        chunk = TransitionBatch(
            obs=(rng.random((size, dim)) < 0.1).astype(np.float32),
            action=rng.uniform(-1, 1, (size, 2)).astype(np.float32),
            reward=np.zeros(size, np.float32),
            next_obs=(rng.random((size, dim)) < 0.1).astype(np.float32),
            terminated=np.zeros(size, bool),
            truncated=np.arange(size) % 500 == 499,  # episodes end now and then, as in training
            step=np.arange(size, dtype=np.int64) % 500,
            episode_id=np.arange(size, dtype=np.int64) // 500,
            policy_version=np.zeros(size, np.int64),
            behaviour_log_prob=np.zeros(size, np.float32),
            collided=np.zeros(size, bool),
        )

        @ray.remote(num_cpus=0)
        def write(replay: Any, chunk: TransitionBatch, seconds: float) -> int:
            stored, end = 0, time.perf_counter() + seconds
            while time.perf_counter() < end:
                stored += ray.get(replay.add_chunk.remote(chunk)).stored
            return stored

        ray.get(replay.add_chunk.remote(chunk))  # the actor is up
        start = time.perf_counter()
        total = sum(ray.get([write.remote(replay, chunk, seconds) for _ in range(num_writers)]))
        rate = total / (time.perf_counter() - start)
        ray.kill(replay)
        return rate
    finally:
        if started:
            ray.shutdown()
