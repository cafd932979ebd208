"""ReplayIRL (the paper's method): the reward update reuses SAC's replay episodes.

The paper's L_obs - L_IS read as a per-step discriminator likelihood: with f_t = gamma^t R(s_t) and
D_t = e^{f_t} / (e^{f_t} + pi(a_t|s_t)), L_obs - L_IS is (up to a theta-free term)
E_E[sum_t log D_t] + E_B[sum_t log(1 - D_t)] when the expert and replay halves of the mixture are each
averaged over their own episodes and then added. We minimise the equivalent binary cross-entropy on the
logit f_t - log pi(a_t|s_t): label 1 for expert steps (with the constant density
pi_E = prod 1/(sigma_T sqrt(2 pi))), label 0 for replay steps (log pi of the stored action under the
CURRENT policy, no gradient into it). Minimising it is gradient ascent on L, which fixes the sign of the
paper's algorithm box. SAC's batches are relabelled at sample time with the current reward weights
(acme's AIL learner).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Literal

import torch

from distributed_irl.algos.reward_model import (
    RewardModel,
    absorbing_states,
    discount_weights,
    episodes_to_tensors,
    feature_rmse,
    gradient_penalty,
    unique_rows,
)
from distributed_irl.config import IRLConfig
from distributed_irl.nets.policy import TanhGaussianPolicy
from distributed_irl.objectives.base import Objective, Relabelling
from distributed_irl.types import EpisodeBatch

LOG_PROB_STEPS = 1024
"""Replay steps at most that the `agent_log_prob_mean` diagnostic is taken at where the density does not need
every step's log pi (`ReplayIRL.replay_density`)."""


def expert_log_density(sigma_t: float, action_dim: int) -> float:
    """log pi_E = -d log(sigma_T sqrt(2 pi)): the constant expert action density (docs/paper_notes.md)."""
    return -action_dim * math.log(sigma_t * math.sqrt(2 * math.pi))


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
    log_density = torch.cat([log_density, torch.zeros(len(ends), device=log_density.device)])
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
    expert_discount = discount_weights(expert_step, gamma)
    agent_discount = discount_weights(agent_step, gamma)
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


def mean_episode_length(
    num_expert_steps: int, expert_episodes: int, num_agent_steps: int, agent_episodes: int
) -> float:
    """(M_E / n_E + M_B / n_B) / 2, the gradient penalty's scale: the loss sums each episode's steps, so it is
    this many times a per-step mean loss (exactly when both groups' episodes are this long), and lambda times
    it weighs the penalty against the loss as DAC's lambda weighs it against its per-step mean."""
    return (num_expert_steps / expert_episodes + num_agent_steps / agent_episodes) / 2


def add_gradient_penalty(
    loss: torch.Tensor,
    metrics: dict[str, float],
    irl: IRLConfig,
    reward: Callable[..., torch.Tensor],
    expert: Sequence[torch.Tensor],
    agent: Sequence[torch.Tensor],
    scale: float,
    generator: torch.Generator,
) -> torch.Tensor:
    """`loss` plus irl.grad_penalty * scale * the gradient penalty of `reward` between the expert and replay
    inputs (`gradient_penalty`), logged as reward_grad_penalty (the penalty before lambda and scale) and
    reward_grad_norm (the mean gradient norm); `loss` itself with the penalty off."""
    if irl.grad_penalty == 0:
        return loss
    penalty, grad_norm = gradient_penalty(reward, expert, agent, irl.grad_penalty_target, generator)
    metrics["reward_grad_penalty"] = float(penalty.detach())
    metrics["reward_grad_norm"] = float(grad_norm)
    return loss + irl.grad_penalty * scale * penalty


class ReplayIRL(Objective):
    """`train.algo: replay_irl`: n_E expert episodes against n_B replay episodes every `train.reward_every`
    env steps; log pi from the latest policy (`irl.density`)."""

    reward_data = "replay"

    def relabelling(self) -> Relabelling:
        return Relabelling(absorbing=self.cfg.irl.absorbing, sac_reward=self.cfg.irl.sac_reward)

    def log_expert_density(self, action_dim: int) -> float:
        """log pi_E of an expert step: 0 for a state-only discriminator (`irl.density: none`)."""
        irl = self.cfg.irl
        return 0.0 if irl.density == "none" else expert_log_density(irl.sigma_t, action_dim)

    def replay_density(self, policy: TanhGaussianPolicy, agent: EpisodeBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """log pi of replayed actions under the current policy (no gradient), and the density term of the replay
        steps' logits that `irl.density` names (the current policy's, the behaviour policy's, or 0).

        For the current density log pi is every step's, the net run once per distinct observation. For the others
        it is only the `agent_log_prob_mean` diagnostic, taken at no more than `LOG_PROB_STEPS` steps evenly spread
        (a neighbour observation repeats hardly any state, and the policy would run on every one)."""
        density = self.cfg.irl.density
        with torch.no_grad():
            if density == "current":
                distinct, inverse = unique_rows(agent.obs.cpu().numpy())
                states = torch.as_tensor(distinct).to(agent.obs.device)
                index = torch.as_tensor(inverse).to(agent.obs.device)
                current_log_prob = policy.log_prob(states, agent.action, obs_index=index)
                return current_log_prob, current_log_prob
            steps = torch.linspace(0, len(agent.obs) - 1, min(len(agent.obs), LOG_PROB_STEPS), device=agent.obs.device)
            rows = steps.round().long()
            current_log_prob = policy.log_prob(agent.obs[rows], agent.action[rows])
        if density == "behaviour":
            return current_log_prob, agent.behaviour_log_prob
        return current_log_prob, torch.zeros_like(agent.behaviour_log_prob)

    def update(
        self, model: RewardModel, expert: EpisodeBatch, agent: EpisodeBatch, policy: TanhGaussianPolicy
    ) -> dict[str, float]:
        irl = self.cfg.irl
        expert_t, agent_t = episodes_to_tensors(expert, model.device), episodes_to_tensors(agent, model.device)
        expert_reward, agent_reward = model.rewards(expert, agent)
        current_log_prob, density = self.replay_density(policy, agent_t)
        log_expert_density = self.log_expert_density(agent_t.action.shape[1])
        absorbing = model.net(absorbing_states(model.obs_dim, model.device)) if irl.absorbing else None
        loss, metrics = replay_irl_loss(
            expert_reward,
            expert_t,
            agent_reward,
            agent_t,
            density,
            log_expert_density,
            irl.gamma,
            irl.discount,
            absorbing,
        )
        scale = mean_episode_length(len(expert_t.obs), expert_t.num_episodes, len(agent_t.obs), agent_t.num_episodes)
        loss = add_gradient_penalty(
            loss, metrics, irl, model.net, (expert_t.obs,), (agent_t.obs[:, : model.obs_dim],), scale, model.penalty_rng
        )
        metrics["reward_lr"] = model.step(loss)
        metrics["feature_rmse"] = feature_rmse(expert_t.obs, agent_t.obs)
        # log pi of the replayed actions under the current policy and under the one that chose them:
        # their gap is how far the replay is off-policy.
        metrics["agent_log_prob_mean"] = float(current_log_prob.mean())
        metrics["agent_behaviour_log_prob_mean"] = float(agent_t.behaviour_log_prob.mean())
        return metrics
