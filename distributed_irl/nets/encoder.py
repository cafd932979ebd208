"""What the policy and each Q network make of the observation before their hidden layers; no ray.

With the risk features (`env.observation: risk`) nothing: the MLP reads them as they are. With the
neighbour observation, `NeighbourEncoder` pools the k neighbours by attention, as SARL does (Chen et
al. 2019, "Crowd-Robot Interaction", arXiv 1809.08835): each neighbour, beside the agent's own
state, is embedded by an MLP; a score of each embedding beside their mean weights it (a softmax over
the present neighbours); the weighted sum, after the own state, is what the hidden layers read. It
is invariant to the neighbours' order, and the padding takes no part in it.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from distributed_irl.features.neighbours import ABSENT_SCORE, NEIGHBOUR_DIM, OWN_DIM, ObservationLayout


class NeighbourEncoder(nn.Module):
    """Observation (B, layout.dim) -> (B, OWN_DIM + encoder_sizes[-1]): the own state, then the pooled neighbours;
    with `layout.with_risk`, the risk features in front of them.

    Args:
        layout: the observation's columns; reads the neighbour block (and with `with_risk` the risk features).
        encoder_sizes: the per-neighbour embedding's layers (ReLU after each), the last its width H.
    """

    def __init__(self, layout: ObservationLayout, encoder_sizes: Sequence[int]) -> None:
        super().__init__()
        self.start = layout.risk_dim
        self.num_neighbours = layout.num_neighbours
        self.with_risk = layout.with_risk
        layers: list[nn.Module] = []
        width = OWN_DIM + NEIGHBOUR_DIM - 1  # the own state beside each neighbour's values, not its presence bit
        for size in encoder_sizes:
            layers += [nn.Linear(width, size), nn.ReLU()]
            width = size
        self.embed = nn.Sequential(*layers)
        self.score = nn.Sequential(nn.Linear(2 * width, width), nn.ReLU(), nn.Linear(width, 1))
        self.out_dim = (layout.risk_dim if layout.with_risk else 0) + OWN_DIM + width

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        own = obs[:, self.start : self.start + OWN_DIM]
        neighbours = obs[:, self.start + OWN_DIM :].reshape(len(obs), self.num_neighbours, NEIGHBOUR_DIM)
        present = neighbours[..., -1:]  # (B, k, 1), 1 or 0
        pairs = torch.cat([own.unsqueeze(1).expand(-1, self.num_neighbours, -1), neighbours[..., :-1]], dim=-1)
        embedding = self.embed(pairs)  # (B, k, H)
        count = present.sum(1).clamp(min=1.0)
        mean = (embedding * present).sum(1, keepdim=True) / count.unsqueeze(1)
        score = self.score(torch.cat([embedding, mean.expand_as(embedding)], dim=-1))
        score = torch.where(present > 0, score, torch.full_like(score, ABSENT_SCORE))
        weight = torch.softmax(score, dim=1) * present  # nobody present: all weights 0, the pool 0
        pooled = torch.cat([own, (weight * embedding).sum(1)], dim=-1)
        return torch.cat([obs[:, : self.start], pooled], dim=-1) if self.with_risk else pooled


def make_encoder(obs: int | ObservationLayout, encoder_sizes: Sequence[int]) -> tuple[nn.Module, int]:
    """The encoder of an observation and its output width: a `NeighbourEncoder` for a layout with neighbours,
    else the identity (an int: a plain vector of that many features)."""
    if isinstance(obs, ObservationLayout) and obs.num_neighbours:
        encoder = NeighbourEncoder(obs, encoder_sizes)
        return encoder, encoder.out_dim
    return nn.Identity(), obs.dim if isinstance(obs, ObservationLayout) else obs
