from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from distributed_irl.replay import EpisodeReplay, RateLimiter, ReplayBuffer, load_replay, save_replay
from distributed_irl.types import TransitionBatch


def chunk(episode_ids: list[int], steps: list[int], ends: list[bool], obs_value: float = 0.0) -> TransitionBatch:
    n = len(episode_ids)
    return TransitionBatch(
        obs=np.full((n, 3), obs_value, np.float32) + np.arange(n)[:, None],
        action=np.zeros((n, 2), np.float32),
        reward=np.arange(n, dtype=np.float32),
        next_obs=np.zeros((n, 3), np.float32),
        terminated=np.array(ends),
        truncated=np.zeros(n, bool),
        step=np.array(steps),
        episode_id=np.array(episode_ids),
        policy_version=np.zeros(n, np.int64),
        behaviour_log_prob=-np.arange(n, dtype=np.float32) / 4,
        collided=np.zeros(n, bool),
    )


def test_interleaved_episodes_complete_in_order() -> None:
    replay = EpisodeReplay(100, 3, 2)
    replay.add(chunk([0, 1, 0, 1], [0, 0, 1, 1], [False, False, False, False]))
    assert replay.num_complete_episodes == 0
    replay.add(chunk([0, 1, 1], [2, 2, 3], [True, False, True]))
    assert replay.num_complete_episodes == 2
    batch = replay.sample_episodes(50, np.random.default_rng(0))
    for e in range(batch.num_episodes):
        steps = batch.step[batch.episode == e]
        np.testing.assert_array_equal(steps, np.arange(len(steps)))  # whole episodes, in order
        assert len(steps) in (3, 4)


def test_episodes_carry_their_behaviour_log_prob_and_how_they_ended() -> None:
    replay = EpisodeReplay(100, 3, 2)
    # Episode 0 reaches its goal (terminated); episode 1 is cut (truncated).
    batch = chunk([0, 1, 0, 1, 0], [0, 0, 1, 1, 2], [False, False, False, False, True])
    replay.add(batch._replace(truncated=np.array([False, False, False, True, False])))
    assert replay.num_complete_episodes == 2
    sampled = replay.sample_episodes(40, np.random.default_rng(0))
    for e in range(sampled.num_episodes):
        rows = sampled.episode == e
        first_obs = sampled.obs[rows][0, 0]  # obs rows are offset by their chunk index
        episode_id = 0 if first_obs == 0 else 1
        expected = [0, 2, 4] if episode_id == 0 else [1, 3]
        np.testing.assert_array_equal(sampled.behaviour_log_prob[rows], -np.array(expected, np.float32) / 4)
        assert sampled.terminated[e] == (episode_id == 0)


def test_ring_wraps_and_forgets_broken_episodes() -> None:
    replay = EpisodeReplay(6, 3, 2)
    replay.add(chunk([0, 0, 0], [0, 1, 2], [False, False, True]))
    replay.add(chunk([1, 1, 1], [0, 1, 2], [False, False, True]))
    assert replay.num_complete_episodes == 2 and len(replay) == 6
    replay.add(chunk([2, 2], [0, 1], [False, True]))  # overwrites two steps of episode 0
    assert len(replay) == 6 and replay.num_added == 8
    assert sorted(replay._complete_ids) == [1, 2]
    batch = replay.sample(64, np.random.default_rng(1))
    assert batch.obs.shape == (64, 3) and batch.obs.dtype == np.float32
    assert batch.terminated.dtype == bool and batch.step.dtype == np.int64
    assert set(batch.episode_id.tolist()) <= {0, 1, 2}


def test_episode_without_its_start_is_never_whole() -> None:
    replay = EpisodeReplay(4, 3, 2)
    replay.add(chunk([0, 0, 0], [0, 1, 2], [False, False, False]))
    replay.add(chunk([0, 0, 0], [3, 4, 5], [False, False, True]))  # its start is overwritten meanwhile
    assert replay.num_complete_episodes == 0
    with pytest.raises(ValueError, match="no completed episode"):
        replay.sample_episodes(1, np.random.default_rng(0))


def test_uniform_sampling_is_reproducible_and_covers_the_buffer() -> None:
    replay = EpisodeReplay(10, 3, 2)
    replay.add(chunk(list(range(10)), [0] * 10, [True] * 10))
    a = replay.sample(2000, np.random.default_rng(5))
    b = replay.sample(2000, np.random.default_rng(5))
    np.testing.assert_array_equal(a.reward, b.reward)
    counts = np.bincount(a.reward.astype(int), minlength=10)
    assert counts.min() > 150  # roughly uniform over all 10 slots


def test_snapshot_round_trip_is_exact(tmp_path: Path) -> None:
    replay = EpisodeReplay(7, 3, 2)
    replay.add(chunk([0, 1, 0, 1], [0, 0, 1, 1], [False, False, True, False]))
    replay.add(chunk([1, 2, 2, 3, 2], [2, 0, 1, 0, 2], [True, False, False, False, True], obs_value=10))
    save_replay(replay, tmp_path / "replay.arrow")
    restored = load_replay(tmp_path / "replay.arrow")
    assert restored.num_added == replay.num_added and len(restored) == len(replay)
    assert restored._complete_ids == replay._complete_ids
    for rng_seed in range(3):
        x = replay.sample_episodes(4, np.random.default_rng(rng_seed))
        y = restored.sample_episodes(4, np.random.default_rng(rng_seed))
        np.testing.assert_array_equal(x.obs, y.obs)
        np.testing.assert_array_equal(x.behaviour_log_prob, y.behaviour_log_prob)
        np.testing.assert_array_equal(x.terminated, y.terminated)
        np.testing.assert_array_equal(
            replay.sample(9, np.random.default_rng(rng_seed)).obs,
            restored.sample(9, np.random.default_rng(rng_seed)).obs,
        )
    # Both continue identically.
    more = chunk([3, 3], [1, 2], [False, True], obs_value=20)
    replay.add(more)
    restored.add(more)
    assert restored._complete_ids == replay._complete_ids


@pytest.mark.parametrize("episode_ends", [False, True])
def test_a_consumer_of_whole_episodes_stops_waiting_only_when_none_can_come(episode_ends: bool) -> None:
    limits = {
        "sac": RateLimiter(1.0, 0, 0.0, 0.0),
        "reward": RateLimiter(1 / 3, 0, 0.0, 0.0, needs_episodes=True),
    }
    replay = ReplayBuffer(10, 3, 2, limits, np.random.SeedSequence(0), budget=10)
    replay.add(chunk([0] * 6, list(range(6)), [False] * 5 + [episode_ends]))
    assert not replay.stop_waiting("reward") and not replay.stop_waiting("sac")  # more transitions will come
    replay.add(chunk([1] * 4, list(range(4)), [False] * 4))
    assert replay.num_inserted == 10  # the budget is in
    assert replay.stop_waiting("reward") is not episode_ends  # no whole episode, and none will ever come
    assert not replay.stop_waiting("sac")  # SAC's batches need no whole episode
    replay.set_draining(True)  # a checkpoint's cut: nobody waits
    assert replay.stop_waiting("reward") and replay.stop_waiting("sac")
