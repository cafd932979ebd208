"""SAC losses, networks and learner: analytic values on tiny inputs, invariants, and a toy learning run."""

from __future__ import annotations

import copy
import dataclasses
import math
import warnings
from collections.abc import Iterator

import numpy as np
import pytest
import torch
from torch import nn

from distributed_irl.algos import sac as sac_module
from distributed_irl.algos.sac import (
    SAC,
    _frozen,
    actor_loss,
    alpha_loss,
    critic_loss,
    polyak_update,
    td_target,
    to_tensor_batch,
)
from distributed_irl.config import SACConfig
from distributed_irl.nets import RewardNet, TanhGaussianPolicy, TwinQ
from distributed_irl.types import TransitionBatch

TINY = SACConfig(hidden_sizes=(16, 16), batch_size=32)


@pytest.fixture(autouse=True)
def _single_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _random_batch(rng: np.random.Generator, size: int, obs_dim: int, action_dim: int = 2) -> TransitionBatch:
    zeros = np.zeros(size, np.int64)
    return TransitionBatch(
        obs=rng.standard_normal((size, obs_dim), dtype=np.float32),
        action=rng.uniform(-1, 1, (size, action_dim)).astype(np.float32),
        reward=rng.standard_normal(size, dtype=np.float32),
        next_obs=rng.standard_normal((size, obs_dim), dtype=np.float32),
        terminated=rng.random(size) < 0.2,
        truncated=rng.random(size) < 0.2,
        step=zeros,
        episode_id=zeros,
        policy_version=zeros,
        behaviour_log_prob=np.zeros(size, np.float32),
        collided=np.zeros(size, bool),
    )


def _set_constant_output(net: nn.Sequential, bias: list[float]) -> None:
    """Zero the last layer's weights so `net` outputs `bias` for every input."""
    with torch.no_grad():
        net[-1].weight.zero_()
        net[-1].bias.copy_(torch.tensor(bias))


# --------------------------------------------------------------------------- nets


def test_net_shapes_and_tanh_reward_bounds() -> None:
    torch.manual_seed(0)
    obs, action = torch.randn(5, 7), torch.rand(5, 2) * 2 - 1
    q1, q2 = TwinQ(7, 2, (8,))(obs, action)
    assert q1.shape == q2.shape == (5,)
    assert not torch.equal(q1, q2)  # independent networks
    assert RewardNet(7, (8, 8))(obs).shape == (5,)
    reward = RewardNet(7, (8,), output="tanh")(100 * obs)
    assert reward.shape == (5,) and reward.abs().max() <= 1.0
    with pytest.raises(ValueError):
        RewardNet(7, output="relu")  # type: ignore[arg-type]


def test_log_std_is_clamped() -> None:
    policy = TanhGaussianPolicy(3, 2, (4,), log_std_min=-5.0, log_std_max=2.0)
    _set_constant_output(policy.net, [0.0, 0.0, 10.0, -10.0])
    _, log_std = policy(torch.zeros(1, 3))
    assert log_std.tolist() == [[2.0, -5.0]]


def test_log_prob_matches_change_of_variables() -> None:
    torch.manual_seed(0)
    policy = TanhGaussianPolicy(4, 2, (16,), -20.0, 2.0)
    obs = torch.randn(64, 4)
    action = torch.rand(64, 2) * 1.98 - 0.99
    mean, log_std = policy(obs)
    u = torch.atanh(action)
    expected = (torch.distributions.Normal(mean, log_std.exp()).log_prob(u) - torch.log(1 - action**2)).sum(-1)
    squashed = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean, log_std.exp()), [torch.distributions.TanhTransform()]
    )
    with torch.no_grad():
        got = policy.log_prob(obs, action)
    torch.testing.assert_close(got, expected, atol=1e-4, rtol=0)
    torch.testing.assert_close(got, squashed.log_prob(action).sum(-1), atol=1e-4, rtol=0)


