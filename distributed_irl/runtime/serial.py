"""The paper's Algorithm 1 in one process, step for step (the reference for the Ray runtime).

Each iteration takes one step of the training env and one SAC update (i_RL = 1); ReplayIRL also
takes one reward update every i_IRL = 3 iterations, after `warmup_steps` of uniform-random
actions. det-MEDIRL's iteration is one reward update: `det_medirl_env_steps` env steps with their
SAC updates, then fresh deterministic roll-outs for the reward gradient, every env step counted.
No ray.
"""

from __future__ import annotations

import time
from collections import defaultdict, deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from distributed_irl.algos.reward_model import RewardModel
from distributed_irl.algos.sac import SAC
from distributed_irl.config import ExperimentConfig
from distributed_irl.data.demos import load_demos
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.crowd_nav_vec import CrowdNavVectorEnv
from distributed_irl.envs.dynamics import CrowdState
from distributed_irl.envs.rollouts import run_episodes
from distributed_irl.replay import EpisodeReplay
from distributed_irl.runtime.run_dir import (
    MetricsLogger,
    create_run_dir,
    latest_checkpoint,
    load_checkpoint,
    load_run_config,
    save_checkpoint,
)
from distributed_irl.types import TransitionBatch

ACTION_DIM = 2
_EPISODE_WINDOW = 100
"""Episode statistics in the logs average the last this many finished training episodes."""


def _seed_int(sequence: np.random.SeedSequence) -> int:
    return int(sequence.generate_state(1)[0])


