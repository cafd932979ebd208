"""Soft actor-critic with automatic temperature (Haarnoja et al. 2018b, arXiv 1812.05905); no ray, no I/O.

The losses are module-level functions returning `(loss, metrics)`; `SAC` only adds the
networks, AdamW optimisers, ExponentialLR schedulers and the update order around them:

    critic step (Eq. 5-6) -> actor step (Eq. 7) -> temperature step (Eq. 18) -> Polyak (tau) -> lr decay.

The actor step differentiates through the critic with the critic's parameters frozen
(`requires_grad_(False)` for the duration of the actor backward), so no gradient is computed for,
or accumulated into, the critic; only the actor optimiser steps. Rewards come in the batch: the
caller relabels them (ReplayIRL) before `update`.

On a GPU (`sac.device`) the update runs as PyTorch users run it there: the batch is copied from pinned memory
without blocking, the policy noise is drawn before the losses, the losses' forward and backward can be compiled
(`sac.compile`, also as CUDA graphs) and the metrics come back in one device-to-host copy per update. The state
it saves is on the CPU, so a GPU run's checkpoint loads anywhere.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from distributed_irl.algos.device import cpu_copy, resolve_device, to_device
from distributed_irl.config import SACConfig
from distributed_irl.features.neighbours import ObservationLayout
from distributed_irl.nets.critic import TwinQ
from distributed_irl.nets.mlp import load_numpy_state_dict, numpy_state_dict
from distributed_irl.nets.policy import TanhGaussianPolicy
from distributed_irl.types import TransitionBatch

_FLOAT_FIELDS = ("obs", "action", "reward", "next_obs", "behaviour_log_prob")
_BOOL_FIELDS = ("terminated", "truncated", "collided")
_INT_FIELDS = ("step", "episode_id", "policy_version")


def to_tensor_batch(batch: TransitionBatch, device: torch.device | str = "cpu") -> TransitionBatch:
    """Convert every field of a batch (numpy arrays or tensors) to tensors on `device`.

    Args:
        batch: obs/action/reward/next_obs/behaviour_log_prob become float32, terminated/truncated bool, and
            step/episode_id/policy_version int64. A None field stays None.
        device: where the tensors go.

    Returns:
        A TransitionBatch of tensors; numpy inputs of the right dtype on CPU share memory, and on a GPU they are
        copied from pinned memory without blocking (`device.to_device`).
    """
    dtypes = {
        **dict.fromkeys(_FLOAT_FIELDS, torch.float32),
        **dict.fromkeys(_BOOL_FIELDS, torch.bool),
        **dict.fromkeys(_INT_FIELDS, torch.int64),
    }

    def convert(name: str, value: Any) -> torch.Tensor | None:
        if value is None:
            return None
        if isinstance(value, np.ndarray) and not value.flags.writeable:
            value = np.array(value)  # torch cannot share read-only memory (Ray's object store hands those out)
        return to_device(torch.as_tensor(value, dtype=dtypes[name]), target)

    target = torch.device(device)
    return TransitionBatch(**{name: convert(name, value) for name, value in batch._asdict().items()})


def policy_noise(policy: TanhGaussianPolicy, obs: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """(B, A) standard normal eps for `policy.sample` at `obs`, from `generator` (on obs's device)."""
    return torch.randn((len(obs), policy.action_dim), generator=generator, dtype=torch.float32, device=obs.device)


def _td_target(
    q_target: TwinQ, policy: TanhGaussianPolicy, batch: TransitionBatch, gamma: float, alpha: Any, noise: torch.Tensor
) -> torch.Tensor:
    """`td_target` with its next-action noise given."""
    with torch.no_grad():
        next_action, next_log_prob = policy.sample(batch.next_obs, noise=noise)
        q1, q2 = q_target(batch.next_obs, next_action)
        soft_value = torch.minimum(q1, q2) - alpha * next_log_prob
        return batch.reward + gamma * (~batch.terminated).to(soft_value.dtype) * soft_value


def td_target(
    q_target: TwinQ,
    policy: TanhGaussianPolicy,
    batch: TransitionBatch,
    gamma: float,
    alpha: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Soft TD target y = r + gamma * (1 - terminated) * (min_i Q'_i(s', a') - alpha * log pi(a'|s')), a' ~ pi(.|s').

    Eq. 3 and 5 of arXiv 1812.05905 with the clipped double-Q minimum. Only `terminated` stops
    bootstrapping; a truncated transition bootstraps like any other. Computed without gradient.

    Args:
        q_target: target twin critic.
        policy: current policy, sampled at s'.
        batch: tensor batch; uses reward (B,), next_obs (B, F), terminated (B,) bool.
        gamma: discount.
        alpha: temperature (a float: no gradient flows into it).
        generator: source of the next-action noise.

    Returns:
        (B,) float32 targets.
    """
    return _td_target(q_target, policy, batch, gamma, alpha, policy_noise(policy, batch.next_obs, generator))


def critic_terms(
    q: TwinQ,
    q_target: TwinQ,
    policy: TanhGaussianPolicy,
    batch: TransitionBatch,
    gamma: float,
    alpha: Any,
    noise: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """`critic_loss` as tensors, with the next-action noise given (what `SAC.update` runs, compiled or not): the
    loss and (Q_1 mean, Q_2 mean, target mean), stacked, detached."""
    target = _td_target(q_target, policy, batch, gamma, alpha, noise)
    q1, q2 = q(batch.obs, batch.action)
    loss = 0.5 * ((q1 - target).square().mean() + (q2 - target).square().mean())
    return loss, torch.stack([q1.mean(), q2.mean(), target.mean()]).detach()


def critic_loss(
    q: TwinQ,
    q_target: TwinQ,
    policy: TanhGaussianPolicy,
    batch: TransitionBatch,
    gamma: float,
    alpha: float,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Soft Bellman residual of both critics, J_Q = sum_i 0.5 * E[(Q_i(s, a) - y)^2] (Eq. 5 of arXiv 1812.05905).

    Gradients reach only `q`: the target y comes from `td_target` under no_grad.

    Args:
        q: online twin critic.
        q_target: target twin critic.
        policy: current policy (for a' ~ pi(.|s')).
        batch: tensor batch (see `to_tensor_batch`).
        gamma: discount.
        alpha: temperature.
        generator: source of the next-action noise.

    Returns:
        loss: scalar tensor.
        metrics: critic_loss, q_mean (mean of Q_1 and Q_2 on the batch actions), q_target_mean.
    """
    noise = policy_noise(policy, batch.next_obs, generator)
    loss, stats = critic_terms(q, q_target, policy, batch, gamma, alpha, noise)
    return loss, _critic_metrics(loss.item(), *stats.tolist())


def _critic_metrics(loss: float, q1_mean: float, q2_mean: float, target_mean: float) -> dict[str, float]:
    return {"critic_loss": loss, "q_mean": 0.5 * (q1_mean + q2_mean), "q_target_mean": target_mean}


def actor_terms(
    policy: TanhGaussianPolicy, q: TwinQ, batch: TransitionBatch, alpha: Any, noise: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """`actor_loss` as tensors, with the action noise given (what `SAC.update` runs, compiled or not): the loss and
    log pi(a|s) of the sampled actions (with gradient; detach it for `alpha_loss`)."""
    action, log_prob = policy.sample(batch.obs, noise=noise)
    q1, q2 = q(batch.obs, action)
    return (alpha * log_prob - torch.minimum(q1, q2)).mean(), log_prob


def actor_loss(
    policy: TanhGaussianPolicy,
    q: TwinQ,
    batch: TransitionBatch,
    alpha: float,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
    """Policy loss J_pi = E_s E_{a~pi}[alpha * log pi(a|s) - min_i Q_i(s, a)] (Eq. 7 of arXiv 1812.05905).

    The action is reparameterised, so the gradient flows through `q` into the policy. Whether the
    critic's parameters collect gradient too is the caller's choice (`SAC.update` freezes them).

    Args:
        policy: the policy being trained.
        q: online twin critic.
        batch: tensor batch; uses obs (B, F).
        alpha: temperature.
        generator: source of the action noise.

    Returns:
        loss: scalar tensor.
        log_prob: (B,) float32 log pi(a|s) of the sampled actions, detached, for `alpha_loss`.
        metrics: actor_loss, log_prob_mean, entropy (= -log_prob_mean, a one-sample estimate).
    """
    loss, log_prob = actor_terms(policy, q, batch, alpha, policy_noise(policy, batch.obs, generator))
    return loss, log_prob.detach(), _actor_metrics(loss.item(), log_prob.mean().item())


def _actor_metrics(loss: float, log_prob_mean: float) -> dict[str, float]:
    return {"actor_loss": loss, "log_prob_mean": log_prob_mean, "entropy": -log_prob_mean}


def alpha_loss(
    log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float
) -> tuple[torch.Tensor, dict[str, float]]:
    """Temperature loss J(alpha) = E[-log alpha * (log pi(a|s) + H_target)] (Eq. 18 of arXiv 1812.05905).

    Parameterised by log alpha (as softlearning and acme do). When the entropy -log pi is below the
    target the bracket is positive, so descending the loss raises alpha.

    Args:
        log_alpha: scalar tensor with requires_grad.
        log_prob: (B,) log pi of fresh policy samples; detached here regardless.
        target_entropy: H_target, -dim(A) by default.

    Returns:
        loss: scalar tensor (gradient only into log_alpha).
        metrics: alpha_loss.
    """
    loss = alpha_terms(log_alpha, log_prob, target_entropy)
    return loss, {"alpha_loss": loss.item()}


def alpha_terms(log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """`alpha_loss`'s loss alone."""
    return -(log_alpha * (log_prob + target_entropy).detach()).mean()


def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """In place, target <- (1 - tau) * target + tau * source for every parameter; buffers are copied.

    Args:
        target: module overwritten in place (same architecture as source).
        source: module read.
        tau: Polyak factor in (0, 1].
    """
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)  # one call for all tensors
        for target_buffer, source_buffer in zip(target.buffers(), source.buffers(), strict=True):
            target_buffer.copy_(source_buffer)


@functools.cache
def cpu_has_bf16() -> bool | None:
    """Whether this CPU computes bfloat16 natively (AMX or AVX512-BF16), from /proc/cpuinfo; None where unknown.

    Elsewhere torch emulates bf16 matmuls: `bench learner` measured the update 17x slower than fp32 on an
    AVX2-only AMD EPYC (2.3 against 39 updates/s), where AMX made it 1.4x faster."""
    try:
        flags = Path("/proc/cpuinfo").read_text().split()
    except OSError:
        return None
    return "amx_bf16" in flags or "avx512_bf16" in flags


@contextmanager
def _frozen(module: nn.Module) -> Iterator[None]:
    """Parameters of `module` do not require grad inside the block (gradients still flow through it)."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class SAC:
    """Networks, optimisers and schedulers of one SAC learner, with a one-gradient-step `update`.

    Optimisers: AdamW (lr, weight_decay) on the policy and on both critics; Adam (lr, no weight
    decay) on log alpha; all fused (one kernel per step). Each has an ExponentialLR(lr_decay) stepped
    after every update. With `cfg.precision` bf16 the losses' forward passes run under bf16 autocast;
    parameters, gradients and optimiser state stay float32. The target critic is a deep copy of the
    critic with requires_grad False. With `cfg.compile` the losses (`critic_terms`, `actor_terms`) run
    through torch.compile. The networks are initialised on the CPU and then moved, so a seed gives the
    same initial weights on every device.

    Args:
        obs: observation features F, or the observation's layout (`CrowdCore.layout`; with neighbours the
            policy and the critics encode them, `nets.encoder`).
        action_dim: action dimensions A.
        cfg: SAC hyperparameters.
        seed: seeds network initialisation and the learner's own noise generator (the global
            torch RNG is left untouched).
        device: where the networks live; None: `cfg.device` (`device.resolve_device`).
    """

    def __init__(
        self,
        obs: int | ObservationLayout,
        action_dim: int,
        cfg: SACConfig,
        seed: int,
        device: torch.device | str | None = None,
    ) -> None:
        self.cfg = cfg
        self.device = resolve_device(cfg.device, "sac.device") if device is None else torch.device(device)
        self.target_entropy = float(-action_dim if cfg.target_entropy is None else cfg.target_entropy)
        if cfg.precision == "bf16" and self.device.type == "cpu" and cpu_has_bf16() is False:
            warnings.warn(
                "sac.precision=bf16 on a CPU without AMX or AVX512-BF16: torch emulates bf16 there, and the "
                "update runs many times slower than fp32 (bench learner measures both)",
                stacklevel=2,
            )
        init_seed, noise_seed = (int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(2))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(init_seed)
            self.policy = TanhGaussianPolicy.from_config(obs, cfg, action_dim).to(self.device)
            self.q = TwinQ(obs, action_dim, cfg.hidden_sizes, cfg.encoder_sizes).to(self.device)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.policy_average = copy.deepcopy(self.policy).requires_grad_(False) if cfg.policy_average > 0 else None
        """The moving average of the policy's weights (`cfg.policy_average`), or None."""
        self.log_alpha = torch.tensor(float(np.log(cfg.initial_alpha)), device=self.device, requires_grad=True)
        self.generator = torch.Generator(device=self.device).manual_seed(noise_seed)
        # fused: one kernel per step for all of a net's tensors (3x faster than the per-tensor loop on CPU).
        self.policy_optimizer = torch.optim.AdamW(
            self.policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True
        )
        self.q_optimizer = torch.optim.AdamW(self.q.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], lr=cfg.lr, fused=True)
        self.policy_scheduler = torch.optim.lr_scheduler.ExponentialLR(self.policy_optimizer, cfg.lr_decay)
        self.q_scheduler = torch.optim.lr_scheduler.ExponentialLR(self.q_optimizer, cfg.lr_decay)
        self.alpha_scheduler = torch.optim.lr_scheduler.ExponentialLR(self.alpha_optimizer, cfg.lr_decay)
        self.num_updates = 0
        self._critic_terms: Any = critic_terms
        self._actor_terms: Any = actor_terms
        if cfg.compile != "none":  # compiled at their first call; fullgraph: a graph break would be a bug here
            self._critic_terms = torch.compile(critic_terms, mode=cfg.compile, fullgraph=True)
            self._actor_terms = torch.compile(actor_terms, mode=cfg.compile, fullgraph=True)

    def _autocast(self) -> torch.autocast:
        """bf16 autocast for the losses' forward passes when `cfg.precision` is bf16 (a no-op for fp32)."""
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.cfg.precision == "bf16")

    @property
    def alpha(self) -> float:
        """Current temperature exp(log alpha)."""
        return float(self.log_alpha.detach().exp().item())

    def update(self, batch: TransitionBatch) -> dict[str, float]:
        """One critic, one actor and one temperature step, then Polyak averaging and lr decay.

        Critic and actor use the temperature from before this update; the actor uses the critic
        after its step. `batch.reward` is used as given.

        Args:
            batch: B transitions, numpy arrays or tensors (see `to_tensor_batch`).

        Returns:
            critic_loss, actor_loss, alpha_loss, alpha (the value used in this update), q_mean,
            q_target_mean, log_prob_mean, entropy, lr (the value used in this update).
        """
        batch = to_tensor_batch(batch, self.device)
        lr = self.q_optimizer.param_groups[0]["lr"]
        if self.cfg.compile == "reduce-overhead":
            torch.compiler.cudagraph_mark_step_begin()  # the last update's graph outputs are done with
        # The noise of the next actions, then of the actions (the order a sample inside each loss draws them in),
        # drawn here: the compiled losses take no generator.
        next_noise = policy_noise(self.policy, batch.next_obs, self.generator)
        noise = policy_noise(self.policy, batch.obs, self.generator)
        alpha = self.log_alpha.detach().exp()  # a tensor: read back with the metrics, not on its own

        with self._autocast():
            q_loss, q_stats = self._critic_terms(
                self.q, self.q_target, self.policy, batch, self.cfg.gamma, alpha, next_noise
            )
        self.q_optimizer.zero_grad(set_to_none=True)
        q_loss.backward()
        self.q_optimizer.step()

        with _frozen(self.q):  # the critic only routes dQ/da to the policy
            with self._autocast():
                pi_loss, log_prob = self._actor_terms(self.policy, self.q, batch, alpha, noise)
            self.policy_optimizer.zero_grad(set_to_none=True)
            pi_loss.backward()
        self.policy_optimizer.step()

        log_prob = log_prob.detach()
        a_loss = alpha_terms(self.log_alpha, log_prob, self.target_entropy)
        self.alpha_optimizer.zero_grad(set_to_none=True)
        a_loss.backward()
        self.alpha_optimizer.step()

        polyak_update(self.q_target, self.q, self.cfg.tau)
        self._fold_into_average()
        for scheduler in (self.policy_scheduler, self.q_scheduler, self.alpha_scheduler):
            scheduler.step()
        self.num_updates += 1
        # One device-to-host copy for every metric (each .item() would wait for the device on its own).
        losses = torch.stack([q_loss.detach(), pi_loss.detach(), log_prob.mean(), a_loss.detach(), alpha])
        q_value, pi_value, log_prob_mean, a_value, alpha_value, *q_parts = torch.cat([losses, q_stats]).tolist()
        return {
            **_critic_metrics(q_value, *q_parts),
            **_actor_metrics(pi_value, log_prob_mean),
            "alpha_loss": a_value,
            "alpha": alpha_value,
            "lr": lr,
        }

    def _fold_into_average(self) -> None:
        """Fold the policy's weights into `policy_average`, if kept: a running mean of the first
        1 / (1 - decay) iterates, then the exponential average."""
        if self.policy_average is not None:
            decay = min(self.cfg.policy_average, self.num_updates / (self.num_updates + 1))
            polyak_update(self.policy_average, self.policy, 1.0 - decay)

    def count_policy_update(self) -> None:
        """Count a step of `policy_optimizer` made outside `update` (behaviour cloning) as an update: the policy
        average follows it as it follows SAC's; the critics, the temperature and the learning rates stay."""
        self._fold_into_average()
        self.num_updates += 1

    def act(self, obs: np.ndarray, deterministic: bool = False, generator: torch.Generator | None = None) -> np.ndarray:
        """Actions for a batch of observations, without gradient.

        Args:
            obs: (B, F) float32.
            deterministic: tanh(mean) instead of a sample.
            generator: noise source on the learner's device; None uses torch's global generator
                (not the learner's, so acting never shifts the update noise).

        Returns:
            (B, A) float32 actions in [-1, 1].
        """
        with torch.no_grad():
            obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
            action = self.policy.deterministic(obs_t) if deterministic else self.policy.sample(obs_t, generator)[0]
        return action.cpu().numpy()

    def policy_state(self) -> dict[str, np.ndarray]:
        """Numpy copies of the policy's state dict, for broadcasting to rollout workers."""
        return numpy_state_dict(self.policy)

    def load_policy_state(self, state: dict[str, np.ndarray]) -> None:
        """Overwrite the policy with arrays from `policy_state` (optimiser state is kept)."""
        load_numpy_state_dict(self.policy, state)

    def state_dict(self) -> dict[str, Any]:
        """A snapshot of all state, copied to the CPU (it loads on any device, and travels through Ray to a driver
        without a GPU): nets, target critic, log alpha, optimisers, schedulers, update counter and the noise
        generator (with its device's kind), so a loaded learner continues bit-identically on the same kind."""
        return cpu_copy(
            {
                "policy": self.policy.state_dict(),
                "q": self.q.state_dict(),
                "q_target": self.q_target.state_dict(),
                "policy_average": None if self.policy_average is None else self.policy_average.state_dict(),
                "log_alpha": self.log_alpha.detach(),
                "policy_optimizer": self.policy_optimizer.state_dict(),
                "q_optimizer": self.q_optimizer.state_dict(),
                "alpha_optimizer": self.alpha_optimizer.state_dict(),
                "policy_scheduler": self.policy_scheduler.state_dict(),
                "q_scheduler": self.q_scheduler.state_dict(),
                "alpha_scheduler": self.alpha_scheduler.state_dict(),
                "num_updates": self.num_updates,
                "generator": self.generator.get_state(),
                "generator_device": self.device.type,
            }
        )

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore everything `state_dict` saved (deep-copied, so `state` is never aliased), onto this learner's device.

        A state saved on another kind of device (a GPU run resumed on a CPU) continues from a noise generator
        seeded by the saved one: the two kinds' generators keep states of different forms."""
        state = copy.deepcopy(state)
        self.policy.load_state_dict(state["policy"])
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        if self.policy_average is not None:
            self.policy_average.load_state_dict(state["policy_average"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.policy_optimizer.load_state_dict(state["policy_optimizer"])
        self.q_optimizer.load_state_dict(state["q_optimizer"])
        self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
        self.policy_scheduler.load_state_dict(state["policy_scheduler"])
        self.q_scheduler.load_state_dict(state["q_scheduler"])
        self.alpha_scheduler.load_state_dict(state["alpha_scheduler"])
        self.num_updates = int(state["num_updates"])
        generator = state["generator"].cpu()
        if state.get("generator_device", "cpu") == self.device.type:  # checkpoints before GPUs: all CPU
            self.generator.set_state(generator)
        else:
            digest = hashlib.sha256(generator.numpy().tobytes()).digest()
            self.generator.manual_seed(int.from_bytes(digest[:8], "little") >> 1)