@pytest.mark.parametrize(("mean", "log_std"), [(0.0, 0.0), (1.5, -1.0), (-0.5, 0.5), (0.3, -3.0)])
def test_squashed_density_integrates_to_one(mean: float, log_std: float) -> None:
    policy = TanhGaussianPolicy(1, 1, (4,), -20.0, 2.0).double()
    _set_constant_output(policy.net, [mean, log_std])
    grid = torch.linspace(-1 + 1e-6, 1 - 1e-6, 400_001, dtype=torch.float64)
    with torch.no_grad():
        density = policy.log_prob(torch.zeros(len(grid), 1, dtype=torch.float64), grid[:, None]).exp()
    assert torch.trapezoid(density, grid).item() == pytest.approx(1.0, abs=1e-3)
    # and the sampler draws from that density: its mean action matches the integral of a * p(a)
    with torch.no_grad():
        action, _ = policy.sample(torch.zeros(200_000, 1, dtype=torch.float64), torch.Generator().manual_seed(0))
    assert action.mean().item() == pytest.approx(torch.trapezoid(grid * density, grid).item(), abs=5e-3)


def test_log_prob_of_sampled_action_matches_sample() -> None:
    torch.manual_seed(1)
    policy = TanhGaussianPolicy(4, 2, (16, 16), -20.0, 2.0)
    obs = torch.randn(2000, 4)
    with torch.no_grad():
        action, log_prob = policy.sample(obs, torch.Generator().manual_seed(3))
        rescored = policy.log_prob(obs, action)
    away = (action.abs() < 0.99).all(-1)
    assert away.sum() > 1000
    torch.testing.assert_close(rescored[away], log_prob[away], atol=1e-3, rtol=0)
    assert torch.isfinite(rescored).all()


def test_deterministic_action_is_tanh_of_mean() -> None:
    policy = TanhGaussianPolicy(3, 2, (4,), -20.0, 2.0)
    _set_constant_output(policy.net, [3.0, -0.5, 0.0, 0.0])
    action = policy.deterministic(torch.zeros(2, 3))
    torch.testing.assert_close(action, torch.tensor([[math.tanh(3.0), math.tanh(-0.5)]] * 2))


# --------------------------------------------------------------------------- losses


def test_polyak_update_matches_formula() -> None:
    target, source = nn.Linear(2, 2), nn.Linear(2, 2)
    with torch.no_grad():
        target.weight.copy_(torch.tensor([[1.0, 2.0], [3.0, 4.0]]))
        target.bias.copy_(torch.tensor([0.0, -1.0]))
        source.weight.copy_(torch.tensor([[5.0, 6.0], [7.0, 8.0]]))
        source.bias.copy_(torch.tensor([10.0, 1.0]))
    polyak_update(target, source, tau=0.25)
    # (1 - tau) * target + tau * source, by hand
    torch.testing.assert_close(target.weight, torch.tensor([[2.0, 3.0], [4.0, 5.0]]))
    torch.testing.assert_close(target.bias, torch.tensor([2.5, -0.5]))
    assert source.weight[0, 0].item() == 5.0  # the source is only read
    polyak_update(target, source, tau=1.0)
    assert torch.equal(target.weight, source.weight) and torch.equal(target.bias, source.bias)