class SerialTrainer:
    """Every component of a training run in one process: env, replay, SAC, reward model, logs."""

    def __init__(self, cfg: ExperimentConfig, run_dir: Path, progress: bool = True) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.progress = progress
        torch.set_num_threads(cfg.train.torch_threads)
        env_seq, action_seq, sample_seq, sac_seq, reward_seq, rollout_seq, noise_seq = np.random.SeedSequence(
            cfg.seed
        ).spawn(7)
        scene = load_scene(cfg.env.scene, cfg.data)
        self.env = CrowdNavVectorEnv(cfg.train.num_envs, scene, cfg.env, cfg.features)
        self.obs, _ = self.env.reset(seed=_seed_int(env_seq))
        obs_dim = self.env.core.num_features
        self.sac = SAC(obs_dim, ACTION_DIM, cfg.sac, seed=_seed_int(sac_seq))
        irl = cfg.train.algo != "sac_handcrafted"
        self.reward = RewardModel(obs_dim, ACTION_DIM, cfg.irl, seed=_seed_int(reward_seq)) if irl else None
        self.demos = load_demos(cfg.env.scene, cfg.data, cfg.env, cfg.features) if irl else None
        self.replay = EpisodeReplay(cfg.replay.capacity, obs_dim, ACTION_DIM)
        self.action_rng = np.random.default_rng(action_seq)
        self.sample_rng = np.random.default_rng(sample_seq)
        self.rollout_rng = np.random.default_rng(rollout_seq)
        self.policy_noise = torch.Generator().manual_seed(_seed_int(noise_seq))
        num_envs = cfg.train.num_envs
        self.iteration = 0
        self.env_steps = 0
        self.episode_ids = np.arange(num_envs, dtype=np.int64)
        self.next_episode_id = num_envs
        self.episode_return = np.zeros(num_envs)
        self.sac_credit = 0.0
        self.reward_credit = 0.0
        self.elapsed_s = 0.0
        self.finished: deque[dict[str, float]] = deque(maxlen=_EPISODE_WINDOW)
        self.window: dict[str, list[float]] = defaultdict(list)

    # ------------------------------------------------------------------ one step of each component

    def env_step(self) -> None:
        """Act, step the env, store the transitions, then take the SAC updates they pay for."""
        num_envs = self.cfg.train.num_envs
        warm = self.env_steps < self.cfg.train.warmup_steps
        if warm:
            action = self.action_rng.uniform(-1.0, 1.0, size=(num_envs, ACTION_DIM)).astype(np.float32)
        else:
            action = self.sac.act(self.obs, deterministic=False, generator=self.policy_noise)
        assert self.env.state is not None
        step_index = self.env.state.step.copy()
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        done = terminated | truncated
        stored_next = np.where(done[:, None], info["final_obs"], next_obs) if done.any() else next_obs
        self.replay.add(
            TransitionBatch(
                obs=self.obs,
                action=action,
                reward=reward.astype(np.float32),
                next_obs=stored_next,
                terminated=terminated,
                truncated=truncated,
                step=step_index,
                episode_id=self.episode_ids.copy(),
                policy_version=np.full(num_envs, self.sac.num_updates, dtype=np.int64),
            )
        )
        self.env_steps += num_envs
        self.episode_return += reward
        if done.any():
            final = info["final_info"]
            for i in np.flatnonzero(done):
                self.finished.append(
                    {
                        "success": float(terminated[i] and final["num_collisions"][i] == 0),
                        "goal_reached": float(terminated[i]),
                        "collided": float(final["num_collisions"][i] > 0),
                        "episode_return": float(self.episode_return[i]),
                        "episode_length": float(final["step"][i]),
                    }
                )
            self.episode_return[done] = 0.0
            self.episode_ids[done] = self.next_episode_id + np.arange(done.sum())
            self.next_episode_id += int(done.sum())
        self.obs = next_obs
        if not warm:
            self.sac_credit += num_envs / self.cfg.train.sac_every
            while self.sac_credit >= 1.0:
                self.sac_credit -= 1.0
                self.sac_update()

    def sac_update(self) -> None:
        batch = self.replay.sample(self.cfg.sac.batch_size, self.sample_rng)
        if self.reward is not None:  # relabel with the current reward: r_t = R_theta(s_{t+1})
            batch = batch._replace(reward=self.reward.relabel(batch.next_obs))
        self._record(self.sac.update(batch))

    def replay_irl_update(self) -> None:
        assert self.reward is not None and self.demos is not None
        irl = self.cfg.irl
        expert = self.demos.sample_episodes(irl.num_expert_episodes, self.sample_rng)
        agent = self.replay.sample_episodes(irl.num_agent_episodes, self.sample_rng)
        self._record(self.reward.update_replay_irl(expert, agent, self.sac.policy))

    def det_medirl_update(self) -> None:
        assert self.reward is not None and self.demos is not None
        irl = self.cfg.irl
        core = self.env.core
        pedestrians = self.rollout_rng.integers(core.scene.num_pedestrians, size=irl.num_agent_episodes)
        rollouts = run_episodes(core, pedestrians, lambda obs: self.sac.act(obs, deterministic=True))
        self.env_steps += rollouts.num_env_steps
        expert = self.demos.sample_episodes(irl.num_expert_episodes, self.sample_rng)
        metrics = self.reward.update_det_medirl(expert, rollouts.episodes)
        metrics["rollout_success_rate"] = float(rollouts.success.mean())
        self._record(metrics)

    def iterate(self) -> None:
        """One iteration of the configured algorithm."""
        train = self.cfg.train
        if train.algo == "det_medirl":
            for _ in range(max(1, train.det_medirl_env_steps // train.num_envs)):
                self.env_step()
            self.det_medirl_update()
        else:
            self.env_step()
            if train.algo == "replay_irl" and self.env_steps > train.warmup_steps:
                self.reward_credit += train.num_envs / train.reward_every
                while self.reward_credit >= 1.0 and self.replay.num_complete_episodes > 0:
                    self.reward_credit -= 1.0
                    self.replay_irl_update()
        self.iteration += 1

    # ------------------------------------------------------------------ logging and checkpoints

    def _record(self, metrics: dict[str, float]) -> None:
        for key, value in metrics.items():
            self.window[key].append(value)

    def summary(self, iterations_per_s: float) -> dict[str, Any]:
        """The metrics line of the current iteration (window means since the last line)."""
        reward_updates = self.reward.num_updates if self.reward is not None else 0
        line: dict[str, Any] = {
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "sac_updates": self.sac.num_updates,
            "reward_updates": reward_updates,
            "episodes": self.next_episode_id - self.cfg.train.num_envs,
            "env_steps_per_reward_update": self.env_steps / reward_updates if reward_updates else None,
            "iterations_per_s": iterations_per_s,
            "wall_time_s": round(self.elapsed_s, 3),
        }
        line.update({key: float(np.mean(values)) for key, values in self.window.items()})
        if self.finished:
            for key in self.finished[0]:
                line[key if key.startswith("episode") else f"{key}_rate"] = float(
                    np.mean([e[key] for e in self.finished])
                )
        self.window.clear()
        return line

    def state_dict(self) -> dict[str, Any]:
        assert self.env.state is not None
        return {
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "next_episode_id": self.next_episode_id,
            "episode_ids": torch.as_tensor(self.episode_ids),
            "episode_return": torch.as_tensor(self.episode_return),
            "sac_credit": self.sac_credit,
            "reward_credit": self.reward_credit,
            "elapsed_s": self.elapsed_s,
            "finished": list(self.finished),
            "sac": self.sac.state_dict(),
            "reward": self.reward.state_dict() if self.reward is not None else None,
            "rng": {
                "action": self.action_rng.bit_generator.state,
                "sample": self.sample_rng.bit_generator.state,
                "rollout": self.rollout_rng.bit_generator.state,
                "env": [rng.bit_generator.state for rng in self.env._rngs],
                "policy_noise": self.policy_noise.get_state(),
            },
            "env_state": {
                name: torch.as_tensor(getattr(self.env.state, name)) for name in CrowdState.__dataclass_fields__
            },
            "obs": torch.as_tensor(self.obs),
        }

    def load_state_dict(self, state: dict[str, Any], replay: EpisodeReplay | None) -> None:
        self.iteration = int(state["iteration"])
        self.env_steps = int(state["env_steps"])
        self.next_episode_id = int(state["next_episode_id"])
        self.episode_ids = state["episode_ids"].numpy().copy()
        self.episode_return = state["episode_return"].numpy().copy()
        self.sac_credit = float(state["sac_credit"])
        self.reward_credit = float(state["reward_credit"])
        self.elapsed_s = float(state["elapsed_s"])
        self.finished = deque(state["finished"], maxlen=_EPISODE_WINDOW)
        self.sac.load_state_dict(state["sac"])
        if self.reward is not None:
            self.reward.load_state_dict(state["reward"])
        rng = state["rng"]
        self.action_rng.bit_generator.state = rng["action"]
        self.sample_rng.bit_generator.state = rng["sample"]
        self.rollout_rng.bit_generator.state = rng["rollout"]
        for generator, saved in zip(self.env._rngs, rng["env"], strict=True):
            generator.bit_generator.state = saved
        self.policy_noise.set_state(rng["policy_noise"])
        self.env.state = CrowdState(**{name: value.numpy().copy() for name, value in state["env_state"].items()})
        self.obs = state["obs"].numpy().copy()
        if replay is not None:
            self.replay = replay

    def checkpoint(self) -> Path:
        return save_checkpoint(self.run_dir, self.iteration, self.state_dict(), self.replay)

    # ------------------------------------------------------------------ the loop

    def run(self, logger: MetricsLogger) -> dict[str, Any]:
        """Iterate to the budget, logging every `log_every` and checkpointing every `checkpoint_every`."""
        train = self.cfg.train
        line: dict[str, Any] = {}
        bar = tqdm(
            total=train.iterations,
            initial=self.iteration,
            desc=train.algo,
            unit="it",
            disable=not self.progress,
            dynamic_ncols=True,
        )
        last_time, last_iteration = time.perf_counter(), self.iteration
        while self.iteration < train.iterations:
            self.iterate()
            bar.update()
            now = time.perf_counter()
            self.elapsed_s += now - last_time
            if self.iteration % train.log_every == 0 or self.iteration == train.iterations:
                rate = (self.iteration - last_iteration) / max(self.elapsed_s - line.get("wall_time_s", 0.0), 1e-9)
                line = self.summary(round(rate, 2))
                logger.log(line)
                last_iteration = self.iteration
                bar.set_postfix(
                    {k: f"{line[k]:.3g}" for k in ("success_rate", "feature_rmse") if line.get(k) is not None}
                )
            if self.iteration % train.checkpoint_every == 0 or self.iteration == train.iterations:
                self.checkpoint()
            last_time = time.perf_counter()
        bar.close()
        return line


def train_serial(
    cfg: ExperimentConfig, resume: Path | None = None, progress: bool = True
) -> tuple[Path, dict[str, Any]]:
    """Train in one process; with `resume`, continue that run directory to its budget.

    Returns the run directory and the last metrics line.
    """
    if resume is not None:
        cfg = load_run_config(resume)
        run_dir = Path(resume)
    else:
        run_dir = create_run_dir(cfg)
    trainer = SerialTrainer(cfg, run_dir, progress=progress)
    checkpoint = latest_checkpoint(run_dir) if resume is not None else None
    if checkpoint is not None:
        state, replay = load_checkpoint(checkpoint)
        trainer.load_state_dict(state, replay)
    logger = MetricsLogger(run_dir, resume_iteration=trainer.iteration if resume is not None else None)
    try:
        last = trainer.run(logger)
    finally:
        logger.close()
    return run_dir, last
