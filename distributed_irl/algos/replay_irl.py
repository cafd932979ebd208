"""ReplayIRL reward learning: the paper's L_obs - L_IS as a per-step discriminator likelihood.

Read as a discriminator: with f_t = gamma^t R(s_t) and D_t = e^{f_t} / (e^{f_t} + pi(a_t|s_t)),
L_obs - L_IS is (up to a theta-free term) E_E[sum_t log D_t] + E_B[sum_t log(1 - D_t)] when the
expert and replay halves of the mixture are each averaged over their own episodes and then
added. We minimise the equivalent binary cross-entropy on the logit f_t - log pi(a_t|s_t):
label 1 for expert steps (with the constant density pi_E = prod 1/(sigma_T sqrt(2 pi))), label 0
for replay steps (log pi of the stored action under the CURRENT policy, no gradient into it).
Minimising it is gradient ascent on L, which fixes the sign of the paper's algorithm box.

Reward relabelling follows acme's AIL learner: the replay stores the env's raw transitions and
SAC batches get r_t = R_theta(s_{t+1}) at sample time with the current reward weights.
No ray.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import torch

from distributed_irl.types import EpisodeBatch


def absorbing_states(obs_dim: int) -> torch.Tensor:
    """(2, F) the absorbing states (Kostrikov et al. 2019, DAC) that follow a goal (all-zero features) and a
    collision that ended the episode (all ones; env.end_on_collision).

    Every real risk-feature vector has exactly one 1 in each one-hot block, so neither vector is a state
    the env can produce, and they need no extra input dimension.
    """
    return torch.stack([torch.zeros(obs_dim), torch.ones(obs_dim)])


def relabel_rewards(
    reward_net: torch.nn.Module,
    next_obs: np.ndarray | torch.Tensor,
    terminated: np.ndarray | torch.Tensor | None = None,
    gamma: float = 0.0,
    sac_reward: Literal["r", "log_d"] = "r",
    collided: np.ndarray | torch.Tensor | None = None,
) -> np.ndarray:
    """(B,) float32 rewards r_t = R_theta(s_{t+1}) with the current weights (no gradient).

    With `sac_reward="log_d"`, r_t = log sigmoid(R_theta(s_{t+1})) instead (`irl.sac_reward`).
    With `terminated` given (absorbing states on), a terminal transition also gets
    gamma / (1 - gamma) * r(absorbing): the discounted value of staying in its absorbing state for
    ever (the collision's where `collided` is set, else the goal's), so that the TD target, which does
    not bootstrap past the end, still sees it.
    """
    with torch.no_grad():
        obs = torch.tensor(next_obs, dtype=torch.float32)  # a copy: Ray's arrays are read-only
        if terminated is not None:  # one forward pass for the batch and the absorbing states (rows at the end)
            obs = torch.cat([obs, absorbing_states(obs.shape[1])])
        rewards = reward_net(obs)
        if sac_reward == "log_d":
            rewards = torch.nn.functional.logsigmoid(rewards)
        if terminated is None:
            return rewards.numpy()
        done = torch.tensor(terminated, dtype=torch.bool)  # copies, as above
        kind = torch.zeros_like(done) if collided is None else torch.tensor(collided, dtype=torch.bool)
        absorbing = rewards[-2:][kind.long()]
        return (rewards[:-2] + done.to(rewards.dtype) * (gamma / (1.0 - gamma)) * absorbing).numpy()


def unique_rows(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct rows of `obs` and, per row, the index of its distinct row (exact).

    Episodes of the binary risk features repeat few distinct states (16 expert episodes of 8k
    steps hold about 650), so nets evaluated on the distinct rows cost a fraction of the full
    batch. Binary rows are compared as packed bits, others byte for byte.

    Returns:
        states: (U, F) float32 distinct rows; inverse: (M,) int64 with obs[i] == states[inverse[i]].
    """
    obs = np.ascontiguousarray(obs, dtype=np.float32)
    binary = obs.astype(bool)
    keys = np.packbits(binary, axis=1) if np.array_equal(obs, binary) else obs.view(np.uint8).reshape(len(obs), -1)
    keys = np.ascontiguousarray(keys)
    _, first, inverse = np.unique(
        keys.view(np.dtype((np.void, keys.shape[1]))).ravel(), return_index=True, return_inverse=True
    )
    return obs[first], inverse.astype(np.int64).ravel()


def expert_log_density(sigma_t: float, action_dim: int) -> float:
    """log pi_E = -d log(sigma_T sqrt(2 pi)): the constant expert action density (NOTES §4.3 item 6)."""
    return -action_dim * math.log(sigma_t * math.sqrt(2 * math.pi))


def _discount(step: torch.Tensor, gamma: float) -> torch.Tensor:
    return torch.pow(torch.as_tensor(gamma, dtype=torch.float32), step.to(torch.float32))


