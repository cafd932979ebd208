"""ReplayAIRL: ReplayIRL's discriminator on transitions, with AIRL's learned shaping potential.

The logit of a step is f(s, s') = g(s') + gamma_s h(s') - h(s) (Fu et al. 2018), g a state-only reward and
h a potential (`ShapedRewardNet`), gamma_s SAC's discount (`sac.gamma`): a transition is judged by where it
leads from where it starts, so moving into someone can cost more than standing near them. The loss is
ReplayIRL's (`replay_irl_loss`) on the transitions' logits, with the same density, discount and absorbing
options. s' of a step is the next step's state in its episode; the last step of an episode that reached its
goal or ended at a collision leads to its absorbing state s_A, whose own step (s_A, s_A) follows at t = T as
ReplayIRL's absorbing step does; the last step of a truncated episode has no s' and is left out (as is every
episode's last step with `irl.absorbing=false`).

SAC maximises f itself (AIRL's policy reward is f - log pi; with a state-only discriminator and no density
term, f): each batch is relabelled with f(s_t, s_{t+1}), a terminal transition going to s_A
(`relabel_shaped_rewards`), so a potential alone changes no episode's discounted return but through h(s_0).
"""

from __future__ import annotations

import torch

from distributed_irl.algos.reward_model import RewardModel, absorbing_states, episodes_to_tensors, feature_rmse
from distributed_irl.nets.policy import TanhGaussianPolicy
from distributed_irl.nets.reward import ShapedRewardNet
from distributed_irl.objectives.base import Relabelling
from distributed_irl.objectives.replay_irl import (
    ReplayIRL,
    add_gradient_penalty,
    mean_episode_length,
    replay_irl_loss,
)
from distributed_irl.types import EpisodeBatch


def transitions(
    batch: EpisodeBatch, state_index: torch.Tensor, absorbing_index: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each step's s' and which steps have one.

    Args:
        batch: torch episodes (steps flattened episode after episode, in time order).
        state_index: (M,) each step's index into a table of states.
        absorbing_index: (2,) the goal's and the collision's absorbing states in that table, or None
            (absorbing states off).

    Returns:
        next_index: (K,) the index of s' of every kept step; keep: (M,) bool, the steps kept (all but the
        last of an episode that was truncated, or of every episode without absorbing states).
    """
    episode = batch.episode
    last = torch.ones_like(episode, dtype=torch.bool)
    last[:-1] = episode[1:] != episode[:-1]
    next_index = torch.roll(state_index, -1)
    keep = ~last
    if absorbing_index is not None:
        ends = episode[last]
        next_index[last] = absorbing_index[batch.collided[ends].long()]
        keep[last] = batch.terminated[ends]
    return next_index[keep], keep


def kept_steps(batch: EpisodeBatch, keep: torch.Tensor) -> EpisodeBatch:
    """`batch` with only the steps in `keep` (its episodes, and their ends, as they were)."""
    return batch._replace(
        obs=batch.obs[keep],
        action=batch.action[keep],
        step=batch.step[keep],
        episode=batch.episode[keep],
        behaviour_log_prob=batch.behaviour_log_prob[keep],
    )


class ReplayAIRL(ReplayIRL):
    """`train.algo: replay_airl`: ReplayIRL with AIRL's shaped discriminator f(s, s') = g(s') + gamma h(s') - h(s)."""

    def relabelling(self) -> Relabelling:
        irl = self.cfg.irl
        return Relabelling(absorbing=irl.absorbing, sac_reward=irl.sac_reward, shaped=True)

    def reward_net(self, obs_dim: int) -> ShapedRewardNet:
        return ShapedRewardNet.from_config(obs_dim, self.cfg.irl, self.cfg.sac.gamma)

    def update(
        self, model: RewardModel, expert: EpisodeBatch, agent: EpisodeBatch, policy: TanhGaussianPolicy
    ) -> dict[str, float]:
        irl = self.cfg.irl
        net = model.net
        assert isinstance(net, ShapedRewardNet)
        device = model.device
        expert_t, agent_t = episodes_to_tensors(expert, device), episodes_to_tensors(agent, device)
        # g and h once per distinct state, the absorbing states last.
        distinct, inverse = model.reward_inputs(expert, agent)
        states = torch.as_tensor(distinct).to(device)
        table = torch.cat([states, absorbing_states(model.obs_dim, device)])
        g, h = net.g(table), net.h(table)
        absorbing = torch.arange(len(states), len(states) + 2, device=device)
        index = torch.as_tensor(inverse).to(device)
        expert_index, agent_index = index[: len(expert.obs)], index[len(expert.obs) :]
        expert_next, expert_keep = transitions(expert_t, expert_index, absorbing if irl.absorbing else None)
        agent_next, agent_keep = transitions(agent_t, agent_index, absorbing if irl.absorbing else None)
        expert_from, agent_from = expert_index[expert_keep], agent_index[agent_keep]
        expert_logit = g[expert_next] + net.gamma * h[expert_next] - h[expert_from]
        agent_logit = g[agent_next] + net.gamma * h[agent_next] - h[agent_from]
        current_log_prob, density = self.replay_density(policy, agent_t)
        density = density[agent_keep]
        expert_steps, agent_steps = kept_steps(expert_t, expert_keep), kept_steps(agent_t, agent_keep)
        loss, metrics = replay_irl_loss(
            expert_logit,
            expert_steps,
            agent_logit,
            agent_steps,
            density,
            self.log_expert_density(agent_t.action.shape[1]),
            irl.gamma,
            irl.discount,
            g[absorbing] + (net.gamma - 1) * h[absorbing] if irl.absorbing else None,  # f(s_A, s_A)
        )
        scale = mean_episode_length(len(expert_from), expert_t.num_episodes, len(agent_from), agent_t.num_episodes)
        expert_pair, agent_pair = (table[expert_from], table[expert_next]), (table[agent_from], table[agent_next])
        loss = add_gradient_penalty(loss, metrics, irl, net, expert_pair, agent_pair, scale, model.penalty_rng)
        metrics["reward_lr"] = model.step(loss)
        metrics["feature_rmse"] = feature_rmse(expert_t.obs, agent_t.obs)
        # The state-only part alone, g(s'), on each group: what the logit is without its shaping.
        metrics["reward_g_expert_mean"] = float(g[expert_next].detach().mean())
        metrics["reward_g_agent_mean"] = float(g[agent_next].detach().mean())
        metrics["agent_log_prob_mean"] = float(current_log_prob.mean())
        metrics["agent_behaviour_log_prob_mean"] = float(agent_t.behaviour_log_prob.mean())
        return metrics
