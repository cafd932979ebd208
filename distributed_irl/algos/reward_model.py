"""The learned reward R_theta(s) with its optimiser, and what every IRL objective shares: the reward of
distinct states, one optimiser step, relabelling SAC's batches (with R_theta(s') or AIRL's f(s, s')),
absorbing states, the gradient penalty, feature matching.

Each objective's loss and update live with it (`distributed_irl/objectives/`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Literal

import numpy as np
import torch

from distributed_irl.algos.device import cpu_copy, resolve_device, to_device
from distributed_irl.config import IRLConfig
from distributed_irl.nets.reward import RewardNet, ShapedRewardNet
from distributed_irl.types import EpisodeBatch


def absorbing_states(obs_dim: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """(2, F) the absorbing states (Kostrikov et al. 2019, DAC) that follow a goal (all-zero features) and a
    collision that ended the episode (all ones; env.end_on_collision), on `device`.

    Every real risk-feature vector has exactly one 1 in each one-hot block, so neither vector is a state
    the env can produce, and they need no extra input dimension.
    """
    return torch.stack([torch.zeros(obs_dim, device=device), torch.ones(obs_dim, device=device)])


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


def relabel_shaped_rewards(
    reward_net: ShapedRewardNet,
    obs: np.ndarray | torch.Tensor,
    next_obs: np.ndarray | torch.Tensor,
    terminated: np.ndarray | torch.Tensor | None = None,
    sac_reward: Literal["r", "log_d"] = "r",
    collided: np.ndarray | torch.Tensor | None = None,
) -> np.ndarray:
    """(B,) float32 rewards r_t = f(s_t, s_{t+1}) = g(s_{t+1}) + gamma h(s_{t+1}) - h(s_t) (no gradient), AIRL's
    shaped logit, gamma the net's (SAC's); log sigmoid(f) with `sac_reward="log_d"`.

    With `terminated` given (absorbing states on), a terminal transition goes to its absorbing state s_A
    instead of s_{t+1}, as in the reward's loss (ReplayAIRL), and adds gamma / (1 - gamma) f(s_A, s_A), the
    value of staying there for ever; with g = 0 an episode's discounted return is then -h(s_0), as shaping's.
    """
    with torch.no_grad():
        state = torch.tensor(obs, dtype=torch.float32)  # copies: Ray's arrays are read-only
        following = torch.tensor(next_obs, dtype=torch.float32)
        if terminated is None:
            rewards = reward_net(state, following)
            return (torch.nn.functional.logsigmoid(rewards) if sac_reward == "log_d" else rewards).numpy()
        done = torch.tensor(terminated, dtype=torch.bool)
        kind = torch.zeros_like(done) if collided is None else torch.tensor(collided, dtype=torch.bool)
        absorbing = absorbing_states(state.shape[1])
        following = torch.where(done[:, None], absorbing[kind.long()], following)
        # One forward pass for the batch and the two absorbing self-transitions (rows at the end).
        rewards = reward_net(torch.cat([state, absorbing]), torch.cat([following, absorbing]))
        if sac_reward == "log_d":
            rewards = torch.nn.functional.logsigmoid(rewards)
        gamma = reward_net.gamma
        stay = rewards[-2:][kind.long()]
        return (rewards[:-2] + done.to(rewards.dtype) * (gamma / (1.0 - gamma)) * stay).numpy()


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


GRAD_PENALTY_PAIRS = 1024
"""Expert-replay pairs of the gradient penalty per reward update (all of the smaller group's steps if fewer)."""


def gradient_penalty(
    reward: Callable[..., torch.Tensor],
    expert: Sequence[torch.Tensor],
    agent: Sequence[torch.Tensor],
    target: float,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor]:
    """DAC's gradient penalty E[(||grad_x reward(x_hat)||_2 - target)^2] (Kostrikov et al. 2019).

    Pairs an expert step with a replay step at random (GRAD_PENALTY_PAIRS pairs, each step in at most one
    pair), and evaluates the gradient at x_hat = eps x_E + (1 - eps) x_B, eps ~ U(0, 1) per pair.

    Args:
        reward: the reward of a batch of inputs, (N,) from tensors of N rows each (differentiable).
        expert: the reward's inputs on the expert steps, tensors of M_E rows each (a state, or (s, s')).
        agent: the same on the replay steps, M_B rows each; the norm is over all inputs' gradients together.
        target: the norm the penalty pulls toward (1: DAC, WGAN-GP).
        generator: draws the pairs and the eps (seeded and checkpointed by its owner).

    Returns:
        the penalty (differentiable in the reward's parameters) and the mean gradient norm (no gradient).
    """
    num_expert, num_agent = len(expert[0]), len(agent[0])
    pairs = min(GRAD_PENALTY_PAIRS, num_expert, num_agent)
    # Drawn by the generator where it lives (the CPU), so a seed draws the same pairs on every device.
    device = expert[0].device
    expert_index = torch.randperm(num_expert, generator=generator)[:pairs].to(device)
    agent_index = torch.randperm(num_agent, generator=generator)[:pairs].to(device)
    eps = torch.rand(pairs, 1, generator=generator).to(device)
    mixed = [(eps * e[expert_index] + (1 - eps) * a[agent_index]).requires_grad_(True) for e, a in zip(expert, agent)]
    grads = torch.autograd.grad(reward(*mixed).sum(), mixed, create_graph=True)
    norm = torch.cat(grads, dim=1).norm(dim=1)
    return ((norm - target) ** 2).mean(), norm.detach().mean()


def discount_weights(step: torch.Tensor, gamma: float) -> torch.Tensor:
    return torch.pow(torch.as_tensor(gamma, dtype=torch.float32, device=step.device), step.to(torch.float32))


def feature_rmse(expert_obs: torch.Tensor, agent_obs: torch.Tensor) -> float:
    """RMSE between the mean expert and the mean agent feature vector (the paper's feature-matching figure), over
    the expert's features (an agent's neighbour observation has them in front of its own block)."""
    agent_features = agent_obs[:, : expert_obs.shape[1]]
    return float(torch.sqrt(torch.mean((expert_obs.mean(dim=0) - agent_features.mean(dim=0)) ** 2)))


def episodes_to_tensors(batch: EpisodeBatch, device: torch.device | str = "cpu") -> EpisodeBatch:
    """numpy EpisodeBatch -> torch (float32 obs/actions, int64 indices) on `device` (`model.device` for a model).

    Copies: arrays that come out of Ray's object store are read-only, which torch cannot share.
    """
    target = torch.device(device)

    def tensor(values: Any, dtype: torch.dtype) -> torch.Tensor:
        return to_device(torch.tensor(np.asarray(values), dtype=dtype), target)

    return EpisodeBatch(
        obs=tensor(batch.obs, torch.float32),
        action=tensor(batch.action, torch.float32),
        step=tensor(batch.step, torch.int64),
        episode=tensor(batch.episode, torch.int64),
        num_episodes=int(batch.num_episodes),
        behaviour_log_prob=tensor(batch.behaviour_log_prob, torch.float32),
        terminated=tensor(batch.terminated, torch.bool),
        collided=tensor(batch.collided, torch.bool),
    )


class RewardModel:
    """The reward net (the state-only R_theta unless the objective builds another), AdamW and ExponentialLR
    (stepped after every update), and the generator of the gradient penalty's draws (`penalty_rng`, on the CPU).

    The net lives on `device` (`irl.device`), initialised on the CPU first, so a seed gives the same weights on
    every device; its state is saved on the CPU."""

    def __init__(
        self, obs_dim: int, cfg: IRLConfig, seed: int, build_net: Callable[[int], torch.nn.Module] | None = None
    ) -> None:
        """`build_net(obs_dim)` makes the net (the objective's `reward_net`; default `RewardNet.from_config`)."""
        self.cfg = cfg
        self.device = resolve_device(cfg.device, "irl.device")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            net = build_net(obs_dim) if build_net is not None else RewardNet.from_config(obs_dim, cfg)
        self.net: torch.nn.Module = net.to(self.device)
        # Its own stream, apart from the net's initialisation: a seed derived from the model's.
        penalty_seed = int(np.random.SeedSequence([seed, 1]).generate_state(1, np.uint64)[0])
        self.penalty_rng = torch.Generator().manual_seed(penalty_seed)
        self.optimizer = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, gamma=cfg.lr_decay)
        self.obs_dim = obs_dim
        self.num_updates = 0

    def step(self, loss: torch.Tensor) -> float:
        """One optimiser step down `loss`, then the learning-rate decay; returns the new learning rate."""
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.scheduler.step()
        self.num_updates += 1
        return float(self.scheduler.get_last_lr()[0])

    def reward_inputs(self, expert: EpisodeBatch, agent: EpisodeBatch) -> tuple[np.ndarray, np.ndarray]:
        """The distinct reward inputs of the expert steps, then the agent's (the first `obs_dim` columns of each
        observation: the risk features), and each step's row among them."""
        width = self.obs_dim
        return unique_rows(np.concatenate([np.asarray(expert.obs)[:, :width], np.asarray(agent.obs)[:, :width]]))

    def rewards(self, expert: EpisodeBatch, agent: EpisodeBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """R_theta on every expert and agent step, computed once per distinct state (exact, much cheaper)."""
        states, inverse = self.reward_inputs(expert, agent)
        rewards = self.net(to_device(torch.as_tensor(states), self.device))
        index = to_device(torch.as_tensor(inverse), self.device)
        split = len(expert.obs)
        return rewards[index[:split]], rewards[index[split:]]

    def state_dict(self) -> dict[str, Any]:
        """Net, optimiser, scheduler, updates, and with `irl.grad_penalty` on (its only user) `penalty_rng`'s state;
        copied to the CPU."""
        state = {
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "num_updates": self.num_updates,
        }
        if self.cfg.grad_penalty > 0:
            state["penalty_rng"] = self.penalty_rng.get_state()
        return cpu_copy(state)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores `state_dict`'s output; a state without `penalty_rng` (the penalty off) keeps the seeded one."""
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.num_updates = int(state["num_updates"])
        if "penalty_rng" in state:
            self.penalty_rng.set_state(state["penalty_rng"])
