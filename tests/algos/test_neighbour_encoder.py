"""The neighbour encoder: invariant to the neighbours' order, blind to padding, and the nets' shapes of both
observations; the reward reads the risk features of either."""

from __future__ import annotations

import numpy as np
import torch

from distributed_irl.config import SACConfig
from distributed_irl.features.neighbours import NEIGHBOUR_DIM, OWN_DIM, ObservationLayout
from distributed_irl.nets.critic import TwinQ
from distributed_irl.nets.encoder import NeighbourEncoder
from distributed_irl.nets.policy import TanhGaussianPolicy
from distributed_irl.nets.reward import RewardNet

LAYOUT = ObservationLayout(risk_dim=10, num_neighbours=4)


def observations(num: int, present: np.ndarray, seed: int = 0) -> torch.Tensor:
    """(num, LAYOUT.dim): random risk bits and own state, neighbours present where `present` (num, k) says."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(num, LAYOUT.dim)).astype(np.float32)
    obs[:, : LAYOUT.risk_dim] = rng.random((num, LAYOUT.risk_dim)) < 0.3
    block = obs[:, LAYOUT.risk_dim + OWN_DIM :].reshape(num, LAYOUT.num_neighbours, NEIGHBOUR_DIM)
    block[..., -1] = present
    block[~present.astype(bool)] = 0.0
    return torch.from_numpy(obs)


def permuted(obs: torch.Tensor, order: list[int]) -> torch.Tensor:
    """The same observations with the neighbours in another order."""
    head = obs[:, : LAYOUT.risk_dim + OWN_DIM]
    block = obs[:, LAYOUT.risk_dim + OWN_DIM :].reshape(len(obs), LAYOUT.num_neighbours, NEIGHBOUR_DIM)
    return torch.cat([head, block[:, order].reshape(len(obs), -1)], dim=1)


def test_the_encoder_is_invariant_to_the_neighbours_order() -> None:
    torch.manual_seed(0)
    encoder = NeighbourEncoder(LAYOUT, (16, 16))
    present = np.array([[1, 1, 1, 1], [1, 0, 1, 0], [0, 0, 0, 1]], np.float32)
    obs = observations(3, present)
    out = encoder(obs)
    assert out.shape == (3, OWN_DIM + 16) and torch.all(torch.isfinite(out))
    torch.testing.assert_close(encoder(permuted(obs, [2, 0, 3, 1])), out, rtol=1e-6, atol=1e-6)
    policy = TanhGaussianPolicy(LAYOUT, 2, (32,), -20.0, 2.0, (16, 16))
    torch.testing.assert_close(policy.deterministic(permuted(obs, [3, 2, 1, 0])), policy.deterministic(obs))


def test_padding_takes_no_part_and_nobody_present_pools_to_zero() -> None:
    torch.manual_seed(0)
    encoder = NeighbourEncoder(LAYOUT, (8,))
    present = np.array([[1, 0, 0, 0], [0, 0, 0, 0]], np.float32)
    obs = observations(2, present)
    alone = obs.clone()
    alone[0, LAYOUT.risk_dim + OWN_DIM + NEIGHBOUR_DIM :] = 0.0  # already padding: nothing changes
    torch.testing.assert_close(encoder(alone), encoder(obs))
    # The pool of one present neighbour is its own embedding; of nobody, zeros after the own state.
    out = encoder(obs)
    own = obs[:, LAYOUT.risk_dim : LAYOUT.risk_dim + OWN_DIM]
    first = obs[0, LAYOUT.risk_dim + OWN_DIM : LAYOUT.risk_dim + OWN_DIM + NEIGHBOUR_DIM - 1]
    torch.testing.assert_close(out[:, :OWN_DIM], own)
    torch.testing.assert_close(out[0, OWN_DIM:], encoder.embed(torch.cat([own[0], first])))
    assert torch.all(out[1, OWN_DIM:] == 0.0)
    # Only the neighbour block and the own state count: the risk features are not read.
    changed = obs.clone()
    changed[:, : LAYOUT.risk_dim] = 1.0 - changed[:, : LAYOUT.risk_dim]
    torch.testing.assert_close(encoder(changed), out)


def test_the_critics_encode_each_and_the_reward_reads_the_risk_features() -> None:
    torch.manual_seed(0)
    cfg = SACConfig(hidden_sizes=(32,), encoder_sizes=(16,))
    critic = TwinQ(LAYOUT, 2, cfg.hidden_sizes, cfg.encoder_sizes)
    assert critic.encoder1 is not critic.encoder2
    obs = observations(5, np.ones((5, 4), np.float32))
    q1, q2 = critic(obs, torch.zeros(5, 2))
    assert q1.shape == q2.shape == (5,) and not torch.equal(q1, q2)
    q1_permuted, _ = critic(permuted(obs, [1, 0, 3, 2]), torch.zeros(5, 2))
    torch.testing.assert_close(q1_permuted, q1, rtol=1e-6, atol=1e-6)
    reward = RewardNet(LAYOUT.risk_dim, (8,))
    torch.testing.assert_close(reward(obs), reward(obs[:, : LAYOUT.risk_dim]), rtol=0, atol=0)
    # With the risk features alone the nets are plain MLPs, their state dicts those of the paper's nets.
    plain = TanhGaussianPolicy(ObservationLayout(10), 2, (32,), -20.0, 2.0)
    assert list(plain.state_dict()) == list(TanhGaussianPolicy(10, 2, (32,), -20.0, 2.0).state_dict())
    assert [name.split(".")[0] for name in TwinQ(10, 2, (32,)).state_dict()] == ["q1"] * 4 + ["q2"] * 4


def test_with_the_risk_features_the_encoder_passes_them_on_in_front() -> None:
    torch.manual_seed(0)
    both = ObservationLayout(LAYOUT.risk_dim, LAYOUT.num_neighbours, with_risk=True)
    encoder = NeighbourEncoder(both, (8,))
    obs = observations(3, np.ones((3, 4), np.float32))
    out = encoder(obs)
    assert encoder.out_dim == LAYOUT.risk_dim + OWN_DIM + 8 == out.shape[1]
    torch.testing.assert_close(out[:, : LAYOUT.risk_dim], obs[:, : LAYOUT.risk_dim])
    alone = NeighbourEncoder(LAYOUT, (8,))
    alone.load_state_dict(encoder.state_dict())  # the same weights: the rest is the neighbours' encoding
    torch.testing.assert_close(out[:, LAYOUT.risk_dim :], alone(obs))
    assert ObservationLayout.of("risk_and_neighbours", 4, 10) == both and ObservationLayout.of("risk", 4, 10).dim == 10
