from __future__ import annotations

import dataclasses

import numpy as np
import torch

from distributed_irl.components.builder import Builder
from distributed_irl.components.rollout import RolloutWorker
from distributed_irl.config import ExperimentConfig, load_config
from distributed_irl.objectives import make_objective
from distributed_irl.replay import EpisodeReplay, RateLimiter, ReplayBuffer


def test_rate_limiter_keeps_the_ratio_within_its_buffer() -> None:
    limiter = RateLimiter(samples_per_insert=1 / 3, min_inserts=10, sample_ahead=2, insert_ahead=2)
    assert not limiter.can_sample(9)  # warm-up
    inserts = 10
    for _ in range(300):
        inserts += 1
        while limiter.can_sample(inserts):
            limiter.samples += 1
        assert abs(limiter.samples - (inserts - 10) / 3) <= 2 + 1e-9
    # Inserts are refused while the consumer lags more than the buffer behind them.
    assert limiter.can_insert(inserts)
    assert not limiter.can_insert(inserts + 15)  # the consumer ran 2 ahead; 15 inserts put it 3 behind


def test_serial_schedule_is_algorithm_1() -> None:
    limits = (
        make_objective(load_config(None, ["train.warmup_steps=5", "train.reward_every=3"])).schedule().rate_limits()
    )
    sac, reward = limits["sac"], limits["reward"]
    done_sac, done_reward = [], []
    for inserts in range(1, 15):
        while sac.can_sample(inserts):
            sac.samples += 1
            done_sac.append(inserts)
        while reward.can_sample(inserts):
            reward.samples += 1
            done_reward.append(inserts)
    assert done_sac == list(range(6, 15))  # one SAC update per env step after 5 warm-up steps
    assert done_reward == [8, 11, 14]  # one reward update every 3 iterations


def test_shells_collect_add_sample_update(experiment_cfg: ExperimentConfig) -> None:
    cfg = dataclasses.replace(
        load_config(
            None, ["sac.hidden_sizes=[16]", "irl.hidden_sizes=[8]", "train.warmup_steps=0", "env.max_steps=30"]
        ),
        data=experiment_cfg.data,
    )
    build = Builder(cfg)
    sac, reward, replay = build.sac_learner(), build.reward_learner(), ReplayBuffer(**build.replay_kwargs())
    assert reward is not None
    worker = RolloutWorker(
        **Builder(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, num_envs=2))).worker_kwargs(0, 1)
    )
    obs_dim = worker.env.core.num_features
    worker.set_weights(sac.weights())
    warmup = worker.collect(3, random=True)
    np.testing.assert_allclose(warmup.transitions.behaviour_log_prob, -2 * np.log(2), rtol=1e-6)  # uniform on [-1, 1]^2
    assert replay.add(warmup.transitions) == 6
    chunk = worker.collect(40)
    assert len(chunk.transitions.reward) == 80 and np.all(chunk.transitions.policy_version == 0)
    # The worker records log pi of each action under the policy that chose it.
    t = chunk.transitions
    with torch.no_grad():
        expected = worker.policy.log_prob(torch.as_tensor(t.obs), torch.as_tensor(t.action)).numpy()
    unsaturated = np.abs(t.action).max(axis=1) < 0.999  # atanh of a rounded tanh is exact only away from +-1
    np.testing.assert_allclose(t.behaviour_log_prob[unsaturated], expected[unsaturated], atol=2e-3)
    assert len(chunk.episodes) >= 2  # 30-step episodes ended inside the chunk
    assert replay.add(chunk.transitions) == 80
    batch = replay.sample(16, "sac")
    assert batch is not None and batch.obs.shape == (16, obs_dim)
    metrics = sac.update(batch)
    assert np.isfinite(metrics["critic_loss"])
    episodes = replay.sample_episodes(4, "reward")
    assert episodes is not None
    reward.set_policy_weights(sac.weights())
    assert np.isfinite(reward.update(episodes)["reward_loss"])
    sac.set_reward_weights(reward.weights())
    assert sac.reward_version == 1
    # Newer weights reach the worker; older ones are ignored.
    worker.set_weights(sac.weights())
    assert worker.policy_version == 1


def test_a_collision_ending_reaches_the_reward_learner_as_collided(experiment_cfg: ExperimentConfig) -> None:
    cfg = dataclasses.replace(
        load_config(None, ["sac.hidden_sizes=[16]", "env.end_on_collision=true", "env.max_steps=30"]),
        data=experiment_cfg.data,
    )
    worker = RolloutWorker(**Builder(cfg).worker_kwargs(0, 1))
    state = worker.env.state
    assert state is not None
    # Stand where another pedestrian walks at the next frame: the step collides and ends the episode.
    ped_pos, _, mask = worker.env.core.pedestrians_at(state.frame + 1, state.pedestrian)
    other = ped_pos[0][np.flatnonzero(mask[0])[0]]
    worker.env.state = dataclasses.replace(state, pos=other[None].copy(), prev_pos=other[None].copy(), step=state.step)
    chunk = worker.collect(1, random=True)
    t = chunk.transitions
    assert t.terminated[0] and t.collided[0] and not t.truncated[0]
    (stats,) = chunk.episodes
    assert not stats.goal_reached and not stats.success and stats.num_collisions == 1
    replay = EpisodeReplay(100, worker.env.core.num_features, 2)
    replay.add(t)
    episodes = replay.sample_episodes(1, np.random.default_rng(0))
    assert episodes.terminated[0] and episodes.collided[0]
    restored = EpisodeReplay.from_arrow(replay.to_arrow())  # the flag survives a snapshot
    assert restored.sample_episodes(1, np.random.default_rng(0)).collided[0]
