"""The learned rewards: R_theta(s) of ReplayIRL, and AIRL's shaped logit f(s, s') of ReplayAIRL; no ray."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn
from torch.nn.utils.parametrizations import spectral_norm as spectral_normalised

from distributed_irl.config import IRLConfig
from distributed_irl.nets.mlp import make_mlp


class RewardNet(nn.Module):
    """MLP reward of the observation alone (no action, no shaping term).

    It reads the first `obs_dim` columns of what it is given: the risk features, which a neighbour observation
    (`env.observation: neighbours`) has in front of the policy's block, so a reward learns from the risk features
    whatever the policy observes.

    Args:
        obs_dim: observation features F (the risk features' count).
        hidden_sizes: hidden widths (ReLU); the paper's (128, 128).
        output: "linear" leaves the reward unbounded (the seed); "tanh" squashes it to (-1, 1)
            as det-MEDIRL did.
        spectral_norm: divide every linear layer's weight by its largest singular value, estimated by
            power iteration (`irl.spectral_norm`). The estimate's vectors are buffers: a training forward
            pass takes one more iteration, an eval forward pass uses them as they are, so a copy in eval
            mode with the same state dict computes what the original does in eval mode.
    """

    def __init__(
        self,
        obs_dim: int,
        hidden_sizes: Sequence[int] = (128, 128),
        output: Literal["linear", "tanh"] = "linear",
        spectral_norm: bool = False,
    ) -> None:
        super().__init__()
        if output not in ("linear", "tanh"):
            raise ValueError(f"output must be 'linear' or 'tanh', got {output!r}")
        self.output = output
        self.obs_dim = obs_dim
        self.net = make_mlp(obs_dim, hidden_sizes, 1)
        if spectral_norm:
            for index, layer in enumerate(self.net):
                if isinstance(layer, nn.Linear):
                    self.net[index] = spectral_normalised(layer)

    @classmethod
    def from_config(cls, obs_dim: int, cfg: IRLConfig) -> RewardNet:
        """The reward net `irl.*` describes: every copy of a run's reward net is built by this."""
        return cls(obs_dim, cfg.hidden_sizes, cfg.output, cfg.spectral_norm)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Reward of each state.

        Args:
            obs: (B, F') float32, F' >= F (the first F columns are read).

        Returns:
            (B,) float32 rewards.
        """
        reward = self.net(obs[:, : self.obs_dim]).squeeze(-1)
        return torch.tanh(reward) if self.output == "tanh" else reward


class ShapedRewardNet(nn.Module):
    """AIRL's discriminator logit on a transition, f(s, s') = g(s') + gamma h(s') - h(s) (Fu et al. 2018):
    a state-only reward g and a shaping potential h, two MLPs of the same widths.

    Args:
        obs_dim, hidden_sizes, output, spectral_norm: as `RewardNet`, for both nets (h's head is linear).
        gamma: the discount of the shaping term, SAC's (`sac.gamma`), so that sum_t gamma^t (gamma h(s_{t+1})
            - h(s_t)) telescopes to -h(s_0) over an episode that runs on for ever.
    """

    def __init__(
        self,
        obs_dim: int,
        hidden_sizes: Sequence[int],
        output: Literal["linear", "tanh"],
        spectral_norm: bool,
        gamma: float,
    ) -> None:
        super().__init__()
        self.g = RewardNet(obs_dim, hidden_sizes, output, spectral_norm)
        self.h = RewardNet(obs_dim, hidden_sizes, "linear", spectral_norm)
        self.gamma = gamma

    @classmethod
    def from_config(cls, obs_dim: int, cfg: IRLConfig, gamma: float) -> ShapedRewardNet:
        """The shaped net `irl.*` describes, with SAC's discount `gamma`."""
        return cls(obs_dim, cfg.hidden_sizes, cfg.output, cfg.spectral_norm, gamma)

    def forward(self, obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        """f(s, s') of each transition.

        Args:
            obs: (B, F) float32 states s.
            next_obs: (B, F) float32 next states s'.

        Returns:
            (B,) float32 logits.
        """
        return self.g(next_obs) + self.gamma * self.h(next_obs) - self.h(obs)
