"""State-only learned reward R_theta(s) of ReplayIRL (no action, no shaping term); no ray."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn

from distributed_irl.nets.mlp import make_mlp


class RewardNet(nn.Module):
    """MLP reward of the observation alone (no action, no shaping term).

    Args:
        obs_dim: observation features F.
        hidden_sizes: hidden widths (ReLU); the paper's (128, 128).
        output: "linear" leaves the reward unbounded (the seed); "tanh" squashes it to (-1, 1)
            as det-MEDIRL did.
    """

    def __init__(
        self, obs_dim: int, hidden_sizes: Sequence[int] = (128, 128), output: Literal["linear", "tanh"] = "linear"
    ) -> None:
        super().__init__()
        if output not in ("linear", "tanh"):
            raise ValueError(f"output must be 'linear' or 'tanh', got {output!r}")
        self.output = output
        self.net = make_mlp(obs_dim, hidden_sizes, 1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Reward of each state.

        Args:
            obs: (B, F) float32.

        Returns:
            (B,) float32 rewards.
        """
        reward = self.net(obs).squeeze(-1)
        return torch.tanh(reward) if self.output == "tanh" else reward
