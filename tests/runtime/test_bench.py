"""The benchmarks' own pieces: the update's counted FLOPs against their closed form, the CPU meter on real
processes, and the cores kept for the SAC learner in local mode. No timings are asserted."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from distributed_irl.config import ExperimentConfig, load_config
from distributed_irl.runtime.bench.cpu import CpuMeter, cpu_by_role, role_of
from distributed_irl.runtime.bench.speed import _demo_batch, sac_update_flops
from distributed_irl.runtime.placement import off_cores, sac_cores

linux = pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="needs Linux's /proc and CPU affinity")


def test_an_updates_counted_flops_are_its_matmuls_in_closed_form(experiment_cfg: ExperimentConfig) -> None:
    """One hidden layer of H, batch B, F features, A = 2: every forward and backward matmul of the critic step
    (the targets and the policy at s', both critics, their weights' gradients) and of the actor step (the policy,
    both frozen critics, the gradient through their inputs into the policy)."""
    cfg = dataclasses.replace(
        load_config(None, ["sac.hidden_sizes=[8]", "sac.batch_size=16"]), data=experiment_cfg.data
    )
    demos, _ = _demo_batch(cfg)
    B, F, A, H = 16, demos.features.shape[1], 2, 8
    policy = 2 * B * (F * H + H * 2 * A)  # forward
    critic = 2 * B * ((F + A) * H + H)  # forward, one critic
    critic_grads = 2 * B * H + 2 * B * H + 2 * B * (F + A) * H  # last layer's input and weight, first's weight
    through_critic = 2 * B * H + 2 * B * (F + A) * H  # inputs only: the weights are frozen
    policy_grads = 2 * 2 * B * H * 2 * A + 2 * B * F * H  # last layer's input and weight, first's weight
    critic_step = policy + 2 * critic + 2 * critic + 2 * critic_grads
    actor_step = policy + 2 * critic + 2 * through_critic + policy_grads
    assert sac_update_flops(cfg) == critic_step + actor_step


def _burn(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


@linux
def test_cpu_by_role_counts_this_process_and_its_children_by_title() -> None:
    assert role_of("ray::_SACLearner.train") == "sac_learner"
    assert role_of("ray::_RolloutWorker") == "rollout_workers"
    assert role_of("ray::ReplayBuffer.sample_many") == "replay"
    assert role_of("/usr/bin/raylet --port") == "ray_system"
    before = cpu_by_role()
    child = multiprocessing.get_context("spawn").Process(target=_burn, args=(1.0,))
    child.start()
    time.sleep(0.5)
    during = cpu_by_role()
    child.join()
    # The child is someone else's (`ray_system`, by its title): it burns CPU only while it lives.
    assert during.get("ray_system", 0.0) > before.get("ray_system", 0.0)
    assert during["driver"] >= before["driver"] > 0.0


@linux
def test_cpu_meter_reads_cores_only_inside_the_window() -> None:
    window = {"open": False}
    child = multiprocessing.get_context("spawn").Process(target=_burn, args=(3.0,))
    with CpuMeter(lambda: window["open"], every_s=0.1) as meter:
        time.sleep(0.3)
        assert meter.first is None  # not started: nothing sampled
        child.start()
        time.sleep(1.5)  # past the child's start-up (its imports' threads), into its busy loop
        window["open"] = True
        time.sleep(0.8)
        window["open"] = False
        time.sleep(0.3)
    child.join()
    cores = meter.cores()
    assert cores is not None
    # The busy child held most of a core over the window; the total is the sum of the roles.
    assert 0.5 <= cores["ray_system"] <= 1.05
    assert cores["total"] == pytest.approx(sum(v for k, v in cores.items() if k != "total"), abs=2e-3)


@linux
def test_sac_cores_are_kept_only_in_local_mode_with_a_core_to_spare(experiment_cfg: ExperimentConfig) -> None:
    import ray

    cores = sorted(os.sched_getaffinity(0))
    cfg = experiment_cfg
    local = sac_cores(cfg, "local")
    if ray.is_initialized():  # a Ray started earlier in this process: its processes are not ours to pin
        assert local is None
    elif len(cores) >= 2:
        assert local == frozenset(cores[:1])
    else:
        assert local is None
    assert sac_cores(cfg, "cluster") is None
    off = load_config(None, ["runtime.pin_sac_learner=false"])
    assert sac_cores(off, "local") is None
    everything = load_config(None, [f"runtime.sac_cpus={len(cores)}"])
    assert sac_cores(everything, "local") is None  # nothing left for the rest


@linux
def test_off_cores_keeps_this_thread_and_its_children_off_and_restores(tmp_path: Path) -> None:
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        pytest.skip("needs two cores")
    kept = frozenset(cores[:1])
    with off_cores(kept):
        assert os.sched_getaffinity(0) == set(cores) - kept
        child = subprocess.run(
            [sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
            capture_output=True,
            text=True,
            check=True,
        )
        assert json.loads(child.stdout) == sorted(set(cores) - kept)  # what Ray's processes inherit
    assert os.sched_getaffinity(0) == set(cores)
    with off_cores(None):
        assert os.sched_getaffinity(0) == set(cores)


@linux
@pytest.mark.ray
@pytest.mark.slow
def test_a_local_run_pins_the_sac_learner_and_keeps_the_others_off_its_core(tiny_cfg: Any, tmp_path: Path) -> None:
    """A local-mode training from the command line (its own Ray): the SAC learner's calls run on the first core
    alone, every other actor's and its relabelling thread on the rest; the metrics say where the SAC learner's time
    went; the events go to stderr."""
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        pytest.skip("needs two cores")
    overrides = tiny_cfg.overrides(
        "train.name=pinned", "train.iterations=200", "train.log_every=50", "train.checkpoint_every=200",
        "runtime.worker_cpus=0.25", "runtime.reward_cpus=0.25", f"runtime.num_cpus={len(cores)}",
        "runtime.pin_sac_learner=true",
    )  # fmt: skip
    trained = subprocess.run(
        [sys.executable, "-m", "distributed_irl.cli", "train", "--mode", "local", *overrides],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert "actors_placed" in trained.stderr and "[distributed-irl]" not in trained.stdout  # events on stderr
    run = tmp_path / "pinned"
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]
    placed = next(e for e in events if e["event"] == "actors_placed")["cores"]
    assert placed["sac"] == cores[:1]
    assert placed["sac_relabel"] == cores[1:]  # relabelling runs beside the update, off its core
    others = [*placed["workers"], placed["reward"]]
    assert all(set(c).isdisjoint(cores[:1]) and set(c) <= set(cores) for c in others), placed
    lines = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    shares = [m for m in lines if "sac_update_share" in m]
    assert shares
    for m in shares:
        parts = [m[f"sac_{name}_share"] for name in ("wait", "relabel", "update", "publish")]
        assert all(0.0 <= p <= 1.0 for p in parts) and sum(parts) <= 1.0 + 1e-6
        assert 0.0 < m["sac_cpu_share"] <= 1.05  # CPU time over wall time, two clocks
        assert m["sac_update_ms"] > 0.0
