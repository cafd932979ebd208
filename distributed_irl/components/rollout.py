"""`RolloutWorker`: a vector of crowd envs and a CPU copy of the policy, collecting transitions."""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
import torch

from distributed_irl.config import DataConfig, EnvConfig, FeaturesConfig, SACConfig, training_scenes
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.crowd_nav_vec import CrowdNavVectorEnv
from distributed_irl.envs.rollouts import Rollouts, run_episodes
from distributed_irl.envs.simulator import state_arrays
from distributed_irl.nets.mlp import load_numpy_state_dict
from distributed_irl.nets.policy import TanhGaussianPolicy, episode_actor
from distributed_irl.types import Chunk, EpisodeStats, TransitionBatch, Weights

ACTION_DIM = 2
UNIFORM_LOG_DENSITY = -ACTION_DIM * math.log(2.0)
"""log-density of a uniform action on [-1, 1]^A (the warm-up actions)."""
_COUNTER_BITS = 31
_INCARNATION_BITS = 20
"""Episode ids are (worker index, incarnation, counter) in bits 51+, 31-50 and 0-30. The incarnation is
drawn from the OS at every start, so a worker that Ray restarts (same arguments) never reuses the ids
of episodes its previous life left in the replay."""


class RolloutWorker:
    """Steps `num_envs` crowd episodes with its own policy copy and returns chunks of transitions.

    Each transition is tagged with the version of the policy weights that chose its action.
    """

    def __init__(
        self,
        env_cfg: EnvConfig,
        features_cfg: FeaturesConfig,
        data_cfg: DataConfig,
        sac_cfg: SACConfig,
        num_envs: int,
        worker_index: int,
        seed: np.random.SeedSequence,
    ) -> None:
        env_seq, action_seq, noise_seq, rollout_seq = seed.spawn(4)
        scenes = [load_scene(name, data_cfg) for name in training_scenes(env_cfg)]
        self.env = CrowdNavVectorEnv(
            num_envs,
            scenes,
            env_cfg,
            features_cfg,
            end_on_collision=env_cfg.end_on_collision,
            social_force_share=env_cfg.social_force_share,
        )
        self.obs, _ = self.env.reset(seed=int(env_seq.generate_state(1)[0]))
        with torch.random.fork_rng():  # a placeholder until the learner's weights arrive
            self.policy = TanhGaussianPolicy.from_config(self.env.core.layout, sac_cfg, ACTION_DIM)
        self.policy.requires_grad_(False)
        self.policy_version = -1
        """-1 until the first weights arrive (the worker then acts uniformly at random)."""
        self.action_rng = np.random.default_rng(action_seq)
        self.rollout_rng = np.random.default_rng(rollout_seq)
        self.noise = torch.Generator().manual_seed(int(noise_seq.generate_state(1)[0]))
        self.worker_index = worker_index
        incarnation = int.from_bytes(os.urandom(3), "little") % (1 << _INCARNATION_BITS)
        self.id_base = (worker_index << (_INCARNATION_BITS + _COUNTER_BITS)) | (incarnation << _COUNTER_BITS)
        self.episode_ids = self.id_base + np.arange(num_envs, dtype=np.int64)
        self.next_episode = num_envs
        self.episode_return = np.zeros(num_envs)
        self.num_steps = 0

    def set_weights(self, weights: Weights) -> None:
        """Adopt the given policy weights unless they are the ones in use (after a rebuild versions go back)."""
        if weights.version != self.policy_version:
            load_numpy_state_dict(self.policy, weights.arrays)
            self.policy_version = weights.version

    def act(self, obs: np.ndarray, random: bool) -> tuple[np.ndarray, np.ndarray]:
        """Actions and their log-density under the policy that chose them (uniform: -A log 2)."""
        if random or self.policy_version < 0:
            uniform = self.action_rng.uniform(-1.0, 1.0, size=(len(obs), ACTION_DIM)).astype(np.float32)
            return uniform, np.full(len(obs), UNIFORM_LOG_DENSITY, np.float32)
        with torch.no_grad():
            action, log_prob = self.policy.sample(torch.as_tensor(obs), self.noise)
        return action.numpy(), log_prob.numpy()

    def collect(self, num_steps: int, random: bool = False, weights: Weights | None = None) -> Chunk:
        """Take `num_steps` steps of every env; uniform-random actions if `random` (warm-up).

        `weights`, if given, are adopted first (one call instead of two for a remote worker).
        Returns num_steps * num_envs transitions in time order, with next_obs the true last
        observation of an episode that ended (not the first of the next).
        """
        if weights is not None:
            self.set_weights(weights)
        parts: list[TransitionBatch] = []
        finished: list[EpisodeStats] = []
        num_envs = self.env.num_envs
        for _ in range(num_steps):
            action, log_prob = self.act(self.obs, random)
            assert self.env.state is not None
            step_index = self.env.state.step.copy()
            next_obs, reward, terminated, truncated, info = self.env.step(action)
            done = terminated | truncated
            collided = info["collided"]
            stored_next = np.where(done[:, None], info["final_obs"], next_obs) if done.any() else next_obs
            parts.append(
                TransitionBatch(
                    obs=self.obs,
                    action=action,
                    reward=reward.astype(np.float32),
                    next_obs=stored_next,
                    terminated=terminated,
                    truncated=truncated,
                    step=step_index,
                    episode_id=self.episode_ids.copy(),
                    policy_version=np.full(num_envs, self.policy_version, dtype=np.int64),
                    behaviour_log_prob=log_prob,
                    collided=collided,
                )
            )
            self.episode_return += reward
            if done.any():
                final = info["final_info"]
                for i in np.flatnonzero(done):
                    collisions = int(final["num_collisions"][i])
                    finished.append(
                        EpisodeStats(
                            success=bool(terminated[i]) and collisions == 0,
                            goal_reached=bool(terminated[i] and not collided[i]),
                            num_collisions=collisions,
                            episode_return=float(self.episode_return[i]),
                            length=int(final["step"][i]),
                        )
                    )
                count = int(done.sum())
                self.episode_ids[done] = self.id_base + self.next_episode + np.arange(count)
                self.next_episode += count
                self.episode_return[done] = 0.0
            self.obs = next_obs
        self.num_steps += num_steps * num_envs
        batch = TransitionBatch(*(np.concatenate(field) for field in zip(*parts, strict=True)))
        return Chunk(batch, finished)

    def state_dict(self) -> dict[str, Any]:
        """Env state, RNGs and episode bookkeeping, so a restored worker continues exactly (serial mode)."""
        assert self.env.state is not None
        return {
            "env_state": {name: torch.as_tensor(array) for name, array in state_arrays(self.env.state).items()},
            "env_rngs": [rng.bit_generator.state for rng in self.env.rngs],
            "obs": torch.as_tensor(self.obs),
            "action_rng": self.action_rng.bit_generator.state,
            "rollout_rng": self.rollout_rng.bit_generator.state,
            "noise": self.noise.get_state(),
            "episode_ids": torch.as_tensor(self.episode_ids),
            "id_base": self.id_base,
            "next_episode": self.next_episode,
            "episode_return": torch.as_tensor(self.episode_return),
            "num_steps": self.num_steps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.env.state = self.env.restore({name: value.numpy().copy() for name, value in state["env_state"].items()})
        for rng, saved in zip(self.env.rngs, state["env_rngs"], strict=True):
            rng.bit_generator.state = saved
        self.obs = state["obs"].numpy().copy()
        self.action_rng.bit_generator.state = state["action_rng"]
        self.rollout_rng.bit_generator.state = state["rollout_rng"]
        self.noise.set_state(state["noise"])
        self.episode_ids = state["episode_ids"].numpy().copy()
        self.id_base = int(state["id_base"])
        self.next_episode = int(state["next_episode"])
        self.episode_return = state["episode_return"].numpy().copy()
        self.num_steps = int(state["num_steps"])

    def rollout_episodes(self, num_episodes: int, weights: Weights | None = None) -> Rollouts:
        """Fresh episodes with the deterministic (mean) policy from pedestrians drawn at random, among the crowd
        of `env.crowd` (`env.social_force_share` shares out the env slots of `collect` only), in one of the
        training scenes drawn at random (`env.scenes`)."""
        if weights is not None:
            self.set_weights(weights)
        cores = self.env.scene_cores
        # One scene draws no scene, so a one-scene run's roll-outs are those of its rollout_rng as before.
        core = cores[int(self.rollout_rng.integers(len(cores)))] if len(cores) > 1 else cores[0]
        pedestrians = self.rollout_rng.integers(core.scene.num_pedestrians, size=num_episodes)
        return run_episodes(core, pedestrians, episode_actor(core, self.policy))
