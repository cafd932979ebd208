"""Where the runtime's actors run: joining or starting Ray, and the placement group of one training."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import ray
from ray.util.placement_group import get_current_placement_group
from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

from distributed_irl.config import ExperimentConfig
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


def actor_bundles(cfg: ExperimentConfig) -> list[dict[str, float]]:
    """The CPUs of each actor that holds a share, in placement-group bundle order: workers, SAC, reward."""
    rt = cfg.runtime
    bundles = [{"CPU": rt.worker_cpus} for _ in range(rt.num_rollout_workers)]
    bundles.append({"CPU": rt.sac_cpus})
    if make_objective(cfg).learns_reward:
        bundles.append({"CPU": rt.reward_cpus})
    return bundles


def _bundle_placements(cfg: ExperimentConfig) -> list[dict[str, Any]]:
    """Scheduling options that pin each actor to its own bundle when the driver runs in a placement group.

    Left to Ray, an actor may land in any bundle with room, and a 0.25-CPU worker in the SAC
    learner's 0.5-CPU bundle leaves the learner pending for ever: the bundles are assigned here.
    The driver's own bundles (a Tune trial's first one) come before the actors'.
    """
    bundles = actor_bundles(cfg)
    group = get_current_placement_group()
    if group is None:  # spread the workers over the nodes; the learners go where there is room
        workers = cfg.runtime.num_rollout_workers
        return [{"scheduling_strategy": "SPREAD"} if i < workers else {} for i in range(len(bundles))]
    specs = [{"CPU": float(spec.get("CPU", 0.0))} for spec in group.bundle_specs]
    offset = len(specs) - len(bundles)
    if offset < 0 or specs[offset:] != bundles:
        raise ValueError(
            f"runtime: the placement group's bundles {specs} do not end with this config's actor bundles {bundles}"
        )
    return [
        {"scheduling_strategy": PlacementGroupSchedulingStrategy(group, placement_group_bundle_index=offset + i)}
        for i in range(len(bundles))
    ]
