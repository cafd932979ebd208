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
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from tqdm import tqdm

from distributed_irl.actors.learners import RewardLearner, SACLearner
from distributed_irl.actors.replay import ReplayBuffer
from distributed_irl.actors.rollout import ACTION_DIM, RolloutWorker
from distributed_irl.config import ExperimentConfig
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.demos import load_demos
from distributed_irl.features.risk import feature_dim
from distributed_irl.runs import (
    MetricsLogger,
    check_checkpoint_fits,
    create_run_dir,
    load_checkpoint,
    load_run_config,
    read_metrics,
    resume_checkpoint,
    run_dir_path,
    save_checkpoint,
)
from distributed_irl.runtime.loop import MetricsWindow, env_step_budget, make_rate_limits
from distributed_irl.types import Weights

RATE_NAMES = ("iterations_per_s", "env_steps_per_s", "sac_updates_per_s", "reward_updates_per_s")
"""Per-component rates in every metrics line, serial and Ray alike."""


class RunSeeds(NamedTuple):
    """The seed sequences of a run's components, derived from `cfg.seed` the same way in every mode."""

    workers: np.random.SeedSequence
    """Spawn one child per rollout worker, in worker order."""
    replay: np.random.SeedSequence
    sac: np.random.SeedSequence
    reward: np.random.SeedSequence


def run_seeds(cfg: ExperimentConfig) -> RunSeeds:
    return RunSeeds(*np.random.SeedSequence(cfg.seed).spawn(4))


def make_sac_learner(cfg: ExperimentConfig, seeds: RunSeeds) -> SACLearner:
    irl = cfg.irl if cfg.train.algo != "sac_handcrafted" else None
    replay_irl = cfg.train.algo == "replay_irl"
    absorbing = replay_irl and cfg.irl.absorbing  # det-MEDIRL does not learn R(absorbing)
    sac_reward = cfg.irl.sac_reward if replay_irl else "r"
    return SACLearner(feature_dim(cfg.features), cfg.sac, irl, seeds.sac, absorbing=absorbing, sac_reward=sac_reward)


def make_reward_learner(cfg: ExperimentConfig, seeds: RunSeeds) -> RewardLearner | None:
    """The reward learner, or None for the hand-crafted baseline."""
    if cfg.train.algo == "sac_handcrafted":
        return None
    demos = load_demos(cfg.env.scene, cfg.data, cfg.env, cfg.features)
    return RewardLearner(feature_dim(cfg.features), cfg.sac, cfg.irl, demos, seeds.reward)


def replay_kwargs(cfg: ExperimentConfig, seeds: RunSeeds, error_buffer: float = 0.0) -> dict[str, Any]:
    """`ReplayBuffer` arguments with the schedule's rate limits (`error_buffer` 0: serial lockstep)."""
    return {
        "capacity": cfg.replay.capacity,
        "obs_dim": feature_dim(cfg.features),
        "action_dim": ACTION_DIM,
        "limits": make_rate_limits(cfg.train, error_buffer),
        "seed": seeds.replay,
        "budget": env_step_budget(cfg.train),
    }


def worker_kwargs(cfg: ExperimentConfig, seeds: RunSeeds, index: int, num_workers: int) -> dict[str, Any]:
    """`RolloutWorker` arguments of worker `index` of `num_workers`."""
    return {
        "env_cfg": cfg.env,
        "features_cfg": cfg.features,
        "data_cfg": cfg.data,
        "sac_cfg": cfg.sac,
        "num_envs": cfg.train.num_envs,
        "worker_index": index,
        "seed": seeds.workers.spawn(num_workers)[index],
    }


