"""Twin Q networks Q_1(s, a), Q_2(s, a) of SAC (clipped double Q, Fujimoto et al. 2018); no ray."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from distributed_irl.features.neighbours import ObservationLayout
from distributed_irl.nets.encoder import make_encoder
from distributed_irl.nets.mlp import make_mlp


class TwinQ(nn.Module):
    """Two independent MLP critics on the concatenation [obs, action].

    Two networks, not one batched one: stacking Q_1 and Q_2 into (2, in, out) weights and
    `torch.baddbmm` per layer measured slower on CPU (60 against 64 SAC updates/s in fp32, 98 against
    106 under bf16) than two plain matmuls.

    With a neighbour observation each network has an encoder of its own (`nets.encoder`), of the policy's form,
    and the MLP reads its output beside the action.

    Args:
        obs: observation features F, or the observation's layout (`CrowdCore.layout`).
        action_dim: action dimensions A (normalised actions in [-1, 1]).
        hidden_sizes: hidden widths of each Q network (ReLU).
        encoder_sizes: the neighbour embedding's layers (`sac.encoder_sizes`), where there is an encoder.
    """

    def __init__(
        self,
        obs: int | ObservationLayout,
        action_dim: int,
        hidden_sizes: Sequence[int],
        encoder_sizes: Sequence[int] = (64, 64),
    ) -> None:
        super().__init__()
        self.encoder1, width = make_encoder(obs, encoder_sizes)
        self.encoder2, _ = make_encoder(obs, encoder_sizes)
        self.q1 = make_mlp(width + action_dim, hidden_sizes, 1)
        self.q2 = make_mlp(width + action_dim, hidden_sizes, 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both Q values.

        Args:
            obs: (B, F) float32.
            action: (B, A) float32 in [-1, 1].

        Returns:
            (q1, q2), each (B,) float32.
        """
        q1 = self.q1(torch.cat([self.encoder1(obs), action], dim=-1))
        q2 = self.q2(torch.cat([self.encoder2(obs), action], dim=-1))
        return q1.squeeze(-1), q2.squeeze(-1)
