"""det-MEDIRL in the paper's modified form: each reward update reads fresh deterministic roll-outs.

An iteration is one reward update after `train.det_medirl_env_steps` env steps (each with its SAC
update on the relabelled reward); the roll-outs' env steps are counted too. det-MEDIRL learns no
absorbing-state reward, so SAC relabels with R_theta alone.
"""

from __future__ import annotations

import torch

from distributed_irl.algos.reward_model import RewardModel, discount_weights, episodes_to_tensors, feature_rmse
from distributed_irl.nets.policy import TanhGaussianPolicy
from distributed_irl.objectives.base import Objective
from distributed_irl.types import EpisodeBatch


def det_medirl_loss(
    expert_reward: torch.Tensor, expert: EpisodeBatch, agent_reward: torch.Tensor, agent: EpisodeBatch, gamma: float
) -> tuple[torch.Tensor, dict[str, float]]:
    """det-MEDIRL in the paper's batch form (docs/paper_notes.md):
    mean_agent sum_t gamma^t R - mean_expert sum_t gamma^t R.

    Its gradient is the MaxEnt feature-expectation gradient with empirical visitation from
    fresh deterministic roll-outs: descending it raises R on expert states and lowers it on the
    policy's.
    """
    expert_return = (discount_weights(expert.step, gamma) * expert_reward).sum() / expert.num_episodes
    agent_return = (discount_weights(agent.step, gamma) * agent_reward).sum() / agent.num_episodes
    loss = agent_return - expert_return
    metrics = {
        "reward_loss": float(loss.detach()),
        "reward_expert_mean": float(expert_reward.detach().mean()),
        "reward_agent_mean": float(agent_reward.detach().mean()),
    }
    return loss, metrics


class DetMEDIRL(Objective):
    """`train.algo: det_medirl`: one batch gradient step against freshly rolled-out episodes."""

    reward_data = "rollouts"

    def reward_every(self) -> int:
        return self.cfg.train.det_medirl_env_steps

    def update(
        self, model: RewardModel, expert: EpisodeBatch, agent: EpisodeBatch, policy: TanhGaussianPolicy
    ) -> dict[str, float]:
        expert_t, agent_t = episodes_to_tensors(expert, model.device), episodes_to_tensors(agent, model.device)
        expert_reward, agent_reward = model.rewards(expert, agent)
        loss, metrics = det_medirl_loss(expert_reward, expert_t, agent_reward, agent_t, self.cfg.irl.gamma)
        metrics["reward_lr"] = model.step(loss)
        metrics["feature_rmse"] = feature_rmse(expert_t.obs, agent_t.obs)
        return metrics
