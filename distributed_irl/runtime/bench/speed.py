"""Benchmarks behind `distributed-irl bench`: figures are measured here, never in timed tests."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from distributed_irl.config import EnvConfig, ExperimentConfig, SACConfig
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.crowd_nav import CrowdNavEnv
from distributed_irl.envs.crowd_nav_vec import CrowdNavVectorEnv
from distributed_irl.features.neighbours import observation_layout


@contextlib.contextmanager
def one_core() -> Iterator[None]:
    """Run the block pinned to one CPU (Linux) so figures are per core; the affinity is restored after."""
    if not hasattr(os, "sched_setaffinity"):
        yield
        return
    cores = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cores)})
    try:
        yield
    finally:
        os.sched_setaffinity(0, cores)


def bench_env(cfg: ExperimentConfig, num_envs: int = 64, seconds: float = 3.0) -> dict[str, Any]:
    """Random-action steps per second of one env and of a vector of `num_envs`, features included, in the
    replay crowd and in the social-force crowd."""
    with one_core():
        crowds = {
            crowd: _bench_env(cfg, dataclasses.replace(cfg.env, crowd=crowd), num_envs, seconds)
            for crowd in ("replay", "social_force")
        }
    return {
        **crowds,
        "social_force_vector_share": round(
            crowds["social_force"]["vector_env_steps_per_s"] / crowds["replay"]["vector_env_steps_per_s"], 3
        ),
        "num_envs": num_envs,
        "scene": cfg.env.scene,
    }


def _bench_env(cfg: ExperimentConfig, env_cfg: EnvConfig, num_envs: int, seconds: float) -> dict[str, float]:
    scene = load_scene(env_cfg.scene, cfg.data)
    rng = np.random.default_rng(cfg.seed)

    env = CrowdNavEnv(scene, env_cfg, cfg.features)
    env.reset(seed=cfg.seed)
    actions = rng.uniform(-1, 1, size=(4096, 2)).astype(np.float32)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for action in actions[:512]:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        steps += 512
        actions = np.roll(actions, 512, axis=0)
    single = steps / (time.perf_counter() - start)

    vector = CrowdNavVectorEnv(num_envs, scene, env_cfg, cfg.features)
    vector.reset(seed=cfg.seed)
    batch = rng.uniform(-1, 1, size=(64, num_envs, 2)).astype(np.float32)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for action in batch:
            vector.step(action)
        steps += len(batch) * num_envs
    vectorised = steps / (time.perf_counter() - start)
    return {"single_env_steps_per_s": round(single, 1), "vector_env_steps_per_s": round(vectorised, 1)}


def bench_learner(cfg: ExperimentConfig, seconds: float = 5.0, device: str | None = None) -> dict[str, Any]:
    """SAC updates/s (batch `sac.batch_size`) in fp32 and bf16, against a plain PyTorch SAC update of the same
    networks, and ReplayIRL reward updates/s (n_E + n_B real-length episodes), on `device` (default `sac.device`).

    On the CPU: one core, one torch thread, the configured (paper) network sizes. On a GPU (`_bench_learner_gpu`):
    each precision eager, compiled and as CUDA graphs, against this project's CPU rate measured in the same call.
    Replay episodes are stood in for by expert trajectories with random actions: the cost depends only on their
    lengths. Both report how long the paper budget's SAC updates take at the best rate.
    """
    from distributed_irl.algos.device import resolve_device

    where = resolve_device(device or cfg.sac.device, "--device" if device else "sac.device")
    if where.type == "cuda":
        return _bench_learner_gpu(cfg, seconds, where)
    with one_core():
        return _bench_learner(cfg, seconds)


def paper_sac_updates() -> int:
    """The SAC updates of a paper-budget ReplayIRL run (configs/replayirl.yaml: 1.3e5)."""
    from distributed_irl.config import load_config
    from distributed_irl.objectives import make_objective

    return make_objective(load_config("replayirl")).schedule().sac_updates


def _minutes(updates: int, rate: float) -> float:
    return round(updates / rate / 60, 1)


def plain_sac_update(obs_dim: int, cfg: SACConfig, seed: int) -> Callable[[Any], None]:
    """The SAC update a user would write in plain PyTorch (cleanrl's style): the reference of `bench learner`.

    Same networks and losses as `algos/sac.py` (twin Q, tanh-Gaussian policy, auto-alpha, AdamW with
    its default per-tensor loop, a Python loop for Polyak averaging), without this package's levers:
    no fused optimiser steps, no bf16. Takes a tensor batch (`to_tensor_batch`).
    """
    import torch

    from distributed_irl.nets.mlp import make_mlp
    from distributed_irl.nets.policy import TanhGaussianPolicy

    torch.manual_seed(seed)
    policy = TanhGaussianPolicy(obs_dim, 2, cfg.hidden_sizes, cfg.log_std_min, cfg.log_std_max)
    critics = [make_mlp(obs_dim + 2, cfg.hidden_sizes, 1) for _ in range(2)]
    targets = [make_mlp(obs_dim + 2, cfg.hidden_sizes, 1) for _ in range(2)]
    for target, critic in zip(targets, critics, strict=True):
        target.load_state_dict(critic.state_dict())
    log_alpha = torch.zeros((), requires_grad=True)
    q_params = [p for critic in critics for p in critic.parameters()]
    q_opt = torch.optim.AdamW(q_params, lr=cfg.lr, weight_decay=cfg.weight_decay, foreach=False)
    pi_opt = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, foreach=False)
    alpha_opt = torch.optim.Adam([log_alpha], lr=cfg.lr, foreach=False)

    def q_values(nets: Sequence[torch.nn.Module], obs: torch.Tensor, action: torch.Tensor) -> list[torch.Tensor]:
        x = torch.cat([obs, action], dim=-1)
        return [net(x).squeeze(-1) for net in nets]

    def update(batch: Any) -> None:
        alpha = log_alpha.exp().item()
        with torch.no_grad():
            next_action, next_log_prob = policy.sample(batch.next_obs)
            next_q = torch.min(*q_values(targets, batch.next_obs, next_action)) - alpha * next_log_prob
            target = batch.reward + cfg.gamma * (~batch.terminated).float() * next_q
        q1, q2 = q_values(critics, batch.obs, batch.action)
        q_loss = 0.5 * (((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean())
        q_opt.zero_grad()
        q_loss.backward()
        q_opt.step()
        action, log_prob = policy.sample(batch.obs)
        pi_loss = (alpha * log_prob - torch.min(*q_values(critics, batch.obs, action))).mean()
        pi_opt.zero_grad()
        pi_loss.backward()
        pi_opt.step()
        alpha_loss = -(log_alpha * (log_prob.detach() - 2.0)).mean()
        alpha_opt.zero_grad()
        alpha_loss.backward()
        alpha_opt.step()
        with torch.no_grad():
            for target_net, critic in zip(targets, critics, strict=True):
                for tp, p in zip(target_net.parameters(), critic.parameters(), strict=True):
                    tp.mul_(1.0 - cfg.tau).add_(cfg.tau * p)
        for metric in (q_loss, pi_loss, alpha_loss, q1.mean(), log_prob.mean()):
            metric.item()

    return update


def _demo_batch(cfg: ExperimentConfig) -> tuple[Any, Any]:
    """The demonstrations of `cfg.env.scene` as the policy observes them (`env.observation`: the risk features, or
    with the neighbour block after them) and a SAC batch of `sac.batch_size` of their states, random actions and
    rewards (an update's cost does not depend on the values)."""
    from distributed_irl.envs.demos import compute_demos, load_demos
    from distributed_irl.envs.simulator import CrowdCore
    from distributed_irl.types import TransitionBatch

    rng = np.random.default_rng(cfg.seed)
    demos = load_demos(cfg.env.scene, cfg.data, cfg.env, cfg.features)
    if cfg.env.observation != "risk":
        core = CrowdCore(
            load_scene(cfg.env.scene, cfg.data), dataclasses.replace(cfg.env, crowd="replay"), cfg.features
        )
        demos = compute_demos(core, cfg.env.max_steps)
    size = cfg.sac.batch_size
    rows = rng.integers(len(demos.features) - 1, size=size)
    batch = TransitionBatch(
        obs=demos.features[rows],
        action=rng.uniform(-1, 1, size=(size, 2)).astype(np.float32),
        reward=rng.normal(size=size).astype(np.float32),
        next_obs=demos.features[rows + 1],
        terminated=np.zeros(size, bool),
        truncated=np.zeros(size, bool),
        step=np.zeros(size, np.int64),
        episode_id=np.zeros(size, np.int64),
        policy_version=np.zeros(size, np.int64),
        behaviour_log_prob=np.zeros(size, np.float32),
        collided=np.zeros(size, bool),
    )
    return demos, batch


def _rate(fn: Callable[[], Any], seconds: float, warmup: int = 1) -> float:
    """Calls of `fn` per second over `seconds`, after `warmup` calls (a compiled update compiles in its first, and
    records its CUDA graphs in the next ones)."""
    for _ in range(warmup):
        fn()
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        fn()
        count += 1
    return count / (time.perf_counter() - start)


def sac_update_rate(cfg: ExperimentConfig, seconds: float = 5.0) -> float:
    """Updates/s of this package's SAC update at `cfg.sac` (its precision) on one core, one torch thread."""
    import torch

    from distributed_irl.algos.sac import SAC

    with one_core():
        torch.set_num_threads(1)
        demos, batch = _demo_batch(cfg)
        sac = SAC(observation_layout(cfg.env, cfg.features), 2, cfg.sac, seed=cfg.seed)
        return _rate(lambda: sac.update(batch), seconds)


def sac_update_flops(cfg: ExperimentConfig) -> int:
    """Floating-point operations of one SAC update at `cfg.sac`, counted by torch's FlopCounterMode (matmuls:
    2 per multiply-add, forward and backward; elementwise work is not counted)."""
    from torch.utils.flop_counter import FlopCounterMode

    from distributed_irl.algos.sac import SAC

    demos, batch = _demo_batch(cfg)
    layout = observation_layout(cfg.env, cfg.features)
    sac = SAC(layout, 2, dataclasses.replace(cfg.sac, precision="fp32"), seed=cfg.seed)
    sac.update(batch)  # the optimisers' state exists from the second update on, as in training
    with FlopCounterMode(display=False) as counter:
        sac.update(batch)
    return int(counter.get_total_flops())


def gemm_gflop_per_s(rows: int, width: int, seconds: float = 2.0) -> float:
    """This core's fp32 matmul rate on the SAC update's main shape, (rows, width) @ (width, width), one thread."""
    import torch

    a, b, out = torch.randn(rows, width), torch.randn(width, width), torch.empty(rows, width)
    calls = 50

    def multiply() -> None:
        for _ in range(calls):
            torch.mm(a, b, out=out)

    return _rate(multiply, seconds) * calls * 2 * rows * width * width / 1e9


HOST_GEMM_SHAPE = (512, 256)
"""(rows, width) of the matmul that rates a host: the paper-size SAC update's main shape."""


def host_gemm_gflop_per_s(seconds: float = 1.0) -> float:
    """This host's one-core fp32 GEMM rate (`gemm_gflop_per_s` at `HOST_GEMM_SHAPE` on one thread): printed beside
    every timing, since hosts of one kind differ by more than 2x."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return round(gemm_gflop_per_s(*HOST_GEMM_SHAPE, seconds=seconds), 1)
    finally:
        torch.set_num_threads(threads)


def _reward_update_rate(
    cfg: ExperimentConfig, demos: Any, rng: np.random.Generator, policy: Any, seconds: float
) -> tuple[float, int]:
    """ReplayIRL reward updates/s on `cfg.irl.device`, on demonstration episodes (the agent's with random actions),
    and the transitions each update reads."""
    from distributed_irl.algos.reward_model import RewardModel
    from distributed_irl.objectives.replay_irl import ReplayIRL

    reward = RewardModel(observation_layout(cfg.env, cfg.features).risk_dim, cfg.irl, seed=cfg.seed)
    objective = ReplayIRL(cfg)
    expert = demos.sample_episodes(cfg.irl.num_expert_episodes, rng)
    agent = demos.sample_episodes(cfg.irl.num_agent_episodes, rng)
    agent = agent._replace(action=rng.uniform(-0.99, 0.99, size=agent.action.shape).astype(np.float32))
    rate = _rate(lambda: objective.update(reward, expert, agent, policy), seconds)
    return rate, int(len(expert.obs) + len(agent.obs))


def _bench_learner(cfg: ExperimentConfig, seconds: float) -> dict[str, Any]:
    import torch

    from distributed_irl.algos.sac import SAC, cpu_has_bf16, to_tensor_batch

    torch.set_num_threads(1)
    cfg = on_device(cfg, "cpu")
    rng = np.random.default_rng(cfg.seed)
    demos, batch = _demo_batch(cfg)
    layout = observation_layout(cfg.env, cfg.features)
    plain = plain_sac_update(layout.dim, cfg.sac, cfg.seed)
    tensor_batch = to_tensor_batch(batch)
    plain_rate = _rate(lambda: plain(tensor_batch), seconds)
    sac_rates = {}
    for precision in ("fp32", "bf16"):
        with warnings.catch_warnings():  # measuring bf16 where it is slow is the point
            warnings.simplefilter("ignore")
            sac = SAC(layout, 2, dataclasses.replace(cfg.sac, precision=precision, compile="none"), seed=cfg.seed)
        sac_rates[precision] = _rate(functools.partial(sac.update, batch), seconds)
    configured = cfg.sac.precision
    flops = sac_update_flops(cfg)
    gemm = gemm_gflop_per_s(cfg.sac.batch_size, cfg.sac.hidden_sizes[0], seconds=min(seconds, 2.0))
    reward_rate, reward_steps = _reward_update_rate(cfg, demos, rng, sac.policy, seconds)
    return {
        "device": "cpu",
        "sac_updates_per_s": round(sac_rates[configured], 2),
        "sac_precision": configured,
        "sac_fp32_updates_per_s": round(sac_rates["fp32"], 2),
        "sac_bf16_updates_per_s": round(sac_rates["bf16"], 2),
        "cpu_has_bf16": cpu_has_bf16(),
        "plain_sac_updates_per_s": round(plain_rate, 2),
        "speedup_over_plain": round(sac_rates[configured] / plain_rate, 3),
        "sac_flops_per_update": flops,
        "gemm_gflop_per_s": round(gemm, 2),
        "gemm_shape": [cfg.sac.batch_size, cfg.sac.hidden_sizes[0], cfg.sac.hidden_sizes[0]],
        # the fp32 update's matmul work at its rate, against the bare matmul's rate (1.0: nothing but GEMMs)
        "sac_share_of_gemm": round(flops * sac_rates["fp32"] / (gemm * 1e9), 3),
        "reward_updates_per_s": round(reward_rate, 2),
        "sac_batch": cfg.sac.batch_size,
        "reward_episodes": cfg.irl.num_expert_episodes + cfg.irl.num_agent_episodes,
        "reward_steps_per_update": reward_steps,
        "paper_budget_sac_minutes": _minutes(paper_sac_updates(), sac_rates[configured]),
    }


def on_device(cfg: ExperimentConfig, device: str) -> ExperimentConfig:
    """`cfg` with both learners on `device`."""
    sac, irl = dataclasses.replace(cfg.sac, device=device), dataclasses.replace(cfg.irl, device=device)
    return dataclasses.replace(cfg, sac=sac, irl=irl)


COMPILE_MODES: dict[str, Literal["none", "default", "reduce-overhead"]] = {
    "eager": "none",
    "compiled": "default",
    "cudagraphs": "reduce-overhead",
}
"""The SAC update's variants `bench learner` times on a GPU, by their name in its keys, and their `sac.compile`."""


def _bench_learner_gpu(cfg: ExperimentConfig, seconds: float, device: Any) -> dict[str, Any]:
    """`bench_learner` on a GPU: the SAC update in fp32 and bf16, each eager, compiled (Inductor) and compiled as CUDA
    graphs, fed numpy batches as the learner is (a pinned, non-blocking copy each); the plain PyTorch update on the
    same device; reward updates on it; and this project's CPU update (fp32, eager, one core) measured here first, to
    which `speedup_over_cpu` compares the best variant. Each update ends in its metrics' copy to the host, so the
    rates wait for the GPU. Not pinned to one core: the compilers use them all."""
    import torch

    from distributed_irl.algos.sac import SAC, to_tensor_batch

    cpu_sac = dataclasses.replace(cfg.sac, device="cpu", precision="fp32", compile="none")
    cpu_rate = sac_update_rate(dataclasses.replace(cfg, sac=cpu_sac), seconds)
    torch.set_num_threads(1)
    cfg = on_device(cfg, str(device))
    rng = np.random.default_rng(cfg.seed)
    demos, batch = _demo_batch(cfg)
    layout = observation_layout(cfg.env, cfg.features)
    rates: dict[str, float] = {}
    for precision in ("fp32", "bf16"):
        for name, mode in COMPILE_MODES.items():
            sac = SAC(layout, 2, dataclasses.replace(cfg.sac, precision=precision, compile=mode), seed=cfg.seed)
            rates[f"sac_{precision}_{name}_updates_per_s"] = _rate(functools.partial(sac.update, batch), seconds, 5)
    with torch.device(device):
        plain = plain_sac_update(layout.dim, cfg.sac, cfg.seed)
    tensor_batch = to_tensor_batch(batch, device)
    plain_rate = _rate(lambda: plain(tensor_batch), seconds)  # its metrics' .item() wait for the GPU
    reward_rate, reward_steps = _reward_update_rate(cfg, demos, rng, sac.policy, seconds)
    best = max(rates, key=rates.__getitem__)
    configured = f"sac_{cfg.sac.precision}_{next(n for n, m in COMPILE_MODES.items() if m == cfg.sac.compile)}"
    return {
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device),
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "sac_updates_per_s": round(rates[f"{configured}_updates_per_s"], 2),
        "sac_precision": cfg.sac.precision,
        "sac_compile": cfg.sac.compile,
        **{key: round(rate, 2) for key, rate in rates.items()},
        "best": best.removeprefix("sac_").removesuffix("_updates_per_s"),
        "plain_sac_updates_per_s": round(plain_rate, 2),
        "cpu_sac_fp32_updates_per_s": round(cpu_rate, 2),
        "speedup_over_cpu": round(rates[best] / cpu_rate, 1),
        "reward_updates_per_s": round(reward_rate, 2),
        "reward_steps_per_update": reward_steps,
        "sac_batch": cfg.sac.batch_size,
        "paper_budget_sac_minutes": _minutes(paper_sac_updates(), rates[best]),
        "paper_budget_sac_minutes_on_cpu": _minutes(paper_sac_updates(), cpu_rate),
    }


def bench_scaling(cfg: ExperimentConfig, workers: Sequence[int], iterations: int = 6000) -> dict[str, Any]:
    """Env steps/s of local mode with each number of rollout workers, on a collection-bound schedule, and the
    replay actor's ingest ceiling (transitions/s from two writers).

    The schedule makes the learners nearly idle (one SAC update per 64 env steps, one reward update per
    192), so the figure is what the workers and the replay can move. Logical CPUs are sized so every
    actor is placed; on a small machine the workers share its cores.
    """
    import math
    import tempfile

    from distributed_irl.runs import read_metrics
    from distributed_irl.runtime.bench.replay import replay_ingest_rate
    from distributed_irl.runtime.driver import train_ray

    rows = []
    with tempfile.TemporaryDirectory() as root:
        for count in workers:
            rt = dataclasses.replace(cfg.runtime, num_rollout_workers=count)
            rt = dataclasses.replace(
                rt, num_cpus=max(os.cpu_count() or 1, math.ceil(count * rt.worker_cpus + rt.sac_cpus + rt.reward_cpus))
            )
            run = _bench_train(cfg, root, f"workers-{count}", iterations, min(cfg.train.warmup_steps, iterations // 4))
            train = dataclasses.replace(run.train, sac_every=64, reward_every=192, log_every=max(1, iterations // 12))
            run_dir, _ = train_ray(dataclasses.replace(run, runtime=rt, train=train), mode="local", progress=False)
            start_up = read_metrics(run_dir)[1]["iteration"]  # rates from the third line on
            rows.append({"workers": count, "env_steps_per_s": round(_steady_rate(run_dir, start_up, "env_steps"), 1)})
    return {
        "scaling": rows,
        "replay_ingest_transitions_per_s": round(replay_ingest_rate(cfg, num_writers=2), 1),
        "chunk_transitions": cfg.runtime.chunk_steps * cfg.train.num_envs,
    }


def _steady_rate(run_dir: Any, after_iteration: int, counter: str = "iteration") -> float:
    """`counter` (iterations, env steps) per second between the first and the last metrics line past
    `after_iteration`."""
    from distributed_irl.runs import read_metrics

    lines = [m for m in read_metrics(run_dir) if m["iteration"] > after_iteration]
    if len(lines) < 2:
        raise ValueError(
            f"--iterations: too short for a rate past the warm-up (iteration {after_iteration}); "
            "give more iterations or a smaller train.log_every"
        )
    first, last = lines[0], lines[-1]
    return (last[counter] - first[counter]) / max(last["wall_time_s"] - first["wall_time_s"], 1e-9)


def _past_warmup(cfg: ExperimentConfig, warmup_steps: int) -> int:
    """The iteration after which a benchmark run's rate is read: the warm-up and one metrics window."""
    return warmup_steps // cfg.train.num_envs + cfg.train.log_every


def _bench_train(cfg: ExperimentConfig, root: str, name: str, iterations: int, warmup_steps: int) -> ExperimentConfig:
    """`cfg` (its objective, `train.algo`) as a run of `iterations` in `root`, checkpointed only at its end."""
    train = dataclasses.replace(
        cfg.train,
        iterations=iterations,
        warmup_steps=warmup_steps,
        runs_dir=root,
        checkpoint_every=iterations,
        name=name,
    )
    return dataclasses.replace(cfg, train=train)


def bench_system(cfg: ExperimentConfig, iterations: int = 3000, warmup_steps: int = 1000) -> dict[str, Any]:
    """The config's objective (`train.algo`, ReplayIRL by default) in local and in serial mode on this machine,
    against the standalone SAC update rate.

    Both runs use `cfg` (paper network sizes by default) with the given budget; their rates are
    averaged over the metrics lines after warm-up, and the local ratio takes the SAC learner's updates/s
    (`local_sac_updates_per_s`), the bottleneck's own rate. The standalone rate is measured just before and just
    after the local run and averaged, since a shared host's speed drifts over minutes, and once more beside
    a busy core (`sac_rate_beside_busy_core`); where that costs more than 5 %, the local ratio is judged
    against the busy rate (`ratio_judged_against`). Local mode's SAC learner reports where its time went
    (`local_sac_time`) and /proc what each process used (`local_cpu_cores`). Run directories go to a
    temporary folder.
    """
    import tempfile

    from distributed_irl.runs import read_metrics, run_dir_path
    from distributed_irl.runtime.bench.cpu import CpuMeter
    from distributed_irl.runtime.driver import train_ray
    from distributed_irl.runtime.serial import train_serial

    after = _past_warmup(cfg, warmup_steps)
    before = sac_update_rate(cfg)
    busy = sac_rate_beside_busy_core(cfg)
    with tempfile.TemporaryDirectory() as root:
        local_cfg = _bench_train(cfg, root, "local", iterations, warmup_steps)

        metrics = run_dir_path(local_cfg) / "metrics.jsonl"

        def steady() -> bool:  # past the warm-up and not yet at the final line
            line = _last_line(metrics)
            return line is not None and after < line["iteration"] < iterations

        with CpuMeter(steady) as meter:
            local_dir, _ = train_ray(local_cfg, mode="local", progress=False)
        later = sac_update_rate(cfg)  # next to the local run: the host's speed drifts over minutes
        local = _steady_rate(local_dir, after)
        # The ratio's rate: over a short window the env steps (iterations) run ahead of the SAC learner at its
        # start, by up to the replay's error buffer, and are caught up at its end, so they understate it.
        local_sac = _steady_rate(local_dir, after, counter="sac_updates")
        lines = [m for m in read_metrics(local_dir) if m["iteration"] > after]
        serial_dir, _ = train_serial(_bench_train(cfg, root, "serial", iterations, warmup_steps), progress=False)
        serial = _steady_rate(serial_dir, after)
    standalone = (before + later) / 2
    interference = 1 - busy / standalone
    reference = busy if interference > 0.05 else standalone
    shares = ("wait", "relabel", "update", "publish", "cpu")
    # each window's updates x its calls' time per update (ms): the SAC learner's time updating and in its calls
    timed = [
        (m["sac_updates"] - before["sac_updates"], m["sac_update_ms"], m["sac_update_share"])
        for before, m in zip(lines, lines[1:])
        if m["sac_updates"] > before["sac_updates"] and m.get("sac_update_share")
    ]
    updates = sum(count for count, _, _ in timed)
    in_calls_s = sum(count * ms / share for count, ms, share in timed) / 1e3
    span = lines[-1]["wall_time_s"] - lines[0]["wall_time_s"]
    return {
        "local_iterations_per_s": round(local, 2),
        "local_sac_updates_per_s": round(local_sac, 2),
        "serial_iterations_per_s": round(serial, 2),
        "standalone_sac_updates_per_s": round(standalone, 2),
        "standalone_sac_before_after": [round(before, 2), round(later, 2)],
        "sac_rate_beside_busy_core": round(busy, 2),
        "busy_core_cost": round(interference, 3),
        "ratio_local_to_standalone_sac": round(local_sac / standalone, 3),
        "ratio_judged_against": "sac_rate_beside_busy_core" if reference is busy else "standalone_sac_updates_per_s",
        "ratio_local_to_reference": round(local_sac / reference, 3),
        "local_sac_time": {  # over the metrics lines whose window holds a SAC call
            name: round(float(np.mean(values)), 4)
            for name in shares
            if (values := [m[f"sac_{name}_share"] for m in lines if f"sac_{name}_share" in m])
        },
        "local_sac_between_calls": round(1 - in_calls_s / span, 4) if timed else None,
        # one update's time inside the local run against standalone: what its neighbourhood costs the update
        "local_sac_update_ms": round(sum(count * ms for count, ms, _ in timed) / updates, 2) if timed else None,
        "standalone_sac_update_ms": round(1e3 / standalone, 2),
        "local_cpu_cores": meter.cores(),
        "algo": cfg.train.algo,
        "num_rollout_workers": cfg.runtime.num_rollout_workers,
        "cpus": os.cpu_count(),
    }


def _last_line(path: Path) -> dict[str, Any] | None:
    """The last complete metrics line of a file being written, or None (no file, no complete line yet)."""
    import json

    try:
        text = path.read_text()
    except OSError:
        return None
    complete = text[: text.rfind("\n")].rsplit("\n", 1)[-1]
    try:
        return json.loads(complete) if complete else None
    except json.JSONDecodeError:
        return None


def sac_rate_beside_busy_core(cfg: ExperimentConfig, seconds: float = 5.0) -> float:
    """Standalone SAC updates/s on one core while a single-threaded fp32 GEMM loop keeps another core busy: what
    two busy cores cost each other on this host, with no runtime in between. Without a second core, the idle
    rate."""
    import multiprocessing

    if not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2:
        return sac_update_rate(cfg, seconds)
    cores = sorted(os.sched_getaffinity(0))
    context = multiprocessing.get_context("spawn")
    stop = context.Event()
    loop = context.Process(target=_gemm_loop, args=(cores[1], cfg.sac.batch_size, cfg.sac.hidden_sizes[0], stop))
    loop.start()
    try:
        return sac_update_rate(cfg, seconds)  # pinned to cores[0] (`one_core`)
    finally:
        stop.set()
        loop.join()


def _gemm_loop(core: int, rows: int, width: int, stop: Any) -> None:
    """Multiply (rows, width) by (width, width) fp32 matrices on `core`, one thread, until `stop` is set."""
    import torch

    os.sched_setaffinity(0, {core})
    torch.set_num_threads(1)
    a, b = torch.randn(rows, width), torch.randn(width, width)
    while not stop.is_set():
        for _ in range(50):
            a = torch.tanh(a @ b)


def _serial_rate(cfg: ExperimentConfig, after_iteration: int) -> float:
    """Train `cfg` serially (in a child process of `bench_jobs`) and return its steady iterations/s."""
    from distributed_irl.runtime.serial import train_serial

    run_dir, _ = train_serial(cfg, progress=False)
    return _steady_rate(run_dir, after_iteration)


def bench_jobs(cfg: ExperimentConfig, jobs: int, iterations: int = 3000, warmup_steps: int = 1000) -> dict[str, Any]:
    """Serial ReplayIRL runs side by side, as `scripts/reproduce_paper.sh --jobs` starts them: `jobs` at once
    (separate processes, seeds 0..jobs-1), each one's iterations/s against a lone run's (run before and
    after them, averaged)."""
    import multiprocessing
    import tempfile
    from concurrent.futures import ProcessPoolExecutor

    after = _past_warmup(cfg, warmup_steps)
    context = multiprocessing.get_context("spawn")  # a fresh interpreter each, like separate commands
    with tempfile.TemporaryDirectory() as root:

        def lone(name: str) -> float:
            run = _bench_train(cfg, root, name, iterations, warmup_steps)
            with ProcessPoolExecutor(1, mp_context=context) as pool:
                return pool.submit(_serial_rate, run, after).result()

        before = lone("lone-before")
        runs = [
            dataclasses.replace(_bench_train(cfg, root, f"job-{i}", iterations, warmup_steps), seed=i)
            for i in range(jobs)
        ]
        with ProcessPoolExecutor(jobs, mp_context=context) as pool:
            rates = list(pool.map(_serial_rate, runs, [after] * jobs))
        later = lone("lone-after")
    lone_rate = (before + later) / 2  # before and after the side-by-side runs: a shared host's speed drifts
    return {
        "lone_iterations_per_s": round(lone_rate, 2),
        "lone_before_after": [round(before, 2), round(later, 2)],
        "concurrent_iterations_per_s": [round(rate, 2) for rate in rates],
        "ratio_to_lone": [round(rate / lone_rate, 3) for rate in rates],
        "jobs": jobs,
        "cpus": os.cpu_count(),
    }


def bench_deploy(cfg: ExperimentConfig, num_people: int = 50, seconds: float = 3.0) -> dict[str, Any]:
    """`Navigator` control steps (risk features + the ONNX policy) for one robot among `num_people`, one core.

    The policy is the configured network at its initial weights (the cost does not depend on them).
    The robot walks toward a goal 10 m ahead through people placed uniformly within 6 m and walking
    at 1.3 m/s in random directions, so the features see near and far people alike.
    """
    with one_core():
        return _bench_deploy(cfg, num_people, seconds)


def _bench_deploy(cfg: ExperimentConfig, num_people: int, seconds: float) -> dict[str, Any]:
    import tempfile

    import torch

    from distributed_irl.deploy import DeployConstants, Navigator, onnx_policy_bytes
    from distributed_irl.nets.policy import TanhGaussianPolicy

    torch.manual_seed(cfg.seed)
    policy = TanhGaussianPolicy.from_config(observation_layout(cfg.env, cfg.features), cfg.sac)
    constants = DeployConstants.from_config(cfg)
    rng = np.random.default_rng(cfg.seed)
    radius = 6.0 * np.sqrt(rng.random(num_people))
    angle = rng.uniform(-np.pi, np.pi, num_people)
    start_people = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    walk = rng.uniform(-np.pi, np.pi, num_people)
    velocities = 1.3 * np.stack([np.cos(walk), np.sin(walk)], axis=1)
    with tempfile.TemporaryDirectory() as root:
        path = Path(root) / "policy.onnx"
        path.write_bytes(onnx_policy_bytes(policy.state_dict(), constants.to_json()))
        navigator = Navigator.from_onnx(path)
        pos, heading, goal, people = np.zeros(2), 0.0, np.array([10.0, 0.0]), start_people
        latencies = []
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            start = time.perf_counter_ns()
            command = navigator.step(pos, heading, goal, people, velocities)
            latencies.append(time.perf_counter_ns() - start)
            heading += command.heading_rate_rad_s * constants.dt_s
            pos = pos + command.speed_mps * constants.dt_s * np.array([np.cos(heading), np.sin(heading)])
            people = people + velocities * constants.dt_s
            if np.linalg.norm(goal - pos) < 0.5 or len(latencies) % 250 == 0:  # 10 s on: start the scene over
                pos, heading, people = np.zeros(2), 0.0, start_people
                navigator.reset()
    ms = np.array(latencies[1:]) / 1e6  # the first call pays onnxruntime's warm-up
    return {
        "steps_per_s": round(len(ms) / (ms.sum() / 1e3), 1),
        "p50_ms": round(float(np.percentile(ms, 50)), 4),
        "p99_ms": round(float(np.percentile(ms, 99)), 4),
        "max_ms": round(float(ms.max()), 4),
        "people": num_people,
        "features": navigator.num_features,
        "backend": "onnxruntime",
    }
