from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from distributed_irl.algos.reward_model import (
    RewardModel,
    absorbing_states,
    feature_rmse,
    relabel_rewards,
    unique_rows,
)
from distributed_irl.config import ExperimentConfig, IRLConfig
from distributed_irl.nets.policy import TanhGaussianPolicy
from distributed_irl.nets.reward import RewardNet
from distributed_irl.objectives.det_medirl import det_medirl_loss
from distributed_irl.objectives.replay_irl import ReplayIRL, expert_log_density, replay_irl_loss
from distributed_irl.types import EpisodeBatch


def episodes(
    lengths: list[int],
    obs: torch.Tensor | None = None,
    terminated: list[bool] | None = None,
    collided: list[bool] | None = None,
) -> EpisodeBatch:
    step = torch.cat([torch.arange(n) for n in lengths])
    episode = torch.cat([torch.full((n,), i) for i, n in enumerate(lengths)])
    total = int(sum(lengths))
    return EpisodeBatch(
        obs=obs if obs is not None else torch.zeros(total, 1),
        action=torch.zeros(total, 2),
        step=step,
        episode=episode,
        num_episodes=len(lengths),
        behaviour_log_prob=torch.zeros(total),
        terminated=torch.tensor(terminated if terminated is not None else [False] * len(lengths)),
        collided=torch.tensor(collided if collided is not None else [False] * len(lengths)),
    )


def softplus(x: float) -> float:
    return math.log1p(math.exp(x))


def _one_hot_states(rng: np.random.Generator, num: int, preferred: float) -> np.ndarray:
    """States with 4 binary features; feature 0 is on with probability `preferred`."""
    obs = (rng.random((num, 4)) < 0.5).astype(np.float32)
    obs[:, 0] = rng.random(num) < preferred
    return obs


def _toy_episodes(
    rng: np.random.Generator, lengths: list[int], preferred: float, log_prob: float = 0.0
) -> EpisodeBatch:
    """Episodes of `_one_hot_states` with random actions and a constant behaviour log-prob."""
    total = sum(lengths)
    return EpisodeBatch(
        obs=_one_hot_states(rng, total, preferred),
        action=rng.uniform(-0.9, 0.9, size=(total, 2)).astype(np.float32),
        step=np.concatenate([np.arange(n) for n in lengths]),
        episode=np.repeat(np.arange(len(lengths)), lengths),
        num_episodes=len(lengths),
        behaviour_log_prob=np.full(total, log_prob, np.float32),
        terminated=np.zeros(len(lengths), bool),
        collided=np.zeros(len(lengths), bool),
    )


def test_expert_log_density_is_the_gaussian_constant() -> None:
    assert expert_log_density(1.0, 1) == -0.5 * math.log(2 * math.pi)
    assert abs(expert_log_density(0.089, 2) - 3.0) < 0.01  # docs/paper_notes.md: about 1.5 per dimension


def test_replay_irl_loss_matches_its_closed_form() -> None:
    gamma, log_pe = 0.9, 1.2
    expert, agent = episodes([2, 1]), episodes([1, 2])
    r_expert = torch.tensor([0.5, -1.0, 2.0])
    r_agent = torch.tensor([0.3, 0.1, -0.4])
    log_pi = torch.tensor([-0.5, 0.2, 1.0])
    loss, metrics = replay_irl_loss(r_expert, expert, r_agent, agent, log_pi, log_pe, gamma, "logit")
    # Expert steps t = 0, 1 | 0; agent steps t = 0 | 0, 1.
    e_logits = [0.5 - log_pe, gamma * -1.0 - log_pe, 2.0 - log_pe]
    a_logits = [0.3 + 0.5, 0.1 - 0.2, gamma * -0.4 - 1.0]
    expected = sum(softplus(-x) for x in e_logits) / 2 + sum(softplus(x) for x in a_logits) / 2
    assert abs(float(loss) - expected) < 1e-6
    assert abs(metrics["discriminator_expert"] - np.mean([1 / (1 + math.exp(-x)) for x in e_logits])) < 1e-6

    # The likelihood variant weighs each step's log-likelihood by gamma^t instead.
    loss2, _ = replay_irl_loss(r_expert, expert, r_agent, agent, log_pi, log_pe, gamma, "likelihood")
    e2 = [(1, 0.5 - log_pe), (gamma, -1.0 - log_pe), (1, 2.0 - log_pe)]
    a2 = [(1, 0.3 + 0.5), (1, 0.1 - 0.2), (gamma, -0.4 - 1.0)]
    expected2 = sum(w * softplus(-x) for w, x in e2) / 2 + sum(w * softplus(x) for w, x in a2) / 2
    assert abs(float(loss2) - expected2) < 1e-6


