"""The learned reward R_theta(s) with its optimiser: relabelling and the two IRL update rules."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from distributed_irl.algos.replay_irl import (
    absorbing_states,
    det_medirl_loss,
    expert_log_density,
    feature_rmse,
    replay_irl_loss,
    unique_rows,
)
from distributed_irl.config import IRLConfig
from distributed_irl.nets.policy import TanhGaussianPolicy
from distributed_irl.nets.reward import RewardNet
from distributed_irl.types import EpisodeBatch


def episodes_to_tensors(batch: EpisodeBatch) -> EpisodeBatch:
    """numpy EpisodeBatch -> torch (float32 obs/actions, int64 indices).

    Copies: arrays that come out of Ray's object store are read-only, which torch cannot share.
    """
    return EpisodeBatch(
        obs=torch.tensor(np.asarray(batch.obs), dtype=torch.float32),
        action=torch.tensor(np.asarray(batch.action), dtype=torch.float32),
        step=torch.tensor(np.asarray(batch.step), dtype=torch.int64),
        episode=torch.tensor(np.asarray(batch.episode), dtype=torch.int64),
        num_episodes=int(batch.num_episodes),
        behaviour_log_prob=torch.tensor(np.asarray(batch.behaviour_log_prob), dtype=torch.float32),
        terminated=torch.tensor(np.asarray(batch.terminated), dtype=torch.bool),
        collided=torch.tensor(np.asarray(batch.collided), dtype=torch.bool),
    )


class RewardModel:
    """State-only reward net, AdamW and ExponentialLR (stepped after every update)."""

    def __init__(self, obs_dim: int, action_dim: int, cfg: IRLConfig, seed: int) -> None:
        self.cfg = cfg
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            self.net = RewardNet(obs_dim, cfg.hidden_sizes, cfg.output)
        self.optimizer = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, gamma=cfg.lr_decay)
        self.log_expert_density = 0.0 if cfg.density == "none" else expert_log_density(cfg.sigma_t, action_dim)
        self.obs_dim = obs_dim
        self.num_updates = 0

    def _step(self, loss: torch.Tensor) -> float:
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.scheduler.step()
        self.num_updates += 1
        return float(self.scheduler.get_last_lr()[0])

    def _rewards(
        self, expert: EpisodeBatch, agent: EpisodeBatch
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """R_theta on every expert and agent step, computed once per distinct state (exact, much cheaper).

        Returns the expert rewards, the agent rewards, the distinct states and each agent step's state index.
        """
        states, inverse = unique_rows(np.concatenate([np.asarray(expert.obs), np.asarray(agent.obs)]))
        states_t = torch.as_tensor(states)
        rewards = self.net(states_t)
        index = torch.as_tensor(inverse)
        split = len(expert.obs)
        return rewards[index[:split]], rewards[index[split:]], states_t, index[split:]

    def update_replay_irl(
        self, expert: EpisodeBatch, agent: EpisodeBatch, policy: TanhGaussianPolicy
    ) -> dict[str, float]:
        """One ReplayIRL step on n_E expert and n_B replay episodes (numpy batches)."""
        expert_t, agent_t = episodes_to_tensors(expert), episodes_to_tensors(agent)
        expert_reward, agent_reward, states, agent_index = self._rewards(expert, agent)
        with torch.no_grad():
            current_log_prob = policy.log_prob(states, agent_t.action, obs_index=agent_index)
        density = {
            "current": current_log_prob,
            "behaviour": agent_t.behaviour_log_prob,
            "none": torch.zeros_like(current_log_prob),
        }[self.cfg.density]
        absorbing = self.net(absorbing_states(self.obs_dim)) if self.cfg.absorbing else None
        loss, metrics = replay_irl_loss(
            expert_reward,
            expert_t,
            agent_reward,
            agent_t,
            density,
            self.log_expert_density,
            self.cfg.gamma,
            self.cfg.discount,
            absorbing,
        )
        metrics["reward_lr"] = self._step(loss)
        metrics["feature_rmse"] = feature_rmse(expert_t.obs, agent_t.obs)
        # log pi of the replayed actions under the current policy and under the one that chose them:
        # their gap is how far the replay is off-policy.
        metrics["agent_log_prob_mean"] = float(current_log_prob.mean())
        metrics["agent_behaviour_log_prob_mean"] = float(agent_t.behaviour_log_prob.mean())
        return metrics

    def update_det_medirl(self, expert: EpisodeBatch, agent: EpisodeBatch) -> dict[str, float]:
        """One det-MEDIRL batch gradient step on expert and freshly rolled-out episodes."""
        expert_t, agent_t = episodes_to_tensors(expert), episodes_to_tensors(agent)
        expert_reward, agent_reward, _, _ = self._rewards(expert, agent)
        loss, metrics = det_medirl_loss(expert_reward, expert_t, agent_reward, agent_t, self.cfg.gamma)
        metrics["reward_lr"] = self._step(loss)
        metrics["feature_rmse"] = feature_rmse(expert_t.obs, agent_t.obs)
        return metrics

    def state_dict(self) -> dict[str, Any]:
        return {
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.num_updates = int(state["num_updates"])
