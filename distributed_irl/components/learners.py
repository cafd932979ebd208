"""`SACLearner` and `RewardLearner`: the learners' state and one update each; no Ray."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn

from distributed_irl.algos.bc import BehaviourCloning
from distributed_irl.algos.reward_model import RewardModel, relabel_rewards, relabel_shaped_rewards
from distributed_irl.algos.sac import SAC
from distributed_irl.config import BCConfig, IRLConfig, SACConfig
from distributed_irl.envs.demos import ExpertDemos, ExpertSteps
from distributed_irl.features.neighbours import ObservationLayout
from distributed_irl.nets.mlp import load_numpy_state_dict, numpy_state_dict
from distributed_irl.nets.policy import TanhGaussianPolicy
from distributed_irl.nets.reward import RewardNet, ShapedRewardNet
from distributed_irl.objectives import Objective, Relabelling
from distributed_irl.types import EpisodeBatch, TransitionBatch, Weights

ACTION_DIM = 2


def _seed(sequence: np.random.SeedSequence) -> int:
    return int(sequence.generate_state(1)[0])


def reward_dim(obs: int | ObservationLayout) -> int:
    """The reward nets' input width: the risk features of a layout (an int: the observation's own width)."""
    return obs.risk_dim if isinstance(obs, ObservationLayout) else obs


class SACLearner:
    """SAC plus a copy of the latest reward net, to relabel each batch with R_theta(s_{t+1}) (or AIRL's
    f(s_t, s_{t+1})) as the objective's `relabelling` says; with `relabelling` None (the hand-crafted
    baseline) the env's stored rewards are used. SAC runs on `sac.device`; the copy of the reward net stays on
    the CPU, where the batches arrive and where a Ray learner relabels the next batch beside the update.

    Given the `expert` steps, it also clones them (`bc_cfg`): `warm_start` before SAC's first update, and
    `clone_update`, the `bc` objective's update. The batches are drawn with SAC's own noise generator, so
    its checkpointed state covers them.
    """

    def __init__(
        self,
        obs: int | ObservationLayout,
        sac_cfg: SACConfig,
        irl_cfg: IRLConfig,
        seed: np.random.SeedSequence,
        relabelling: Relabelling | None,
        expert: ExpertSteps | None = None,
        bc_cfg: BCConfig | None = None,
        build_reward_net: Callable[[int], nn.Module] | None = None,
    ) -> None:
        """`obs` is the observation's features or layout; `build_reward_net(features)` makes the reward net of the
        risk features as the reward learner's is made (the objective's `reward_net`; default
        `RewardNet.from_config`)."""
        self.sac = SAC(obs, ACTION_DIM, sac_cfg, seed=_seed(seed))
        obs_dim = reward_dim(obs)
        self.reward_net: nn.Module | None = None
        if relabelling is not None:
            with torch.random.fork_rng():  # a placeholder until the reward learner's weights arrive
                net = (
                    build_reward_net(obs_dim)
                    if build_reward_net is not None
                    else RewardNet.from_config(obs_dim, irl_cfg)
                )
                # Eval mode: it only evaluates, with the learner's power-iteration vectors under spectral
                # norm as they arrive, not iterating them further.
                self.reward_net = net.requires_grad_(False).eval()
        self.relabelling = relabelling
        self.reward_version = -1
        self.cloning: BehaviourCloning | None = None
        if expert is not None:
            bc_cfg = bc_cfg or BCConfig()
            self.cloning = BehaviourCloning(
                expert.obs, expert.action, bc_cfg.batch_size, bc_cfg.entropy_weight, self.sac.generator
            )

    @property
    def num_updates(self) -> int:
        return self.sac.num_updates

    def set_reward_weights(self, weights: Weights) -> None:
        if self.reward_net is not None and weights.version != self.reward_version:
            load_numpy_state_dict(self.reward_net, weights.arrays)
            self.reward_version = weights.version

    def relabel(self, batch: TransitionBatch) -> TransitionBatch:
        if self.relabelling is None or self.reward_net is None:  # the env's rewards (both None together)
            return batch
        terminated = batch.terminated if self.relabelling.absorbing else None
        sac_reward = self.relabelling.sac_reward
        if self.relabelling.shaped:
            assert isinstance(self.reward_net, ShapedRewardNet)
            rewards = relabel_shaped_rewards(
                self.reward_net, batch.obs, batch.next_obs, terminated, sac_reward, batch.collided
            )
        else:
            rewards = relabel_rewards(
                self.reward_net, batch.next_obs, terminated, self.sac.cfg.gamma, sac_reward, batch.collided
            )
        return batch._replace(reward=rewards)

    def update(self, batch: TransitionBatch) -> dict[str, float]:
        """Relabel with the current reward weights, then one SAC update."""
        return self.sac.update(self.relabel(batch))

    def _cloning(self) -> BehaviourCloning:
        if self.cloning is None:
            raise RuntimeError("this SAC learner was built without the expert steps behaviour cloning needs")
        return self.cloning

    def warm_start(self, num_updates: int) -> dict[str, float]:
        """`num_updates` BC updates of the policy (`sac.init_from_bc`) with an AdamW of their own at SAC's
        settings, dropped afterwards: only the policy's weights change, and no update is counted. The metrics of
        the last update."""
        if num_updates == 0:
            return {}
        cfg = self.sac.cfg
        optimizer = torch.optim.AdamW(self.sac.policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        return self._cloning().train(self.sac.policy, optimizer, num_updates)

    def clone_update(self) -> dict[str, float]:
        """One BC update of the policy with SAC's own policy optimiser (the `bc` objective), counted as an update
        of the policy (its version, and `policy_average` where kept)."""
        metrics = self._cloning().update(self.sac.policy, self.sac.policy_optimizer)
        self.sac.count_policy_update()
        return metrics

    def weights(self) -> Weights:
        """The policy's weights, versioned by the number of SAC updates."""
        return Weights(self.sac.num_updates, self.sac.policy_state())

    def state_dict(self) -> dict[str, Any]:
        """SAC's full state (policy, critics, optimisers, ...) plus the reward weights it relabels with."""
        reward = self.reward_net.state_dict() if self.reward_net is not None else None
        return {**self.sac.state_dict(), "reward_net": reward, "reward_version": self.reward_version}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        state = dict(state)
        self.reward_version = int(state.pop("reward_version"))
        reward = state.pop("reward_net")
        if self.reward_net is not None and reward is not None:
            self.reward_net.load_state_dict(reward)
        self.sac.load_state_dict(state)