class SerialTrainer:
    """Every component of a training run in one process: worker, replay, learners, logs."""

    def __init__(self, cfg: ExperimentConfig, run_dir: Path, progress: bool = True) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.progress = progress
        torch.set_num_threads(cfg.train.torch_threads)
        seeds = run_seeds(cfg)
        self.sac = make_sac_learner(cfg, seeds)
        self.reward = make_reward_learner(cfg, seeds)
        if self.reward is not None:  # the learners start from each other's initial weights
            self.sac.set_reward_weights(self.reward.weights())
            self.reward.set_policy_weights(self.sac.weights())
        self.replay = ReplayBuffer(**replay_kwargs(cfg, seeds))
        self.worker = RolloutWorker(**worker_kwargs(cfg, seeds, 0, 1))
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

    def _progress(self) -> dict[str, float]:
        reward = self.reward.num_updates if self.reward is not None else 0
        progress = (self.iteration, self.env_steps, self.sac.num_updates, reward)
        return dict(zip(RATE_NAMES, map(float, progress), strict=True))

    def counters(self, rates: dict[str, float]) -> dict[str, Any]:
        """The counters of a metrics line, named as in the Ray runtime (serial: no weight lag, no restarts)."""
        return {
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "sac_updates": self.sac.num_updates,
            "reward_updates": self.reward.num_updates if self.reward is not None else 0,
            **rates,
            "wall_time_s": round(self.elapsed_s, 3),
            "weight_lag": 0.0,
            "worker_restarts": 0,
        }

    def summary(self, rates: dict[str, float] | None = None) -> dict[str, Any]:
        """The metrics line of the current iteration (window means since the last line)."""
        return self.window.line(self.counters(rates or dict.fromkeys(RATE_NAMES, 0.0)))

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
            total=train.iterations,
            initial=self.iteration,
            desc=train.algo,
            unit="it",
            disable=not self.progress,
            mininterval=1.0,
        )
        last_time = time.perf_counter()
        mark = {"elapsed": self.elapsed_s, **self._progress()}
        while self.iteration < train.iterations:
            self.iterate()
            bar.update()
            now = time.perf_counter()
            self.elapsed_s += now - last_time
            last_time = now
            if self.iteration % train.log_every == 0 or self.iteration == train.iterations:
                span = max(self.elapsed_s - mark["elapsed"], 1e-9)
                now_progress = self._progress()
                rates = {name: round((now_progress[name] - mark[name]) / span, 2) for name in RATE_NAMES}
                line = self.summary(rates)
                logger.log(line)
                mark = {"elapsed": self.elapsed_s, **now_progress}
                bar.set_postfix(
                    {k: f"{line[k]:.3g}" for k in ("success_rate", "feature_rmse") if line.get(k) is not None}
                )
            if self.iteration % train.checkpoint_every == 0 or self.iteration == train.iterations:
                self.checkpoint()
                last_time = time.perf_counter()  # checkpoint time is not training time
        bar.close()
        return line


def prepare_inputs(cfg: ExperimentConfig) -> None:
    """Read (and on first use cache) the scene and, for the IRL methods, the expert demonstrations.

    Called before a run directory is made, so bad data fails with nothing written; afterwards every
    actor only reads the caches.
    """
    load_scene(cfg.env.scene, cfg.data)
    if cfg.train.algo != "sac_handcrafted":
        load_demos(cfg.env.scene, cfg.data, cfg.env, cfg.features)


class Restored(NamedTuple):
    """The checkpoint a resumed run continues from, already read."""

    folder: Path
    state: dict[str, Any]
    replay_path: Path | None
    """The replay snapshot's path (None if the checkpoint has none)."""


def start_run(cfg: ExperimentConfig, resume: Path | None) -> tuple[ExperimentConfig, Path, Restored | None]:
    """Check and read everything a training needs before anything starts, then make (or reuse) its run
    directory: the config (a resumed run's own), the checkpoint (a resume never starts over, and a damaged
    file fails here), the runs_dir, the scene and demonstrations (whose caches the actors then only read)."""
    restored = None
    if resume is not None:
        cfg = load_run_config(resume)
        folder = resume_checkpoint(resume)
        restored = Restored(folder, *load_checkpoint(folder)) if folder is not None else None
        if restored is not None:
            check_checkpoint_fits(cfg, restored.state, str(restored.folder / "state.pt"))
        read_metrics(resume)  # a damaged line is named now, not after the actors start
    else:
        run_dir_path(cfg)
    prepare_inputs(cfg)
    return cfg, (Path(resume) if resume is not None else create_run_dir(cfg)), restored


def finished_line(cfg: ExperimentConfig, run_dir: Path, restored: Restored | None) -> dict[str, Any] | None:
    """The last metrics line of a resumed run whose checkpoint already holds its whole budget, else None:
    such a run has nothing left to train, so no trainer (nor Ray) is started for it."""
    if restored is None or int(restored.state["iteration"]) < cfg.train.iterations:
        return None
    return (read_metrics(run_dir) or [{}])[-1]


def train_serial(
    cfg: ExperimentConfig,
    resume: Path | None = None,
    progress: bool = True,
    on_log: Callable[[dict[str, Any], Weights], None] | None = None,
) -> tuple[Path, dict[str, Any]]:
    """Train in one process; with `resume`, continue that run directory to its budget.

    `on_log`, if given, gets every metrics line with the policy weights of that moment.
    Returns the run directory and the last metrics line.
    """
    cfg, run_dir, restored = start_run(cfg, resume)
    finished = finished_line(cfg, run_dir, restored)
    if finished is not None:
        return run_dir, finished
    trainer = SerialTrainer(cfg, run_dir, progress=progress)
    if restored is not None:
        trainer.load_state_dict(restored.state, restored.replay_path)
    logger = MetricsLogger(
        run_dir,
        resume_iteration=trainer.iteration if resume is not None else None,
        on_log=None if on_log is None else lambda line: on_log(line, trainer.sac.weights()),
    )
    try:
        last = trainer.run(logger)
    finally:
        logger.close()
    return run_dir, last
