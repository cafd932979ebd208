"""The paper's Algorithm 1 in one process, step for step: the reference for the Ray runtime.

The same components as the Ray runtime (`components/`), called in lockstep: each iteration takes one env
step and one SAC update (i_RL = 1); ReplayIRL also takes one reward update every i_IRL = 3
iterations, after `warmup_steps` of uniform-random actions. The schedule is the replay's rate
limits with no slack. det-MEDIRL's iteration is one reward update: `det_medirl_env_steps` env
steps with their SAC updates, then fresh deterministic roll-outs for the reward gradient, every
env step counted. No ray.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import torch

from distributed_irl.algos.device import check_devices
from distributed_irl.components.builder import Builder
from distributed_irl.components.rollout import RolloutWorker
from distributed_irl.config import ExperimentConfig, training_scenes
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.demos import load_demos
from distributed_irl.objectives import make_objective
from distributed_irl.replay import ReplayBuffer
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
from distributed_irl.runtime.progress import RATE_NAMES, Counters, MetricsWindow, Progress, checkpoint_state
from distributed_irl.types import Weights


class SerialTrainer:
    """Every component of a training run in one process: worker, replay, learners, logs."""

    def __init__(self, cfg: ExperimentConfig, run_dir: Path, progress: bool = True) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.progress = progress
        torch.set_num_threads(cfg.train.torch_threads)
        build = Builder(cfg)
        self.schedule = build.schedule
        self.sac = build.sac_learner()
        self.reward = build.reward_learner()
        if self.reward is not None:  # the learners start from each other's initial weights
            self.sac.set_reward_weights(self.reward.weights())
            self.reward.set_policy_weights(self.sac.weights())
        self.replay = ReplayBuffer(**build.replay_kwargs())
        self.worker = RolloutWorker(**build.worker_kwargs(0, 1))
        self.counters = Counters()
        self.window = MetricsWindow()

    @property
    def iteration(self) -> int:
        return self.counters.iteration(self.schedule)

    # ------------------------------------------------------------------ one step of each component

    def env_step(self) -> None:
        """Act, step the env, store the transitions, then take the SAC updates they pay for."""
        if self.sac.num_updates > self.worker.policy_version:
            self.worker.set_weights(self.sac.weights())
        chunk = self.worker.collect(1, random=self.replay.num_inserted < self.cfg.train.warmup_steps)
        self.replay.add(chunk.transitions)
        self.counters.inserted = self.replay.num_inserted
        self.window.add_episodes(chunk.episodes)
        while (batch := self.replay.sample(self.cfg.sac.batch_size, "sac")) is not None:
            self.window.record(self.sac.update(batch))
        self.counters.sac_updates = self.sac.num_updates

    def replay_reward_updates(self) -> None:
        """The reward updates the env steps paid for, each on episodes sampled from the replay."""
        assert self.reward is not None
        while (agent := self.replay.sample_episodes(self.cfg.irl.num_agent_episodes, "reward")) is not None:
            self.reward.set_policy_weights(self.sac.weights())
            self.window.record(self.reward.update(agent))
            self.sac.set_reward_weights(self.reward.weights())
        self.counters.reward_updates = self.reward.num_updates

    def rollout_reward_update(self) -> None:
        """One reward update on fresh deterministic roll-outs of the current policy (every env step counted)."""
        assert self.reward is not None
        self.worker.set_weights(self.sac.weights())
        rollouts = self.worker.rollout_episodes(self.cfg.irl.num_agent_episodes)
        self.counters.rollout_steps += rollouts.num_env_steps
        metrics = self.reward.update(rollouts.episodes)
        metrics["rollout_success_rate"] = float(rollouts.success.mean())
        self.window.record(metrics)
        self.sac.set_reward_weights(self.reward.weights())
        self.counters.reward_updates = self.reward.num_updates

    def iterate(self) -> None:
        """One iteration: an env step of every env with its updates; for an objective that learns from fresh
        roll-outs, the env steps of one reward block and that reward update; for one whose policy learns from
        the demonstrations, one behaviour-cloning update and no env step."""
        if self.schedule.policy_data == "demos":
            self.window.record(self.sac.clone_update())
            self.counters.sac_updates = self.sac.num_updates
            return
        if self.schedule.reward_data == "rollouts":
            while not self.replay.take_turn("reward"):
                self.env_step()
            self.rollout_reward_update()
            return
        self.env_step()
        if self.schedule.reward_data == "replay":
            self.replay_reward_updates()

    # ------------------------------------------------------------------ logging and checkpoints

    def summary(self, rates: dict[str, float] | None = None) -> dict[str, Any]:
        """The metrics line of the current iteration (serial: no weight lag, no restarts)."""
        rates = rates or dict.fromkeys(RATE_NAMES, 0.0)
        return self.window.line(self.counters.line(self.schedule, rates, weight_lag=0.0, restarts=0))

    def state_dict(self) -> dict[str, Any]:
        reward = self.reward.state_dict() if self.reward is not None else None
        return checkpoint_state(
            self.counters,
            self.schedule,
            self.window,
            self.sac.state_dict(),
            reward,
            self.replay.state_dict(),
            [self.worker.state_dict()],
        )

    def load_state_dict(self, state: dict[str, Any], replay_path: Path | None) -> None:
        self.replay.restore(replay_path, state["replay"])
        self.counters = Counters.from_state(state, self.replay.num_inserted)
        self.window.load_state_dict(state["episodes"])
        self.sac.load_state_dict(state["sac"])
        if self.reward is not None:
            self.reward.load_state_dict(state["reward"])
            self.reward.set_policy_weights(self.sac.weights())
        if state["workers"]:
            self.worker.load_state_dict(state["workers"][0])
        self.worker.set_weights(self.sac.weights())

    def checkpoint(self) -> Path:
        return save_checkpoint(self.run_dir, self.iteration, self.state_dict(), self.replay.save)

    # ------------------------------------------------------------------ the loop

    def run(self, logger: MetricsLogger) -> dict[str, Any]:
        """Iterate to the budget, logging every `log_every` and checkpointing every `checkpoint_every`."""
        train = self.cfg.train
        line: dict[str, Any] = {}
        progress = Progress(train, train.algo, self.counters, self.schedule, self.progress)
        last_time = time.perf_counter()
        while self.iteration < train.iterations:
            self.iterate()
            progress.advance(self.iteration)
            now = time.perf_counter()
            self.counters.elapsed_s += now - last_time
            last_time = now
            done = self.iteration >= train.iterations
            if progress.log_due(self.iteration, done):
                line = self.summary(progress.rates(self.counters))
                logger.log(line)
                progress.logged(line)
            if progress.checkpoint_due(self.iteration, done):
                self.checkpoint()
                progress.checkpointed(self.iteration)
                last_time = time.perf_counter()  # checkpoint time is not training time
        progress.close()
        return line


def prepare_inputs(cfg: ExperimentConfig) -> None:
    """Read (and on first use cache) the scene and, for the IRL methods and behaviour cloning (the `bc`
    objective, `sac.init_from_bc`), the expert demonstrations.

    Called before a run directory is made, so bad data fails with nothing written; afterwards every
    actor only reads the caches.
    """
    build = Builder(cfg)
    for scene in training_scenes(cfg.env):
        load_scene(scene, cfg.data)
        if build.objective.learns_reward or build.clones_demos:
            load_demos(scene, cfg.data, cfg.env, cfg.features)


class Restored(NamedTuple):
    """The checkpoint a resumed run continues from, already read."""

    folder: Path
    state: dict[str, Any]
    replay_path: Path | None
    """The replay snapshot's path (None if the checkpoint has none)."""


