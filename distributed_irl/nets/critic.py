"""Twin Q networks Q_1(s, a), Q_2(s, a) of SAC (clipped double Q, Fujimoto et al. 2018); no ray."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from distributed_irl.nets.mlp import make_mlp


class TwinQ(nn.Module):
    """Two independent MLP critics on the concatenation [obs, action].

    Two networks, not one batched one: stacking Q_1 and Q_2 into (2, in, out) weights and
    `torch.baddbmm` per layer measured slower on CPU (60 against 64 SAC updates/s in fp32, 98 against
    106 under bf16) than two plain matmuls.

    Args:
        obs_dim: observation features F.
        action_dim: action dimensions A (normalised actions in [-1, 1]).
        hidden_sizes: hidden widths of each Q network (ReLU).
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__()
        self.q1 = make_mlp(obs_dim + action_dim, hidden_sizes, 1)
        self.q2 = make_mlp(obs_dim + action_dim, hidden_sizes, 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both Q values.

        Args:
            obs: (B, F) float32.
            action: (B, A) float32 in [-1, 1].

        Returns:
            (q1, q2), each (B,) float32.
        """
        x = torch.cat([obs, action], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)