def test_td_target_stops_bootstrapping_only_when_terminated() -> None:
    policy = TanhGaussianPolicy(2, 2, (8,), -20.0, 2.0)
    q_target = TwinQ(2, 2, (8,))
    _set_constant_output(q_target.q1, [3.0])
    _set_constant_output(q_target.q2, [5.0])  # min(Q1, Q2) = 3 for every (s', a')
    zeros = torch.zeros(3, dtype=torch.int64)
    batch = TransitionBatch(
        obs=torch.zeros(3, 2),
        action=torch.zeros(3, 2),
        reward=torch.tensor([1.0, 2.0, -1.0]),
        next_obs=torch.tensor([[0.1, 0.2], [0.3, -0.4], [1.0, 0.5]]),
        terminated=torch.tensor([False, True, False]),
        truncated=torch.tensor([False, False, True]),
        step=zeros,
        episode_id=zeros,
        policy_version=zeros,
        behaviour_log_prob=torch.zeros(3),
        collided=torch.zeros(3, dtype=torch.bool),
    )
    y = td_target(q_target, policy, batch, gamma=0.9, alpha=0.0)
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.9 * 3.0, 2.0, -1.0 + 0.9 * 3.0]))

    # with a temperature, the entropy bonus -alpha * log pi(a'|s') joins the bootstrapped value
    y = td_target(q_target, policy, batch, gamma=0.9, alpha=0.5, generator=torch.Generator().manual_seed(7))
    with torch.no_grad():
        _, next_log_prob = policy.sample(batch.next_obs, torch.Generator().manual_seed(7))
    expected = batch.reward + 0.9 * torch.tensor([1.0, 0.0, 1.0]) * (3.0 - 0.5 * next_log_prob)
    torch.testing.assert_close(y, expected)
    assert not y.requires_grad

    # critic loss with Q_1 = Q_2 = 0: sum_i 0.5 * mean((0 - y)^2) = mean(y^2)
    q = TwinQ(2, 2, (8,))
    _set_constant_output(q.q1, [0.0])
    _set_constant_output(q.q2, [0.0])
    loss, metrics = critic_loss(q, q_target, policy, batch, gamma=0.9, alpha=0.0)
    assert loss.item() == pytest.approx((3.7**2 + 2.0**2 + 1.7**2) / 3, rel=1e-6)
    assert metrics["q_target_mean"] == pytest.approx((3.7 + 2.0 + 1.7) / 3, rel=1e-6)


def test_critic_step_leaves_actor_unchanged(rng: np.random.Generator) -> None:
    sac = SAC(5, 2, TINY, seed=0)
    policy_before = copy.deepcopy(sac.policy.state_dict())
    q_before = copy.deepcopy(sac.q.state_dict())
    batch = to_tensor_batch(_random_batch(rng, 32, 5))
    loss, _ = critic_loss(sac.q, sac.q_target, sac.policy, batch, 0.99, 1.0, sac.generator)
    sac.q_optimizer.zero_grad()
    loss.backward()
    sac.q_optimizer.step()
    assert all(p.grad is None for p in sac.policy.parameters())
    for name, value in sac.policy.state_dict().items():
        assert torch.equal(value, policy_before[name]), name
    assert any(not torch.equal(v, q_before[k]) for k, v in sac.q.state_dict().items())


def test_actor_step_puts_no_gradient_in_the_critic(rng: np.random.Generator) -> None:
    sac = SAC(5, 2, TINY, seed=0)
    batch = to_tensor_batch(_random_batch(rng, 32, 5))
    with _frozen(sac.q):
        loss, log_prob, metrics = actor_loss(sac.policy, sac.q, batch, 0.5, sac.generator)
        loss.backward()
    assert all(p.grad is None for p in sac.q.parameters())
    assert all(p.requires_grad for p in sac.q.parameters())  # restored after the block
    assert all(p.grad is not None for p in sac.policy.parameters())
    assert log_prob.shape == (32,) and not log_prob.requires_grad
    assert metrics["log_prob_mean"] == pytest.approx(log_prob.mean().item())
    assert metrics["entropy"] == pytest.approx(-log_prob.mean().item())


@pytest.mark.parametrize(("log_prob", "alpha_grows"), [(3.0, True), (0.0, False)])
def test_alpha_loss_gradient_sign(log_prob: float, alpha_grows: bool) -> None:
    # entropy -log_prob = -3 is below the target -2, so alpha must grow; entropy 0 is above it
    log_alpha = torch.tensor(0.5, requires_grad=True)
    log_prob_t = torch.full((8,), log_prob, requires_grad=True)
    loss, metrics = alpha_loss(log_alpha, log_prob_t, target_entropy=-2.0)
    assert metrics["alpha_loss"] == pytest.approx(-0.5 * (log_prob - 2.0))
    loss.backward()
    assert log_prob_t.grad is None  # no gradient into the policy's log-probs
    assert log_alpha.grad.item() == pytest.approx(-(log_prob - 2.0))
    with torch.no_grad():
        log_alpha -= 0.1 * log_alpha.grad
    assert (log_alpha.item() > 0.5) == alpha_grows