class RewardLearner:
    """The reward model, the objective that updates it, the expert demonstrations and a copy of the latest
    policy (for log pi)."""

    def __init__(
        self,
        obs: int | ObservationLayout,
        sac_cfg: SACConfig,
        irl_cfg: IRLConfig,
        demos: ExpertDemos,
        seed: np.random.SeedSequence,
        objective: Objective,
    ) -> None:
        model_seq, expert_seq = seed.spawn(2)
        self.model = RewardModel(reward_dim(obs), irl_cfg, seed=_seed(model_seq), build_net=objective.reward_net)
        self.objective = objective
        self.demos = demos
        self.irl_cfg = irl_cfg
        self.expert_rng = np.random.default_rng(expert_seq)
        with torch.random.fork_rng():  # a placeholder until the SAC learner's weights arrive
            self.policy = TanhGaussianPolicy.from_config(obs, sac_cfg, ACTION_DIM)
        self.policy.requires_grad_(False).to(self.model.device)  # log pi is evaluated beside the reward net
        self.policy_version = -1

    @property
    def num_updates(self) -> int:
        return self.model.num_updates

    def set_policy_weights(self, weights: Weights) -> None:
        if weights.version != self.policy_version:
            load_numpy_state_dict(self.policy, weights.arrays)
            self.policy_version = weights.version

    def _expert(self) -> EpisodeBatch:
        return self.demos.sample_episodes(self.irl_cfg.num_expert_episodes, self.expert_rng)

    def update(self, agent: EpisodeBatch) -> dict[str, float]:
        """One step of the objective: n_E expert episodes against the agent's (replay episodes or fresh
        roll-outs, as its `reward_data` says), with the latest policy."""
        return self.objective.update(self.model, self._expert(), agent, self.policy)

    def weights(self) -> Weights:
        return Weights(self.model.num_updates, numpy_state_dict(self.model.net))

    def state_dict(self) -> dict[str, Any]:
        """The reward model's state (net, optimiser, scheduler, updates) plus the expert sampler's RNG."""
        return {**self.model.state_dict(), "expert_rng": self.expert_rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state)
        self.expert_rng.bit_generator.state = state["expert_rng"]
