"""`ReplayBuffer` shell: the ring buffer plus per-consumer rate limits and Arrow snapshots.

A `RateLimiter` is Reverb's SampleToInsertRatio: after `min_inserts` transitions, a consumer may
take `samples_per_insert` samples per inserted transition; it may run up to `sample_ahead`
samples ahead of that, and the writers up to `insert_ahead` samples' worth ahead of it. Samples
beyond are refused (the caller retries), and so are inserts, so asynchrony changes speed, never
the algorithm's ratios.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from distributed_irl.replay.ring import EpisodeReplay, load_replay, save_replay
from distributed_irl.types import EpisodeBatch, TransitionBatch


class InsertReceipt(NamedTuple):
    """What `ReplayBuffer.add_chunk` tells the writer."""

    stored: int
    """Transitions of the chunk stored (fewer at the budget)."""
    num_inserted: int
    """Transitions inserted in total after this chunk (monotone: the newest receipt has the exact count)."""
    can_insert: bool
    """Whether the next chunk may go in now (`ReplayBuffer.can_insert`)."""


@dataclass
class RateLimiter:
    """Bounds one consumer's samples to `samples_per_insert` per inserted transition (after `min_inserts`)."""

    samples_per_insert: float
    min_inserts: int
    sample_ahead: float
    insert_ahead: float
    needs_episodes: bool = False
    """The consumer samples whole episodes: it cannot hold the writers back before one has completed."""
    samples: int = 0

    def allowed(self, inserts: int) -> float:
        """Samples the consumer is entitled to after `inserts` transitions."""
        return max(0.0, (inserts - self.min_inserts) * self.samples_per_insert)

    def can_sample(self, inserts: int) -> bool:
        return inserts >= self.min_inserts and self.samples + 1 <= self.allowed(inserts) + self.sample_ahead

    def can_insert(self, inserts: int) -> bool:
        """A chunk may go in while the consumer's backlog is within `insert_ahead` (chunks are admitted whole)."""
        return self.allowed(inserts) - self.samples <= self.insert_ahead


class ReplayBuffer:
    """Holds the `EpisodeReplay` ring, serves SAC batches and reward-learner episodes under rate limits.

    Args:
        limits: rate limiter per consumer name ("sac", "reward"); a consumer without one is unlimited.
        budget: transitions accepted in total (the run's env-step budget); later inserts are dropped.
    """

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        action_dim: int,
        limits: dict[str, RateLimiter],
        seed: np.random.SeedSequence,
        budget: int | None = None,
    ) -> None:
        self.replay = EpisodeReplay(capacity, obs_dim, action_dim)
        self.limits = limits
        self.rng = np.random.default_rng(seed)
        self.budget = budget
        self.draining = False
        """Set while the driver cuts a checkpoint: no chunk comes until it is over, so a consumer that the
        rate limit holds back returns from its call instead of waiting (`draining`)."""

    def set_draining(self, draining: bool) -> None:
        self.draining = draining

    def stop_waiting(self, consumer: str) -> bool:
        """Whether a consumer the rate limit refuses should return from its call rather than wait: while the
        driver cuts a checkpoint, or when it needs whole episodes, the budget is in and none completed (a
        budget shorter than any episode: none ever will)."""
        if self.draining:
            return True
        limit = self.limits.get(consumer)
        at_budget = self.budget is not None and self.num_inserted >= self.budget
        return at_budget and limit is not None and limit.needs_episodes and self.replay.num_complete_episodes == 0

    @property
    def num_inserted(self) -> int:
        return self.replay.num_added

    def can_insert(self) -> bool:
        """False while some consumer lags more than its buffer behind the inserts (the writer should wait)."""
        have_episodes = self.replay.num_complete_episodes > 0
        return all(
            limit.can_insert(self.num_inserted)
            for limit in self.limits.values()
            if have_episodes or not limit.needs_episodes
        )

    def add(self, batch: TransitionBatch) -> int:
        """Insert a chunk (cut at the budget); returns the number of transitions stored."""
        count = len(batch.reward)
        if self.budget is not None:
            count = max(0, min(count, self.budget - self.num_inserted))
            batch = TransitionBatch(*(np.asarray(field)[:count] for field in batch))
        if count:
            self.replay.add(batch)
        return count

    def add_chunk(self, batch: TransitionBatch) -> InsertReceipt:
        """`add`, and what a remote writer needs to know afterwards, in one call."""
        stored = self.add(batch)
        return InsertReceipt(stored, self.num_inserted, self.can_insert())

    def _take(self, consumer: str) -> bool:
        limit = self.limits.get(consumer)
        if limit is None:
            return True
        if not limit.can_sample(self.num_inserted):
            return False
        limit.samples += 1
        return True

    def sample(self, batch_size: int, consumer: str = "sac") -> TransitionBatch | None:
        """A uniform batch, or None while the consumer's rate limit says wait."""
        if len(self.replay) == 0 or not self._take(consumer):
            return None
        return self.replay.sample(batch_size, self.rng)

    def sample_many(self, batch_size: int, count: int, consumer: str = "sac") -> list[TransitionBatch]:
        """Up to `count` batches, as many as the rate limit grants now (one remote call for several updates)."""
        batches: list[TransitionBatch] = []
        while len(batches) < count and (batch := self.sample(batch_size, consumer)) is not None:
            batches.append(batch)
        return batches

    def sample_episodes(self, num_episodes: int, consumer: str = "reward") -> EpisodeBatch | None:
        """Whole completed episodes, or None while rate-limited or none has completed yet."""
        if self.replay.num_complete_episodes == 0 or not self._take(consumer):
            return None
        return self.replay.sample_episodes(num_episodes, self.rng)

    def take_turn(self, consumer: str) -> bool:
        """Count one sample for a consumer that needs no data (det-MEDIRL's reward step); False while limited."""
        return self._take(consumer)

    def refund(self, consumer: str, count: int) -> None:
        """Give back samples a consumer took but will never use (prefetched batches dropped at a checkpoint)."""
        self.limits[consumer].samples -= count

    def counters(self) -> dict[str, int]:
        out = {"inserted": self.num_inserted, "stored": len(self.replay), "episodes": self.replay.num_complete_episodes}
        out.update({f"{name}_samples": limit.samples for name, limit in self.limits.items()})
        return out

    def save(self, path: str | Path) -> None:
        save_replay(self.replay, path)

    def state_dict(self) -> dict[str, Any]:
        """Counters and RNG (the contents go to the Arrow snapshot)."""
        return {
            "rng": self.rng.bit_generator.state,
            "samples": {name: limit.samples for name, limit in self.limits.items()},
        }

    def restore(self, path: str | Path | None, state: dict[str, Any]) -> None:
        """Load a snapshot written by `save` (if any) and the counters and RNG of `state_dict`."""
        if path is not None:
            self.replay = load_replay(path)
        self.rng.bit_generator.state = state["rng"]
        for name, samples in state["samples"].items():
            self.limits[name].samples = int(samples)