# --------------------------------------------------------------------------- learner


def test_to_tensor_batch_dtypes(rng: np.random.Generator) -> None:
    batch = to_tensor_batch(_random_batch(rng, 4, 3)._replace(reward=np.arange(4.0)))
    assert [t.dtype for t in batch] == [torch.float32] * 4 + [torch.bool] * 2 + [torch.int64] * 3 + [
        torch.float32,
        torch.bool,
    ]
    assert batch.obs.shape == (4, 3) and batch.reward.tolist() == [0.0, 1.0, 2.0, 3.0]
    assert to_tensor_batch(batch).obs is batch.obs  # tensors of the right dtype pass through


def test_seed_fixes_initialisation_and_leaves_global_rng_alone() -> None:
    torch.manual_seed(123)
    expected_next = torch.rand(1)
    torch.manual_seed(123)
    a, b, c = SAC(5, 2, TINY, seed=4), SAC(5, 2, TINY, seed=4), SAC(5, 2, TINY, seed=5)
    assert torch.equal(torch.rand(1), expected_next)
    for x, y, z in zip(a.policy.parameters(), b.policy.parameters(), c.policy.parameters()):
        assert torch.equal(x, y) and not torch.equal(x, z)
    for x, y in zip(a.q.parameters(), a.q_target.parameters()):
        assert torch.equal(x, y) and not y.requires_grad


def test_update_metrics_and_lr_decay(rng: np.random.Generator) -> None:
    cfg = dataclasses.replace(TINY, initial_alpha=0.2, target_entropy=-1.5, lr_decay=0.9999)
    sac = SAC(5, 2, cfg, seed=0)
    assert sac.alpha == pytest.approx(0.2) and sac.target_entropy == -1.5
    assert SAC(5, 3, TINY, seed=0).target_entropy == -3.0
    batch = _random_batch(rng, 32, 5)
    for i in range(3):
        metrics = sac.update(batch)
        assert metrics["lr"] == pytest.approx(3e-4 * 0.9999**i)
    assert set(metrics) >= {
        "critic_loss",
        "actor_loss",
        "alpha_loss",
        "alpha",
        "q_mean",
        "log_prob_mean",
        "entropy",
        "lr",
    }
    assert all(isinstance(v, float) and math.isfinite(v) for v in metrics.values())
    assert sac.num_updates == 3
    for optimizer in (sac.policy_optimizer, sac.q_optimizer, sac.alpha_optimizer):
        assert optimizer.param_groups[0]["lr"] == pytest.approx(3e-4 * 0.9999**3)
    assert sac.policy_optimizer.param_groups[0]["weight_decay"] == 1e-4
    assert sac.alpha_optimizer.param_groups[0]["weight_decay"] == 0.0
    assert all(p.requires_grad for p in sac.q.parameters())


def test_state_dict_round_trip_continues_identically(rng: np.random.Generator) -> None:
    batches = [_random_batch(rng, 32, 5) for _ in range(6)]
    original = SAC(5, 2, TINY, seed=0)
    for batch in batches[:3]:
        original.update(batch)
    restored = SAC(5, 2, TINY, seed=99)
    restored.load_state_dict(original.state_dict())
    assert restored.num_updates == 3
    for batch in batches[3:]:
        assert original.update(batch) == restored.update(batch)
    theirs = restored.state_dict()
    for key, mine in original.state_dict().items():
        if isinstance(mine, dict) and key.endswith(("policy", "q", "q_target")):
            for name, value in mine.items():
                assert torch.equal(value, theirs[key][name]), (key, name)
    assert torch.equal(original.log_alpha, restored.log_alpha)
    assert torch.equal(original.generator.get_state(), restored.generator.get_state())


