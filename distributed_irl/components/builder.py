"""`Builder`: every component of a run, made from its config the same way in serial and Ray runs.

As acme's builders: the objective (`train.algo`) and its schedule, the seed of each component, and
the learners, the replay and the rollout workers. Serial mode calls these in one process; the Ray
runtime calls each inside the actor that holds the component.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from distributed_irl.components.learners import RewardLearner, SACLearner
from distributed_irl.components.rollout import ACTION_DIM
from distributed_irl.config import ExperimentConfig, training_scenes
from distributed_irl.envs.demos import training_demos, training_expert_steps
from distributed_irl.features.neighbours import observation_layout
from distributed_irl.objectives import make_objective


class RunSeeds(NamedTuple):
    """The seed sequences of a run's components, derived from `cfg.seed` the same way in every mode."""

    workers: np.random.SeedSequence
    """Spawn one child per rollout worker, in worker order."""
    replay: np.random.SeedSequence
    sac: np.random.SeedSequence
    reward: np.random.SeedSequence


class Builder:
    """The objective, schedule and components of one run."""

    def __init__(self, cfg: ExperimentConfig) -> None:
        self.cfg = cfg
        self.objective = make_objective(cfg)
        self.schedule = self.objective.schedule()
        self.layout = observation_layout(cfg.env, cfg.features)
        """The observation's columns: the policy and critics read it whole, the reward nets its risk features."""
        self.worker_seeds = self.seeds().workers
        """`worker_kwargs` spawns `num_workers` children from it per call, in worker order: worker i of n gets
        child i * (n + 1), in every runtime."""

    def seeds(self) -> RunSeeds:
        return RunSeeds(*np.random.SeedSequence(self.cfg.seed).spawn(4))

    @property
    def clones_demos(self) -> bool:
        """Whether the SAC learner's policy learns from the demonstrations' actions: an objective whose
        `policy_data` is demos (`bc`), or a warm start (`sac.init_from_bc`)."""
        return self.schedule.policy_data == "demos" or self.cfg.sac.init_from_bc > 0

    def sac_learner(self) -> SACLearner:
        """The SAC learner, its policy warm-started by `sac.init_from_bc` BC updates."""
        cfg = self.cfg
        objective = self.objective
        scenes = training_scenes(cfg.env)
        expert = training_expert_steps(scenes, cfg.data, cfg.env, cfg.features) if self.clones_demos else None
        learner = SACLearner(
            self.layout,
            cfg.sac,
            cfg.irl,
            self.seeds().sac,
            objective.relabelling(),
            expert,
            cfg.bc,
            objective.reward_net,
        )
        learner.warm_start(cfg.sac.init_from_bc)
        return learner

    def reward_learner(self) -> RewardLearner | None:
        """The reward learner, or None for an objective that learns no reward."""
        if not self.objective.learns_reward:
            return None
        cfg = self.cfg
        demos = training_demos(training_scenes(cfg.env), cfg.data, cfg.env, cfg.features)
        return RewardLearner(self.layout, cfg.sac, cfg.irl, demos, self.seeds().reward, self.objective)

    def replay_kwargs(self, error_buffer: float = 0.0) -> dict[str, Any]:
        """`ReplayBuffer` arguments with the schedule's rate limits (`error_buffer` 0: serial lockstep)."""
        return {
            "capacity": self.cfg.replay.capacity,
            "obs_dim": self.layout.dim,
            "action_dim": ACTION_DIM,
            "limits": self.schedule.rate_limits(error_buffer),
            "seed": self.seeds().replay,
            "budget": self.schedule.env_step_budget,
        }

    def worker_kwargs(self, index: int, num_workers: int) -> dict[str, Any]:
        """`RolloutWorker` arguments of worker `index` of `num_workers` (call in worker order)."""
        cfg = self.cfg
        return {
            "env_cfg": cfg.env,
            "features_cfg": cfg.features,
            "data_cfg": cfg.data,
            "sac_cfg": cfg.sac,
            "num_envs": cfg.train.num_envs,
            "worker_index": index,
            "seed": self.worker_seeds.spawn(num_workers)[index],
        }