def test_replay_irl_gradient_raises_expert_and_lowers_replay_rewards() -> None:
    r_expert = torch.zeros(4, requires_grad=True)
    r_agent = torch.zeros(4, requires_grad=True)
    loss, _ = replay_irl_loss(r_expert, episodes([4]), r_agent, episodes([4]), torch.zeros(4), 0.0, 0.99)
    loss.backward()
    assert r_expert.grad is not None and r_agent.grad is not None
    assert torch.all(r_expert.grad < 0)  # descent raises R on expert states
    assert torch.all(r_agent.grad > 0)  # and lowers it on replay states
    # Later steps carry less signal: gamma^t inside the logit.
    assert torch.all(r_expert.grad[1:].abs() < r_expert.grad[:-1].abs())


def test_absorbing_state_adds_one_step_after_each_goal() -> None:
    gamma, log_pe = 0.9, 1.2
    # Expert: one episode of 2 steps that reached its goal, one of 1 step that did not.
    expert = episodes([2, 1], terminated=[True, False])
    agent = episodes([1, 2], terminated=[False, True])
    r_expert, r_agent = torch.tensor([0.5, -1.0, 2.0]), torch.tensor([0.3, 0.1, -0.4])
    log_pi = torch.tensor([-0.5, 0.2, 1.0])
    absorbing = torch.tensor([0.7, -3.0])  # the goal's, the collision's (no episode here ends at one)
    loss, metrics = replay_irl_loss(r_expert, expert, r_agent, agent, log_pi, log_pe, gamma, "logit", absorbing)
    # The absorbing steps come at t = T (2 for the expert, 2 for the agent) with no density term.
    e_logits = [0.5 - log_pe, gamma * -1.0 - log_pe, 2.0 - log_pe, gamma**2 * 0.7]
    a_logits = [0.3 + 0.5, 0.1 - 0.2, gamma * -0.4 - 1.0, gamma**2 * 0.7]
    expected = sum(softplus(-x) for x in e_logits) / 2 + sum(softplus(x) for x in a_logits) / 2
    assert abs(float(loss) - expected) < 1e-6
    assert metrics["reward_absorbing"] == pytest.approx(0.7)
    # Without absorbing states, or with no episode at its goal, nothing is added.
    plain, _ = replay_irl_loss(r_expert, episodes([2, 1]), r_agent, episodes([1, 2]), log_pi, log_pe, gamma)
    none_ended, _ = replay_irl_loss(
        r_expert, episodes([2, 1]), r_agent, episodes([1, 2]), log_pi, log_pe, gamma, "logit", absorbing
    )
    assert float(plain) == pytest.approx(float(none_ended))


def test_an_episode_ended_at_a_collision_gets_the_collision_absorbing_step() -> None:
    gamma = 0.9
    expert = episodes([2], terminated=[True])
    # Agent: one episode at its goal after 1 step, one ended at a collision after 2 steps.
    agent = episodes([1, 2], terminated=[True, True], collided=[False, True])
    r_expert, r_agent = torch.tensor([0.5, -1.0]), torch.tensor([0.3, 0.1, -0.4])
    absorbing = torch.tensor([0.7, -3.0], requires_grad=True)
    loss, metrics = replay_irl_loss(r_expert, expert, r_agent, agent, torch.zeros(3), 0.0, gamma, "logit", absorbing)
    e_logits = [0.5, gamma * -1.0, gamma**2 * 0.7]
    a_logits = [0.3, gamma**1 * 0.7, 0.1, gamma * -0.4, gamma**2 * -3.0]
    expected = sum(softplus(-x) for x in e_logits) / 1 + sum(softplus(x) for x in a_logits) / 2
    assert abs(float(loss.detach()) - expected) < 1e-6
    assert metrics["reward_collision_absorbing"] == pytest.approx(-3.0)
    loss.backward()
    assert absorbing.grad is not None and absorbing.grad[1] > 0  # only replay reaches it: descent lowers it