def test_policy_average_is_the_running_mean_then_the_exponential_average(rng: np.random.Generator) -> None:
    decay = 0.75  # a running mean for the first 1 / (1 - 0.75) = 4 iterates, then the EMA
    sac = SAC(5, 2, dataclasses.replace(TINY, policy_average=decay), seed=0)
    assert SAC(5, 2, TINY, seed=0).policy_average is None
    iterates = []
    for _ in range(7):
        sac.update(_random_batch(rng, 32, 5))
        iterates.append({k: v.clone() for k, v in sac.policy.state_dict().items()})
    for name, average in sac.policy_average.state_dict().items():
        expected = sum(it[name] for it in iterates[:4]) / 4
        for it in iterates[4:]:
            expected = decay * expected + (1 - decay) * it[name]
        torch.testing.assert_close(average, expected, rtol=1e-5, atol=1e-6)
    assert not any(p.requires_grad for p in sac.policy_average.parameters())
    # The average travels with the checkpoint and goes on identically after a restore.
    restored = SAC(5, 2, dataclasses.replace(TINY, policy_average=decay), seed=3)
    restored.load_state_dict(sac.state_dict())
    batch = _random_batch(rng, 32, 5)
    sac.update(batch)
    restored.update(batch)
    for name, value in sac.policy_average.state_dict().items():
        assert torch.equal(value, restored.policy_average.state_dict()[name])


def test_policy_state_broadcast(rng: np.random.Generator) -> None:
    learner, worker = SAC(5, 2, TINY, seed=0), SAC(5, 2, TINY, seed=1)
    obs = rng.standard_normal((4, 5), dtype=np.float32)
    state = learner.policy_state()
    assert all(isinstance(v, np.ndarray) for v in state.values())
    worker.load_policy_state(state)
    np.testing.assert_array_equal(worker.act(obs, deterministic=True), learner.act(obs, deterministic=True))
    learner.update(_random_batch(rng, 32, 5))
    assert any(not np.array_equal(v, learner.policy_state()[k]) for k, v in state.items())  # a copy, not a view
    action = learner.act(obs, deterministic=False, generator=torch.Generator().manual_seed(0))
    assert action.dtype == np.float32 and action.shape == (4, 2) and np.abs(action).max() <= 1.0


def test_bf16_update_stays_within_its_rounding_of_fp32(rng: np.random.Generator) -> None:
    # The same seed and batches: bf16 autocast moves Q by ~2e-4 of its scale and the mean action by
    # ~3e-3 in 50 updates (measured); the output layers and losses stay float32.
    fp32, bf16 = SAC(80, 2, SACConfig(), seed=0), SAC(80, 2, SACConfig(precision="bf16"), seed=0)
    for _ in range(50):
        batch = _random_batch(rng, 256, 80)
        m32, m16 = fp32.update(batch), bf16.update(batch)
    assert m16["critic_loss"] == pytest.approx(m32["critic_loss"], rel=1e-2)
    assert m16["alpha"] == pytest.approx(m32["alpha"], rel=1e-4)
    t = to_tensor_batch(batch)
    with torch.no_grad():
        q32, q16 = torch.stack(fp32.q(t.obs, t.action)), torch.stack(bf16.q(t.obs, t.action))
        action_gap = (fp32.policy.deterministic(t.obs) - bf16.policy.deterministic(t.obs)).abs().max().item()
    q_gap = ((q32 - q16).abs().max() / q32.abs().max()).item()
    assert 1e-7 < q_gap < 1e-2  # bf16 is in effect, and bounded
    assert 0.0 < action_gap < 0.05
    assert q16.dtype == torch.float32


# --------------------------------------------------------------------------- learning

_HORIZON = 15
_STEP = 0.25  # metres of movement per unit action