RESUME_KEYS = ("sac.device", "irl.device")
"""What a resumed run may change (`--resume RUN sac.device=cpu`): where its learners compute, not what."""


def resumed_config(run_dir: str | Path, cfg: ExperimentConfig | None = None) -> ExperimentConfig:
    """The config a resumed run continues with: its own config.yaml, with `cfg`'s learner devices (`RESUME_KEYS`)
    where `cfg` is given, so that a GPU run resumes on a CPU-only host (`--resume RUN sac.device=cpu`)."""
    own = load_run_config(run_dir)
    if cfg is None:
        return own
    sac = dataclasses.replace(own.sac, device=cfg.sac.device)
    return dataclasses.replace(own, sac=sac, irl=dataclasses.replace(own.irl, device=cfg.irl.device))


def start_run(
    cfg: ExperimentConfig | None, resume: Path | None, mode: str | None = None
) -> tuple[ExperimentConfig, Path, Restored | None]:
    """Check and read everything a training needs before anything starts, then make (or reuse) its run
    directory: the config (a resumed run's own, on `cfg`'s devices where given), the learners' devices where they
    run on this machine (`mode` serial or local; a cluster's are checked against its GPUs once joined), the
    checkpoint (a resume never starts over, and a damaged file fails here), the runs_dir, the scene and
    demonstrations (whose caches the actors then only read)."""
    restored = None
    if resume is not None:
        cfg = resumed_config(resume, cfg)
    assert cfg is not None, "a new run needs its config"
    if mode in ("serial", "local"):
        check_devices(cfg)
    if resume is not None:
        folder = resume_checkpoint(resume)
        restored = Restored(folder, *load_checkpoint(folder)) if folder is not None else None
        if restored is not None:
            where = str(restored.folder / "state.pt")
            check_checkpoint_fits(cfg, restored.state, where, make_objective(cfg).reward_net)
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
    """Train in one process; with `resume`, continue that run directory to its budget (on `cfg`'s learner devices
    where given, `resumed_config`).

    `on_log`, if given, gets every metrics line with the policy weights of that moment.
    Returns the run directory and the last metrics line.
    """
    cfg, run_dir, restored = start_run(cfg, resume, mode="serial")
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
