"""Tanh-squashed Gaussian policy of SAC in the normalised action space [-1, 1]; no ray.

The log-density of a = tanh(u), u ~ N(mean, std), is the change of variables (Appendix C of
Haarnoja et al. 2018a, arXiv 1801.01290, Eq. 21):

    log pi(a|s) = sum_i [ log N(u_i; mean_i, std_i) - log(1 - tanh(u_i)^2) ],

with log(1 - tanh(u)^2) written as 2 * (log 2 - u - softplus(-2u)), which stays finite where
tanh(u) rounds to +-1. No action scale is applied: the env maps [-1, 1] to physical units.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from distributed_irl.config import SACConfig
from distributed_irl.envs.simulator import CrowdCore, CrowdState
from distributed_irl.features.neighbours import ObservationLayout
from distributed_irl.nets.encoder import make_encoder
from distributed_irl.nets.mlp import make_mlp

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
_LOG_2 = math.log(2.0)
ACTION_CLIP = 1.0 - 1e-6
"""Given actions are clipped to +-ACTION_CLIP before atanh in `tanh_gaussian_log_prob`."""


def _log_tanh_jacobian(u: torch.Tensor) -> torch.Tensor:
    """log(1 - tanh(u)^2) elementwise, in the stable form 2 * (log 2 - u - softplus(-2u))."""
    return 2.0 * (_LOG_2 - u - F.softplus(-2.0 * u))


def tanh_gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """(B,) log pi(a|s) of given actions (B, A) under the policy's pre-squash Gaussian (mean, log_std), each
    (B, A): summed over action dims, tanh Jacobian included, the action clipped to +-ACTION_CLIP before atanh."""
    u = torch.atanh(action.clamp(-ACTION_CLIP, ACTION_CLIP))
    z = (u - mean) * torch.exp(-log_std)
    return (-0.5 * z.square() - log_std - _LOG_SQRT_2PI - _log_tanh_jacobian(u)).sum(-1)


class TanhGaussianPolicy(nn.Module):
    """pi(a|s): an MLP gives mean and log std of u; the action is tanh(u).

    Args:
        obs: observation features F, or the observation's layout (`CrowdCore.layout`): with neighbours, the MLP
            reads what a `NeighbourEncoder` makes of them (`nets.encoder`).
        action_dim: action dimensions A.
        hidden_sizes: hidden widths of the MLP (ReLU).
        log_std_min: lower clamp of log std.
        log_std_max: upper clamp of log std.
        encoder_sizes: the neighbour embedding's layers (`sac.encoder_sizes`), where there is an encoder.
    """

    def __init__(
        self,
        obs: int | ObservationLayout,
        action_dim: int,
        hidden_sizes: Sequence[int],
        log_std_min: float,
        log_std_max: float,
        encoder_sizes: Sequence[int] = (64, 64),
    ) -> None:
        super().__init__()
        self.action_dim = action_dim
        self.log_std_min = log_std_min
        self.log_std_max = log_std_max
        self.encoder, width = make_encoder(obs, encoder_sizes)
        self.net = make_mlp(width, hidden_sizes, 2 * action_dim)

    @classmethod
    def from_config(cls, obs: int | ObservationLayout, cfg: SACConfig, action_dim: int = 2) -> TanhGaussianPolicy:
        """The policy `cfg` (`sac.*`) describes, for observations `obs`."""
        return cls(obs, action_dim, cfg.hidden_sizes, cfg.log_std_min, cfg.log_std_max, cfg.encoder_sizes)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Parameters of the pre-squash Gaussian.

        Args:
            obs: (B, F) float32.

        Returns:
            (mean, log_std), each (B, A) float32; log_std clamped to [log_std_min, log_std_max].
        """
        mean, log_std = self.net(self.encoder(obs)).chunk(2, dim=-1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)

    def sample(
        self, obs: torch.Tensor, generator: torch.Generator | None = None, noise: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised sample a = tanh(mean + std * eps) and its log-density.

        Gradients flow into the policy through both outputs.

        Args:
            obs: (B, F) float32.
            generator: source of eps (on obs's device); None uses torch's global generator.
            noise: eps itself, (B, A) float32 standard normal, drawn by the caller (the SAC update draws it
                before its compiled losses, which take no generator); `generator` is then unused.

        Returns:
            action: (B, A) float32 in [-1, 1].
            log_prob: (B,) float32 log pi(a|s), summed over action dims, tanh Jacobian included.
        """
        mean, log_std = self(obs)
        eps = noise
        if eps is None:
            eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
        u = mean + log_std.exp() * eps
        log_prob = (-0.5 * eps.square() - log_std - _LOG_SQRT_2PI - _log_tanh_jacobian(u)).sum(-1)
        return torch.tanh(u), log_prob

    def log_prob(self, obs: torch.Tensor, action: torch.Tensor, obs_index: torch.Tensor | None = None) -> torch.Tensor:
        """Log-density of given actions, e.g. stored ones re-scored by the IRL reward learner.

        The action is clipped to +-ACTION_CLIP before atanh, so saturated actions get a large but
        finite density. Call under `torch.no_grad()` when no gradient into the policy is wanted.

        Args:
            obs: (B, F) float32, or (U, F) distinct states when `obs_index` is given.
            action: (B, A) float32 in [-1, 1].
            obs_index: (B,) int64, the state of each action among `obs` (the net then runs on U states).

        Returns:
            (B,) float32 log pi(a|s), summed over action dims, tanh Jacobian included.
        """
        mean, log_std = self(obs)
        if obs_index is not None:
            mean, log_std = mean[obs_index], log_std[obs_index]
        return tanh_gaussian_log_prob(mean, log_std, action)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """Evaluation action tanh(mean), not the raw mean of the authors' evaluation code (docs/paper_notes.md).

        Args:
            obs: (B, F) float32.

        Returns:
            (B, A) float32 in [-1, 1].
        """
        mean, _ = self(obs)
        return torch.tanh(mean)


def episode_actor(core: CrowdCore, policy: TanhGaussianPolicy | None) -> Callable[[np.ndarray, CrowdState], np.ndarray]:
    """What acts in an evaluated episode: the policy's mean action, or (None) the ground-truth tracker."""
    if policy is None:
        return lambda obs, state: core.ground_truth_action(state)

    def act(obs: np.ndarray, state: CrowdState) -> np.ndarray:
        with torch.no_grad():
            return policy.deterministic(torch.as_tensor(obs)).numpy()

    return act