def test_absorbing_relabel_adds_the_discounted_absorbing_value_of_each_ending() -> None:
    net = RewardNet(3, (4,))
    next_obs = np.eye(3, dtype=np.float32)
    terminated = np.array([False, True, True])
    collided = np.array([False, False, True])
    gamma = 0.99
    with torch.no_grad():
        plain = net(torch.as_tensor(next_obs)).numpy()
        goal, collision = net(absorbing_states(3)).numpy()
    relabelled = relabel_rewards(net, next_obs, terminated, gamma, collided=collided)
    expected = plain + gamma / (1 - gamma) * np.array([0.0, goal, collision])
    np.testing.assert_allclose(relabelled, expected, rtol=1e-5, atol=1e-5)
    # Without `collided` every ending is a goal's.
    np.testing.assert_allclose(
        relabel_rewards(net, next_obs, terminated, gamma), plain + 99 * np.array([0, goal, goal]), rtol=1e-5, atol=1e-5
    )
    np.testing.assert_array_equal(relabel_rewards(net, next_obs), plain)


def test_log_d_relabel_is_the_discriminator_log_probability_and_never_positive() -> None:
    net = RewardNet(3, (4,))
    with torch.no_grad():
        net.net[-1].bias.fill_(5.0)  # a reward well above 0 on every state: log D stays below 0 all the same
    next_obs = np.eye(3, dtype=np.float32)
    plain = relabel_rewards(net, next_obs)
    log_d = relabel_rewards(net, next_obs, sac_reward="log_d")
    np.testing.assert_allclose(log_d, -np.log1p(np.exp(-plain)), rtol=1e-6)  # log sigmoid(R)
    assert np.all(plain > 0) and np.all(log_d < 0)
    # With absorbing states the absorbing value is transformed the same way.
    with_goal = relabel_rewards(net, next_obs, np.array([True, False, False]), 0.99, sac_reward="log_d")
    absorbing = relabel_rewards(net, np.zeros((1, 3), np.float32), sac_reward="log_d")[0]
    np.testing.assert_allclose(with_goal, log_d + np.array([99 * absorbing, 0, 0]), rtol=1e-5)


@pytest.mark.parametrize("density", ["current", "behaviour", "none"])
def test_each_density_option_ranks_an_expert_state_above_a_replay_state(density: str) -> None:
    # Expert and replay episodes differ in feature 0 only; the replay's actions are near-deterministic
    # (high behaviour density) and off-policy for the current policy (low current density).
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    cfg = IRLConfig(hidden_sizes=(16,), lr=3e-3, gamma=1.0, density=density)  # type: ignore[arg-type]
    model = RewardModel(4, cfg, seed=0)
    policy = TanhGaussianPolicy(4, 2, (8,), -20.0, 2.0)
    lengths = [10] * 8
    for _ in range(100):
        expert = _toy_episodes(rng, lengths, preferred=1.0)
        agent = _toy_episodes(rng, lengths, preferred=0.0, log_prob=2.0)
        metrics = ReplayIRL(ExperimentConfig(irl=cfg)).update(model, expert, agent, policy)
    expert_like = np.array([[1, 0, 1, 0]], np.float32)
    replay_like = np.array([[0, 0, 1, 0]], np.float32)
    assert relabel_rewards(model.net, expert_like)[0] > relabel_rewards(model.net, replay_like)[0]
    if density != "current":  # the current policy's density of off-policy actions holds its logits back
        assert metrics["discriminator_expert_accuracy"] > 0.5 and metrics["discriminator_agent_accuracy"] > 0.5
    assert metrics["agent_behaviour_log_prob_mean"] == pytest.approx(2.0)
    # The density term used: the expert constant is dropped along with the replay density.
    assert ReplayIRL(ExperimentConfig(irl=cfg)).log_expert_density(2) == (
        0.0 if density == "none" else expert_log_density(cfg.sigma_t, 2)
    )


def test_groups_are_averaged_per_episode_not_over_the_union() -> None:
    # Doubling the number of identical replay episodes leaves the loss unchanged.
    r_e = torch.tensor([1.0, 1.0])
    one, _ = replay_irl_loss(r_e, episodes([2]), torch.tensor([0.0, 0.0]), episodes([2]), torch.zeros(2), 0.0, 1.0)
    two, _ = replay_irl_loss(r_e, episodes([2]), torch.zeros(4), episodes([2, 2]), torch.zeros(4), 0.0, 1.0)
    assert abs(float(one) - float(two)) < 1e-6