def _with_absorbing(
    reward: torch.Tensor, log_density: torch.Tensor, batch: EpisodeBatch, absorbing_reward: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Each group's per-step rewards, log-densities and times, with one absorbing step after every
    episode that reached its goal or ended at a collision (at time T, its length; no action there, so no
    density term). `absorbing_reward` is (2,): R(goal's absorbing state), R(collision's)."""
    if absorbing_reward is None:
        return reward, log_density, batch.step
    length = torch.bincount(batch.episode, minlength=batch.num_episodes)
    ends = length[batch.terminated]
    reward = torch.cat([reward, absorbing_reward[batch.collided[batch.terminated].long()]])
    log_density = torch.cat([log_density, torch.zeros(len(ends))])
    return reward, log_density, torch.cat([batch.step, ends])


def replay_irl_loss(
    expert_reward: torch.Tensor,
    expert: EpisodeBatch,
    agent_reward: torch.Tensor,
    agent: EpisodeBatch,
    agent_log_prob: torch.Tensor,
    log_expert_density: float,
    gamma: float,
    discount: Literal["logit", "likelihood"] = "logit",
    absorbing_reward: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Discriminator BCE whose minimum maximises the paper's L_obs - L_IS.

    Args:
        expert_reward: (M_E,) R_theta(s_t) on the expert steps of `expert` (tensors of steps/episodes).
        agent_reward: (M_B,) R_theta(s_t) on the replay steps of `agent`.
        agent_log_prob: (M_B,) the density term of the replay steps' logits, log pi(a_t|s_t) (no
            grad): under the current policy (the paper), under the behaviour policy that chose the
            action (`irl.density=behaviour`), or zeros (`irl.density=none`, a state-only discriminator).
        log_expert_density: log pi_E of an expert step (0 with `irl.density=none`).
        gamma: discount of gamma^t.
        discount: "logit" puts gamma^t on R inside the logit (paper); "likelihood" weighs each
            step's log-likelihood by gamma^t (the discounted AIRL likelihood).
        absorbing_reward: (2,) R_theta of the goal's and the collision's absorbing states, or None without
            absorbing states. Given, every episode whose `terminated` is set gets one more step at t = T,
            the collision's absorbing state if its `collided` is set, else the goal's.

    Returns:
        loss = mean_E sum_t softplus(-logit_t) + mean_B sum_t softplus(logit_t), with
        softplus(x) = logaddexp(0, x), and metrics.
    """
    expert_density = torch.full_like(expert_reward, log_expert_density)
    expert_reward, expert_density, expert_step = _with_absorbing(
        expert_reward, expert_density, expert, absorbing_reward
    )
    agent_reward, agent_density, agent_step = _with_absorbing(agent_reward, agent_log_prob, agent, absorbing_reward)
    expert_discount = _discount(expert_step, gamma)
    agent_discount = _discount(agent_step, gamma)
    # gamma^t scales R inside the logit ("logit") or each step's log-likelihood ("likelihood").
    in_logit = discount == "logit"
    expert_logit = (expert_discount if in_logit else 1.0) * expert_reward - expert_density
    agent_logit = (agent_discount if in_logit else 1.0) * agent_reward - agent_density
    expert_nll = torch.logaddexp(torch.zeros_like(expert_logit), -expert_logit)  # -log D_t
    agent_nll = torch.logaddexp(torch.zeros_like(agent_logit), agent_logit)  # -log(1 - D_t)
    if not in_logit:
        expert_nll = expert_discount * expert_nll
        agent_nll = agent_discount * agent_nll
    # Sum over each episode's steps, then average within each group, then add the groups.
    loss = expert_nll.sum() / expert.num_episodes + agent_nll.sum() / agent.num_episodes
    with torch.no_grad():
        metrics = {
            "reward_loss": float(loss),
            "reward_expert_mean": float(expert_reward.mean()),
            "reward_agent_mean": float(agent_reward.mean()),
            "reward_std": float(torch.cat([expert_reward, agent_reward]).std()),
            "discriminator_expert": float(torch.sigmoid(expert_logit).mean()),
            "discriminator_agent": float(torch.sigmoid(agent_logit).mean()),
            # The fraction of each group's steps the discriminator classifies right (logit > 0: expert).
            "discriminator_expert_accuracy": float((expert_logit > 0).float().mean()),
            "discriminator_agent_accuracy": float((agent_logit < 0).float().mean()),
        }
        if absorbing_reward is not None:
            metrics["reward_absorbing"] = float(absorbing_reward[0])
            metrics["reward_collision_absorbing"] = float(absorbing_reward[1])
    return loss, metrics


def det_medirl_loss(
    expert_reward: torch.Tensor, expert: EpisodeBatch, agent_reward: torch.Tensor, agent: EpisodeBatch, gamma: float
) -> tuple[torch.Tensor, dict[str, float]]:
    """det-MEDIRL in the paper's batch form (NOTES §2.4): mean_agent sum_t gamma^t R - mean_expert sum_t gamma^t R.

    Its gradient is the MaxEnt feature-expectation gradient with empirical visitation from
    fresh deterministic roll-outs: descending it raises R on expert states and lowers it on the
    policy's.
    """
    expert_return = (_discount(expert.step, gamma) * expert_reward).sum() / expert.num_episodes
    agent_return = (_discount(agent.step, gamma) * agent_reward).sum() / agent.num_episodes
    loss = agent_return - expert_return
    metrics = {
        "reward_loss": float(loss.detach()),
        "reward_expert_mean": float(expert_reward.detach().mean()),
        "reward_agent_mean": float(agent_reward.detach().mean()),
    }
    return loss, metrics


def feature_rmse(expert_obs: torch.Tensor, agent_obs: torch.Tensor) -> float:
    """RMSE between the mean expert and the mean agent feature vector (the paper's feature-matching figure)."""
    return float(torch.sqrt(torch.mean((expert_obs.mean(dim=0) - agent_obs.mean(dim=0)) ** 2)))