def _point_return(act, rng: np.random.Generator, num_episodes: int) -> float:
    """Mean return of a 2-D point that moves by 0.25 * action and is paid -|position| each step."""
    pos = rng.uniform(-1, 1, (num_episodes, 2)).astype(np.float32)
    total = np.zeros(num_episodes)
    for _ in range(_HORIZON):
        pos = np.clip(pos + _STEP * act(pos), -2, 2).astype(np.float32)
        total -= np.linalg.norm(pos, axis=1)
    return float(total.mean())


def _train_point(
    seed: int, num_iterations: int = 350, num_envs: int = 8, num_random: int = 50, precision: str = "fp32"
) -> SAC:
    cfg = SACConfig(
        hidden_sizes=(32, 32),
        batch_size=64,
        lr=3e-3,
        lr_decay=1.0,
        weight_decay=0.0,
        gamma=0.9,
        tau=0.02,
        precision=precision,
    )
    sac = SAC(2, 2, cfg, seed)
    rng = np.random.default_rng(seed)
    noise = torch.Generator().manual_seed(seed)
    capacity = num_envs * num_iterations
    obs, next_obs, action = (np.zeros((capacity, 2), np.float32) for _ in range(3))
    reward, truncated = np.zeros(capacity, np.float32), np.zeros(capacity, bool)
    pos, t, size = rng.uniform(-1, 1, (num_envs, 2)).astype(np.float32), 0, 0
    for it in range(num_iterations):
        if it < num_random:
            a = rng.uniform(-1, 1, (num_envs, 2)).astype(np.float32)
        else:
            a = sac.act(pos, deterministic=False, generator=noise)
        nxt = np.clip(pos + _STEP * a, -2, 2).astype(np.float32)
        t += 1
        rows = slice(size, size + num_envs)
        obs[rows], action[rows], next_obs[rows] = pos, a, nxt
        reward[rows], truncated[rows] = -np.linalg.norm(nxt, axis=1), t == _HORIZON
        size += num_envs
        pos = nxt
        if t == _HORIZON:  # time limit only: never terminated, so every transition bootstraps
            pos, t = rng.uniform(-1, 1, (num_envs, 2)).astype(np.float32), 0
        if it >= num_random:
            i = rng.integers(0, size, cfg.batch_size)
            zeros = np.zeros(cfg.batch_size, np.int64)
            terminated = np.zeros(cfg.batch_size, bool)
            sac.update(
                TransitionBatch(
                    obs[i],
                    action[i],
                    reward[i],
                    next_obs[i],
                    terminated,
                    truncated[i],
                    zeros,
                    zeros,
                    zeros,
                    zeros,
                    terminated,
                )
            )
    return sac


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_sac_learns_to_reach_the_origin(precision: str) -> None:
    # Reference returns on 200 episodes: uniform random -13.1, zero action -11.3, greedy optimum -0.7.
    # Trained for 300 updates (~2 s), seeds 0-5 reach -2.2 to -2.6 (fp32 and bf16 alike).
    uniform = np.random.default_rng(0)
    random_return = _point_return(lambda p: uniform.uniform(-1, 1, p.shape), np.random.default_rng(1000), 200)
    assert random_return < -12.0
    sac = _train_point(seed=0, precision=precision)
    trained_return = _point_return(lambda p: sac.act(p, deterministic=True), np.random.default_rng(1000), 200)
    assert trained_return > -5.0


@pytest.mark.parametrize("native", [True, False, None])
def test_bf16_warns_only_where_the_cpu_would_emulate_it(monkeypatch: pytest.MonkeyPatch, native: bool | None) -> None:
    monkeypatch.setattr(sac_module, "cpu_has_bf16", lambda: native)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        SAC(8, 2, SACConfig(hidden_sizes=(8,), precision="bf16"), seed=0)
        SAC(8, 2, SACConfig(hidden_sizes=(8,)), seed=0)  # fp32 never warns
    expected = ["sac.precision=bf16 on a CPU without AMX or AVX512-BF16"] if native is False else []
    assert [str(w.message).split(":")[0] for w in caught] == expected
