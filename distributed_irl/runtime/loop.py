"""Schedule logic shared by every runtime: rate limits that encode Algorithm 1, and the metrics line.

Pure Python: no ray, no torch.
"""

from __future__ import annotations

from collections import defaultdict, deque
from typing import Any

import numpy as np

from distributed_irl.actors.replay import RateLimiter
from distributed_irl.config import TrainConfig
from distributed_irl.types import EpisodeStats

EPISODE_WINDOW = 100
"""Episode statistics in the logs average the last this many finished training episodes."""


def env_step_budget(train: TrainConfig) -> int:
    """Env steps that go through the replay: iterations x num_envs (ReplayIRL, SAC) or x det_medirl_env_steps."""
    if train.algo == "det_medirl":
        return train.iterations * train.det_medirl_env_steps
    return train.iterations * train.num_envs


def make_rate_limits(train: TrainConfig, error_buffer: float = 0.0) -> dict[str, RateLimiter]:
    """The paper's ratios as limits on the replay's consumers.

    SAC: one update per `sac_every` env steps after `warmup_steps`. ReplayIRL: one reward update
    per `reward_every` env steps (i_IRL iterations) after warm-up. det-MEDIRL: one reward update
    per `det_medirl_env_steps` env steps, never early, with the writers at most one block ahead.
    `error_buffer` (in SAC updates) is the slack an asynchronous runtime allows; 0 in serial mode,
    which is strict lockstep.
    """
    limits = {"sac": RateLimiter(1.0 / train.sac_every, train.warmup_steps, error_buffer, error_buffer)}
    if train.algo == "replay_irl":
        slack = error_buffer / train.reward_every
        limits["reward"] = RateLimiter(1.0 / train.reward_every, train.warmup_steps, slack, slack, needs_episodes=True)
    elif train.algo == "det_medirl":
        limits["reward"] = RateLimiter(1.0 / train.det_medirl_env_steps, 0, 0.0, 1.0)
    return limits


class MetricsWindow:
    """Collects update metrics and finished episodes between two metrics lines."""

    def __init__(self) -> None:
        self.values: dict[str, list[float]] = defaultdict(list)
        self.episodes: deque[EpisodeStats] = deque(maxlen=EPISODE_WINDOW)

    def record(self, metrics: dict[str, float]) -> None:
        for key, value in metrics.items():
            self.values[key].append(value)

    def add_episodes(self, episodes: list[EpisodeStats]) -> None:
        self.episodes.extend(episodes)

    def line(self, counters: dict[str, Any]) -> dict[str, Any]:
        """One metrics line: the counters, window means of the update metrics, recent episode rates."""
        out = dict(counters)
        reward_updates = counters.get("reward_updates", 0)
        out["env_steps_per_reward_update"] = counters["env_steps"] / reward_updates if reward_updates else None
        out.update({key: float(np.mean(values)) for key, values in self.values.items()})
        if self.episodes:
            out["success_rate"] = float(np.mean([e.success for e in self.episodes]))
            out["goal_reached_rate"] = float(np.mean([e.goal_reached for e in self.episodes]))
            out["collided_rate"] = float(np.mean([e.num_collisions > 0 for e in self.episodes]))
            out["episode_return"] = float(np.mean([e.episode_return for e in self.episodes]))
            out["episode_length"] = float(np.mean([e.length for e in self.episodes]))
        self.values.clear()
        return out

    def state_dict(self) -> list[list[float]]:
        return [list(map(float, e)) for e in self.episodes]

    def load_state_dict(self, episodes: list[list[float]]) -> None:
        self.episodes.clear()
        for success, goal, collisions, ret, length in episodes:
            self.episodes.append(EpisodeStats(bool(success), bool(goal), int(collisions), ret, int(length)))