def test_det_medirl_loss_and_gradient() -> None:
    gamma = 0.5
    r_expert = torch.tensor([1.0, 2.0, 3.0], requires_grad=True)
    r_agent = torch.tensor([4.0, 5.0], requires_grad=True)
    loss, _ = det_medirl_loss(r_expert, episodes([2, 1]), r_agent, episodes([2]), gamma)
    expected = (4.0 + 0.5 * 5.0) / 1 - ((1.0 + 0.5 * 2.0) + 3.0) / 2
    assert abs(float(loss.detach()) - expected) < 1e-6
    loss.backward()
    torch.testing.assert_close(r_expert.grad, torch.tensor([-0.5, -0.25, -0.5]))
    torch.testing.assert_close(r_agent.grad, torch.tensor([1.0, 0.5]))


def test_feature_rmse() -> None:
    expert = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    agent = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
    assert abs(feature_rmse(expert, agent) - math.sqrt((0.25 + 0.25) / 2)) < 1e-6


def test_reward_learner_ranks_the_expert_feature_higher() -> None:
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    cfg = IRLConfig(hidden_sizes=(32, 32), lr=3e-3, gamma=0.99)
    model = RewardModel(4, cfg, seed=0)
    policy = TanhGaussianPolicy(4, 2, (16,), -20.0, 2.0)
    lengths = [20] * 16
    for _ in range(150):
        metrics = ReplayIRL(ExperimentConfig(irl=cfg)).update(
            model, _toy_episodes(rng, lengths, 0.9), _toy_episodes(rng, lengths, 0.1), policy
        )
    on = np.array([[1, 0, 0, 0], [1, 1, 1, 1]], np.float32)
    off = np.array([[0, 0, 0, 0], [0, 1, 1, 1]], np.float32)
    assert np.all(relabel_rewards(model.net, on) > relabel_rewards(model.net, off) + 0.5)
    assert metrics["discriminator_expert"] > metrics["discriminator_agent"]
    assert model.num_updates == 150
    lr = cfg.lr * cfg.lr_decay**150
    assert abs(model.scheduler.get_last_lr()[0] - lr) < 1e-12


def test_unique_rows_is_exact_for_binary_and_real_rows() -> None:
    rng = np.random.default_rng(1)
    binary = (rng.random((500, 80)) < 0.05).astype(np.float32)
    binary[250:] = binary[:250]
    real = rng.normal(size=(50, 3)).astype(np.float32).repeat(4, axis=0)
    for obs in (binary, real):
        states, inverse = unique_rows(obs)
        np.testing.assert_array_equal(states[inverse], obs)
        assert len(np.unique(states, axis=0)) == len(states) < len(obs)


@pytest.mark.parametrize(("density", "absorbing"), [("current", False), ("none", True), ("behaviour", True)])
def test_deduplicated_update_equals_the_plain_loss(density: str, absorbing: bool) -> None:
    rng = np.random.default_rng(2)
    cfg = IRLConfig(hidden_sizes=(16,), density=density, absorbing=absorbing)  # type: ignore[arg-type]
    model = RewardModel(6, cfg, seed=0)
    policy = TanhGaussianPolicy(6, 2, (8,), -20.0, 2.0)

    def batch(n: int, collided: bool) -> EpisodeBatch:
        obs = (rng.random((n, 6)) < 0.3).astype(np.float32)
        action = rng.uniform(-0.9, 0.9, (n, 2)).astype(np.float32)
        behaviour = rng.normal(size=n).astype(np.float32)
        ends = np.array([True]), np.array([collided])
        return EpisodeBatch(obs, action, np.arange(n), np.zeros(n, np.int64), 1, behaviour, *ends)

    expert, agent = batch(40, False), batch(30, True)  # the expert reached its goal, the agent ended at a collision
    e = torch.as_tensor(expert.obs)
    a = torch.as_tensor(agent.obs)
    with torch.no_grad():
        log_pi = policy.log_prob(a, torch.as_tensor(agent.action))
        density_term = {"current": log_pi, "behaviour": torch.as_tensor(agent.behaviour_log_prob)}.get(
            density, torch.zeros(30)
        )
        expected, _ = replay_irl_loss(
            model.net(e),
            episodes([40], e, terminated=[True]),
            model.net(a),
            episodes([30], a, terminated=[True], collided=[True]),
            density_term,
            ReplayIRL(ExperimentConfig(irl=cfg)).log_expert_density(2),
            cfg.gamma,
            absorbing_reward=model.net(absorbing_states(6)) if absorbing else None,
        )
    metrics = ReplayIRL(ExperimentConfig(irl=cfg)).update(model, expert, agent, policy)
    assert abs(metrics["reward_loss"] - float(expected)) < 1e-4
    assert abs(metrics["agent_log_prob_mean"] - float(log_pi.mean())) < 1e-5
