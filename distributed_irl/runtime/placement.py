"""Where the runtime's actors run: joining or starting Ray, and the placement group of one training."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import ray
from ray.util.placement_group import get_current_placement_group
from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

from distributed_irl.config import ConfigError, ExperimentConfig
from distributed_irl.objectives import make_objective


def connect(cfg: ExperimentConfig, mode: str) -> bool:
    """Start (local) or join (cluster) Ray; returns True if this call started it. Reuses an initialised Ray."""
    if ray.is_initialized():
        return False
    threads = str(cfg.train.torch_threads)
    # Tune trials keep the working directory, so the configs' relative data paths resolve.
    env = {"env_vars": {"OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads, "RAY_CHDIR_TO_TRIAL_DIR": "0"}}
    if mode == "local":
        # A fresh instance on this machine only: no dashboard, the node advertised on loopback (and, when
        # LOOPBACK_ONLY_ENV was set before Ray was imported, every server bound to it).
        ray.init(
            address="local",
            num_cpus=cfg.runtime.num_cpus,
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            runtime_env=env,
            log_to_driver=True,
        )
    else:
        ray.init(address=cfg.runtime.address, runtime_env=env, log_to_driver=True)
    return True


def sac_cores(cfg: ExperimentConfig, mode: str) -> frozenset[int] | None:
    """The cores kept for the SAC learner (`runtime.pin_sac_learner`): the first int(sac_cpus) of this process's,
    in local mode when Ray is not yet running here and a core is left for the rest; else None."""
    if mode != "local" or not cfg.runtime.pin_sac_learner or ray.is_initialized():
        return None
    if not hasattr(os, "sched_getaffinity"):  # not Linux
        return None
    cores, count = sorted(os.sched_getaffinity(0)), int(cfg.runtime.sac_cpus)
    return frozenset(cores[:count]) if 1 <= count < len(cores) else None


@contextmanager
def off_cores(cores: frozenset[int] | None) -> Iterator[None]:
    """This thread, and every process it starts (Ray's, whose workers inherit the mask), kept off `cores` inside
    the block; the affinity is restored after. None: nothing changes."""
    if cores is None:
        yield
        return
    saved = os.sched_getaffinity(0)
    os.sched_setaffinity(0, saved - cores)
    try:
        yield
    finally:
        os.sched_setaffinity(0, saved)


def start_actor(cls: type, options: dict[str, Any], *args: Any, **kwargs: Any) -> Any:
    """`cls` started as a Ray actor with `options`. Its handle is typed `Any`: the driver calls its methods
    with `.remote`, which Ray's stubs cannot express for a class's own methods."""
    handle: Any = ray.remote(cls).options(**options).remote(*args, **kwargs)
    return handle


def learner_gpus(cfg: ExperimentConfig) -> dict[str, float]:
    """The share of a GPU each learner actor asks of the Ray cluster it is joining ("sac", and "reward" for an
    objective that learns a reward), as RLlib's num_gpus_per_learner: `runtime.sac_gpus` / `runtime.reward_gpus` for
    a learner whose device is cuda, or auto on a cluster with a GPU free for it; 0 on the CPU.

    Refused in one line (a ConfigError naming the keys) before any actor starts: cuda:N (Ray, not the config,
    picks a learner's GPU), and GPUs the cluster does not have (Ray would leave the learner pending for ever).
    """
    rt = cfg.runtime
    learners = {"sac": ("sac.device", cfg.sac.device, "runtime.sac_gpus", rt.sac_gpus)}
    if make_objective(cfg).learns_reward:
        learners["reward"] = ("irl.device", cfg.irl.device, "runtime.reward_gpus", rt.reward_gpus)
    for key, device, _, _ in learners.values():
        if device.startswith("cuda:"):
            raise ConfigError(f"{key}: {device}: in a Ray run Ray picks the learner's GPU; ask for cuda")
    asks = {name: share if device == "cuda" else 0.0 for name, (_, device, _, share) in learners.items()}
    if all(device == "cpu" for _, device, _, _ in learners.values()):
        return asks
    total = float(ray.cluster_resources().get("GPU", 0.0))
    if sum(asks.values()) > total:
        on_gpu = [(key, share_key, share) for key, device, share_key, share in learners.values() if device == "cuda"]
        keys = ", ".join(f"{key}=cuda" for key, _, _ in on_gpu)
        shares = ", ".join(f"{share_key}={share:g}" for _, share_key, share in on_gpu)
        has = f"{total:g}; lower the shares (fractions share a GPU)" if total else "none"
        raise ConfigError(f"{keys}: {sum(asks.values()):g} GPU asked of Ray ({shares}), and this Ray cluster has {has}")
    free = total - sum(asks.values())
    for name, (_, device, _, share) in learners.items():  # auto: a GPU where one is free, else the CPU
        if device == "auto" and share <= free:
            asks[name], free = share, free - share
    return asks


def actor_bundles(cfg: ExperimentConfig) -> list[dict[str, float]]:
    """The CPUs (and a learner's GPU share, `learner_gpus`) of each actor that holds a share, in placement-group
    bundle order: workers, SAC, reward."""
    rt = cfg.runtime
    gpus = learner_gpus(cfg)
    bundles = [{"CPU": rt.worker_cpus} for _ in range(rt.num_rollout_workers)]
    bundles.append({"CPU": rt.sac_cpus, **({"GPU": gpus["sac"]} if gpus["sac"] else {})})
    if "reward" in gpus:
        bundles.append({"CPU": rt.reward_cpus, **({"GPU": gpus["reward"]} if gpus["reward"] else {})})
    return bundles


def _bundle_placements(cfg: ExperimentConfig) -> list[dict[str, Any]]:
    """Each actor's scheduling options (and a learner's `num_gpus`), in bundle order: checked against the cluster's
    GPUs (`learner_gpus`) before any actor starts, and pinning each actor to its own bundle when the driver runs in
    a placement group.

    Left to Ray, an actor may land in any bundle with room, and a 0.25-CPU worker in the SAC
    learner's 0.5-CPU bundle leaves the learner pending for ever: the bundles are assigned here.
    The driver's own bundles (a Tune trial's first one) come before the actors'.
    """
    bundles = actor_bundles(cfg)
    gpus = [{"num_gpus": bundle["GPU"]} if bundle.get("GPU") else {} for bundle in bundles]
    group = get_current_placement_group()
    if group is None:  # spread the workers over the nodes; the learners go where there is room
        workers = cfg.runtime.num_rollout_workers
        return [{"scheduling_strategy": "SPREAD"} if i < workers else gpus[i] for i in range(len(bundles))]
    specs = [
        {name: float(spec.get(name, 0.0)) for name in ("CPU", "GPU") if name == "CPU" or spec.get(name)}
        for spec in group.bundle_specs
    ]
    offset = len(specs) - len(bundles)
    if offset < 0 or specs[offset:] != [{k: float(v) for k, v in b.items()} for b in bundles]:
        raise ValueError(
            f"runtime: the placement group's bundles {specs} do not end with this config's actor bundles {bundles}"
        )
    return [
        {
            "scheduling_strategy": PlacementGroupSchedulingStrategy(group, placement_group_bundle_index=offset + i),
            **gpus[i],
        }
        for i in range(len(bundles))
    ]
