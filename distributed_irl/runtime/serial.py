"""The paper's Algorithm 1 in one process, step for step: the reference for the Ray runtime.

The same shells as the Ray runtime (`actors/`), called in lockstep: each iteration takes one env
step and one SAC update (i_RL = 1); ReplayIRL also takes one reward update every i_IRL = 3
iterations, after `warmup_steps` of uniform-random actions. The schedule is the replay's rate
limits with no slack. det-MEDIRL's iteration is one reward update: `det_medirl_env_steps` env
steps with their SAC updates, then fresh deterministic roll-outs for the reward gradient, every
env step counted. No ray.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from distributed_irl.actors.learners import RewardLearner, SACLearner
from distributed_irl.actors.replay import ReplayBuffer
from distributed_irl.actors.rollout import ACTION_DIM, RolloutWorker
from distributed_irl.config import ExperimentConfig
from distributed_irl.data.demos import load_demos
from distributed_irl.runtime.loop import MetricsWindow, env_step_budget, make_rate_limits
from distributed_irl.runtime.run_dir import (
    MetricsLogger,
    create_run_dir,
    latest_checkpoint,
    load_checkpoint,
    load_run_config,
    save_checkpoint,
)


def make_components(
    cfg: ExperimentConfig, error_buffer: float = 0.0
) -> tuple[np.random.SeedSequence, int, SACLearner, RewardLearner | None, ReplayBuffer]:
    """The learners and the replay of a run, seeded from `cfg.seed` the same way in every mode.

    Returns the rollout workers' seed sequence (spawn one child per worker), the observation size,
    the SAC learner, the reward learner (None for the hand-crafted baseline) and the replay.
    """
    worker_seq, replay_seq, sac_seq, reward_seq = np.random.SeedSequence(cfg.seed).spawn(4)
    demos = load_demos(cfg.env.scene, cfg.data, cfg.env, cfg.features) if cfg.train.algo != "sac_handcrafted" else None
    from distributed_irl.features.risk import feature_dim

    obs_dim = feature_dim(cfg.features)
    sac = SACLearner(obs_dim, cfg.sac, cfg.irl if demos is not None else None, sac_seq)
    reward = RewardLearner(obs_dim, cfg.sac, cfg.irl, demos, reward_seq) if demos is not None else None
    if reward is not None:  # the learners start from each other's initial weights
        sac.set_reward_weights(reward.weights())
        reward.set_policy_weights(sac.weights())
    limits = make_rate_limits(cfg.train, error_buffer)
    replay = ReplayBuffer(cfg.replay.capacity, obs_dim, ACTION_DIM, limits, replay_seq, budget=env_step_budget(cfg.train))
    return worker_seq, obs_dim, sac, reward, replay


class SerialTrainer:
    """Every component of a training run in one process: worker, replay, learners, logs."""

    def __init__(self, cfg: ExperimentConfig, run_dir: Path, progress: bool = True) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.progress = progress
        torch.set_num_threads(cfg.train.torch_threads)
        worker_seq, _, self.sac, self.reward, self.replay = make_components(cfg)
        (first_worker,) = worker_seq.spawn(1)
        self.worker = RolloutWorker(cfg.env, cfg.features, cfg.data, cfg.sac, cfg.train.num_envs, 0, first_worker)
        self.iteration = 0
        self.env_steps = 0
        """Every env step taken, det-MEDIRL's roll-outs included."""
        self.elapsed_s = 0.0
        self.window = MetricsWindow()

    # ------------------------------------------------------------------ one step of each component

    def env_step(self) -> None:
        """Act, step the env, store the transitions, then take the SAC updates they pay for."""
        if self.sac.num_updates > self.worker.policy_version:
            self.worker.set_weights(self.sac.weights())
        chunk = self.worker.collect(1, random=self.replay.num_inserted < self.cfg.train.warmup_steps)
        self.env_steps += len(chunk.transitions.reward)
        self.replay.add(chunk.transitions)
        self.window.add_episodes(chunk.episodes)
        while (batch := self.replay.sample(self.cfg.sac.batch_size, "sac")) is not None:
            self.window.record(self.sac.update(batch))

    def replay_irl_updates(self) -> None:
        assert self.reward is not None
        while (agent := self.replay.sample_episodes(self.cfg.irl.num_agent_episodes, "reward")) is not None:
            self.reward.set_policy_weights(self.sac.weights())
            self.window.record(self.reward.update(agent))
            self.sac.set_reward_weights(self.reward.weights())

    def det_medirl_update(self) -> None:
        assert self.reward is not None
        self.worker.set_weights(self.sac.weights())
        rollouts = self.worker.rollout_episodes(self.cfg.irl.num_agent_episodes)
        self.env_steps += rollouts.num_env_steps
        metrics = self.reward.update_det_medirl(rollouts.episodes)
        metrics["rollout_success_rate"] = float(rollouts.success.mean())
        self.window.record(metrics)
        self.sac.set_reward_weights(self.reward.weights())

    def iterate(self) -> None:
        """One iteration of the configured algorithm."""
        train = self.cfg.train
        if train.algo == "det_medirl":
            while not self.replay.take_turn("reward"):
                self.env_step()
            self.det_medirl_update()
        else:
            self.env_step()
            if train.algo == "replay_irl":
                self.replay_irl_updates()
        self.iteration += 1

    # ------------------------------------------------------------------ logging and checkpoints

    def counters(self, iterations_per_s: float) -> dict[str, Any]:
        return {
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "sac_updates": self.sac.num_updates,
            "reward_updates": self.reward.num_updates if self.reward is not None else 0,
            "iterations_per_s": iterations_per_s,
            "wall_time_s": round(self.elapsed_s, 3),
        }

    def summary(self, iterations_per_s: float) -> dict[str, Any]:
        """The metrics line of the current iteration (window means since the last line)."""
        return self.window.line(self.counters(iterations_per_s))

    def state_dict(self) -> dict[str, Any]:
        return {
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "elapsed_s": self.elapsed_s,
            "episodes": self.window.state_dict(),
            "sac": self.sac.state_dict(),
            "reward": self.reward.state_dict() if self.reward is not None else None,
            "replay": self.replay.state_dict(),
            "workers": [self.worker.state_dict()],
        }

    def load_state_dict(self, state: dict[str, Any], replay_path: Path | None) -> None:
        self.iteration = int(state["iteration"])
        self.env_steps = int(state["env_steps"])
        self.elapsed_s = float(state["elapsed_s"])
        self.window.load_state_dict(state["episodes"])
        self.sac.load_state_dict(state["sac"])
        if self.reward is not None:
            self.reward.load_state_dict(state["reward"])
            self.reward.set_policy_weights(self.sac.weights())
        self.replay.restore(replay_path, state["replay"])
        self.worker.load_state_dict(state["workers"][0])
        self.worker.set_weights(self.sac.weights())

    def checkpoint(self) -> Path:
        return save_checkpoint(self.run_dir, self.iteration, self.state_dict(), self.replay.save)

    # ------------------------------------------------------------------ the loop

    def run(self, logger: MetricsLogger) -> dict[str, Any]:
        """Iterate to the budget, logging every `log_every` and checkpointing every `checkpoint_every`."""
        train = self.cfg.train
        line: dict[str, Any] = {}
        bar = tqdm(
            total=train.iterations, initial=self.iteration, desc=train.algo, unit="it", disable=not self.progress, mininterval=1.0
        )
        last_time, last_iteration, last_elapsed = time.perf_counter(), self.iteration, self.elapsed_s
        while self.iteration < train.iterations:
            self.iterate()
            bar.update()
            now = time.perf_counter()
            self.elapsed_s += now - last_time
            last_time = now
            if self.iteration % train.log_every == 0 or self.iteration == train.iterations:
                rate = (self.iteration - last_iteration) / max(self.elapsed_s - last_elapsed, 1e-9)
                line = self.summary(round(rate, 2))
                logger.log(line)
                last_iteration, last_elapsed = self.iteration, self.elapsed_s
                bar.set_postfix({k: f"{line[k]:.3g}" for k in ("success_rate", "feature_rmse") if line.get(k) is not None})
            if self.iteration % train.checkpoint_every == 0 or self.iteration == train.iterations:
                self.checkpoint()
                last_time = time.perf_counter()  # checkpoint time is not training time
        bar.close()
        return line


def train_serial(cfg: ExperimentConfig, resume: Path | None = None, progress: bool = True) -> tuple[Path, dict[str, Any]]:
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
        state, replay_path = load_checkpoint(checkpoint)
        trainer.load_state_dict(state, replay_path)
    logger = MetricsLogger(run_dir, resume_iteration=trainer.iteration if resume is not None else None)
    try:
        last = trainer.run(logger)
    finally:
        logger.close()
    return run_dir, last
