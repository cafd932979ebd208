"""The Ray actors of the runtime: the shells of `distributed_irl/components/` as Ray processes.

`_RolloutWorker` writes its chunks into the replay actor itself and answers with a `ChunkReceipt`;
`_SACLearner` and `_RewardLearner` pull their batches from the replay with requests kept in flight, on the
device their config key names (a GPU share Ray gave them, `placement.learner_gpus`).
The driver (`runtime/driver.py`) creates and schedules them.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, NamedTuple

import ray
import torch

from distributed_irl.components.builder import Builder
from distributed_irl.components.rollout import RolloutWorker
from distributed_irl.config import ExperimentConfig
from distributed_irl.registry import install_plugins
from distributed_irl.replay import InsertReceipt
from distributed_irl.types import EpisodeStats, Weights

_MIN_BACKOFF_S = 0.002
_MAX_BACKOFF_S = 0.05


class ChunkReceipt(NamedTuple):
    """What the driver hears of a chunk a worker wrote into the replay: no transitions."""

    insert: InsertReceipt
    episodes: list[EpisodeStats]
    """Statistics of the episodes that ended inside the chunk."""
    policy_version: int
    """Version of the weights that chose the chunk's last actions (-1: none yet)."""
    process: str
    """Ray's id of the worker process that wrote it: another id means Ray restarted the actor."""


def _on_given_device(cfg: ExperimentConfig, section: str) -> ExperimentConfig:
    """`cfg` with its `section` (sac or irl) learner's auto device made definite by what Ray gave this actor: cuda
    where it holds a GPU share (the placement asked for one: the cluster had one free), else cpu. Without a share
    the process may still see the machine's GPUs (Ray leaves CUDA_VISIBLE_DEVICES alone then), so torch's own
    view would be wrong."""
    part = getattr(cfg, section)
    if part.device != "auto":
        return cfg
    given = bool(ray.get_runtime_context().get_accelerator_ids().get("GPU"))
    return dataclasses.replace(cfg, **{section: dataclasses.replace(part, device="cuda" if given else "cpu")})


class _Located:
    """Lets the driver ask an actor which node and cores it runs on (`RayTrainer.placement`)."""

    def node_id(self) -> str:
        return str(ray.get_runtime_context().get_node_id())

    def process(self) -> str:
        """Ray's id of this process (as in `ChunkReceipt.process`): the driver's check that a restart is done."""
        return str(ray.get_runtime_context().get_worker_id())

    def cores(self) -> list[int] | None:
        """The cores the thread running its calls may use (None where the OS does not say: not Linux)."""
        return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None


class _RolloutWorker(RolloutWorker, _Located):
    """A rollout worker that writes its chunks into the replay actor itself (worker -> replay, one copy).

    The replay's handle comes with every call, so a worker that Ray restarts, or that outlives a
    rebuilt replay, always writes to the current one. `plugins` are the config's registered entries
    that are not built-ins (`registry.plugins`), registered here before the env is built.
    """

    def __init__(self, plugins: dict[str, dict[str, Any]], **kwargs: Any) -> None:
        install_plugins(plugins)
        super().__init__(**kwargs)

    def collect_into(self, replay: Any, num_steps: int, random: bool, weights: Weights | None) -> ChunkReceipt:
        chunk = self.collect(num_steps, random, weights)
        insert = ray.get(replay.add_chunk.remote(chunk.transitions))
        process = ray.get_runtime_context().get_worker_id()
        return ChunkReceipt(insert, chunk.episodes, int(chunk.transitions.policy_version[-1]), process)


class _SACLearner(_Located):
    """The SAC learner actor: pulls batches from the replay with requests kept in flight.

    With `cores`, the thread that runs its calls is pinned to them (Ray's own threads in the process keep
    their cores): with every other process of the run kept off them, nothing preempts the update. A second
    thread, on the process's other cores, relabels the next batch while the update runs on this one.
    """

    def __init__(
        self,
        cfg: ExperimentConfig,
        replay: Any,
        plugins: dict[str, dict[str, Any]],
        cores: frozenset[int] | None = None,
    ) -> None:
        others = os.sched_getaffinity(0) if cores is not None else None  # before this thread is pinned
        if cores is not None:
            os.sched_setaffinity(0, cores)  # pid 0: this thread only, on Linux
        # Relabelling (a no_grad forward pass of the reward net) overlaps the update; `torch.no_grad` is
        # per thread, and `relabel` sets it itself.
        self.relabeller = ThreadPoolExecutor(1, "relabel", initializer=_pin_thread, initargs=(others,))
        install_plugins(plugins)
        torch.set_num_threads(cfg.train.torch_threads)
        build = Builder(_on_given_device(cfg, "sac"))
        self.learner = build.sac_learner()
        self.clones = build.schedule.policy_data == "demos"
        """The `bc` objective: the updates read the demonstrations the learner holds, not the replay."""
        self.replay = replay
        self.batch_size = cfg.sac.batch_size
        self.prefetch = cfg.runtime.prefetch
        self.request: Any = None
        """The one request in flight: up to `prefetch` batches, as many as the rate limit grants."""
        self.ready: deque[Any] = deque()

    def _ask(self) -> None:
        self.request = self.replay.sample_many.remote(self.batch_size, self.prefetch, "sac")

    def train(self, num_updates: int, reward_weights: Weights | None) -> tuple[list[dict[str, float]], Any]:
        """`num_updates` updates (waiting on the replay's rate limit), then publish the policy once; fewer
        when the rate limit holds it back while the replay is draining."""
        if reward_weights is not None:
            self.learner.set_reward_weights(reward_weights)
        if self.clones:  # no replay batch and no rate limit: the budget is the driver's count of updates
            return [self.learner.clone_update() for _ in range(num_updates)], ray.put(self.learner.weights())
        metrics: list[dict[str, float]] = []
        backoff = _MIN_BACKOFF_S
        start, waited = time.perf_counter(), 0.0
        relabelling = updating = updating_cpu = 0.0
        if self.request is None:
            self._ask()
        relabelled_next: Future[Any] | None = None
        """The next update's batch, being relabelled with this call's reward weights."""
        while len(metrics) < num_updates:
            if not self.ready and relabelled_next is None:
                asked = time.perf_counter()
                granted = ray.get(self.request)
                self._ask()  # the next request travels while these batches train
                if not granted and ray.get(self.replay.stop_waiting.remote("sac")):
                    break  # a checkpoint's cut: the chunks these updates wait for come after it
                if not granted:  # rate-limited: the env has not paid for these updates yet
                    time.sleep(backoff)  # back off, so waiting does not eat the CPU the others need
                    backoff = min(2 * backoff, _MAX_BACKOFF_S)
                waited += time.perf_counter() - asked
                if not granted:
                    continue
                backoff = _MIN_BACKOFF_S
                self.ready.extend(granted)
            began = time.perf_counter()
            batch = self.learner.relabel(self.ready.popleft()) if relabelled_next is None else relabelled_next.result()
            # Only for an update of this call: the reward weights may change with the next one.
            relabelled_next = None
            if self.ready and len(metrics) + 1 < num_updates:
                relabelled_next = self.relabeller.submit(self.learner.relabel, self.ready.popleft())
            relabelled, began_cpu = time.perf_counter(), time.thread_time()
            metrics.append(self.learner.sac.update(batch))
            updating += time.perf_counter() - relabelled
            updating_cpu += time.thread_time() - began_cpu
            relabelling += relabelled - began
        published = time.perf_counter()
        weights = ray.put(self.learner.weights())
        # Where this call's time went, as shares of it: what the runtime costs the bottleneck.
        total = max(time.perf_counter() - start, 1e-9)
        shares = {
            "sac_wait_share": waited / total,
            "sac_relabel_share": relabelling / total,
            "sac_update_share": updating / total,
            "sac_publish_share": (time.perf_counter() - published) / total,
            # The update's CPU time over its wall time: below 1, the learner's core ran something else.
            "sac_cpu_share": updating_cpu / max(updating, 1e-9),
            "sac_update_ms": 1e3 * updating / max(len(metrics), 1),
        }
        for m in metrics:
            m.update(shares)
        return metrics, weights

    def publish(self) -> Any:
        return ray.put(self.learner.weights())

    def device(self) -> str:
        """The device its updates run on (cpu, cuda:0: the GPU Ray gave it, as this process sees it)."""
        return str(self.learner.sac.device)

    def relabel_cores(self) -> list[int] | None:
        """The cores of the thread that relabels (None where the OS does not say)."""
        return self.relabeller.submit(self.cores).result()

    def settle(self) -> None:
        """Drop the prefetched batches and refund the samples they took (before a checkpoint), so a
        restored run owes the rate limiter nothing."""
        granted = len(self.ready) + (len(ray.get(self.request)) if self.request is not None else 0)
        self.ready.clear()
        self.request = None
        ray.get(self.replay.refund.remote("sac", granted))

    def state_dict(self) -> dict[str, Any]:
        return self.learner.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.learner.load_state_dict(state)


def _pin_thread(cores: set[int] | None) -> None:
    """Keep the calling thread on `cores` (None: leave it where it is)."""
    if cores is not None:
        os.sched_setaffinity(0, cores)


class _RewardLearner(_Located):
    """The reward learner actor: pulls replay episodes (`train`) or gets fresh roll-outs (`train_on_rollouts`),
    as the objective's `reward_data` says."""

    def __init__(self, cfg: ExperimentConfig, replay: Any, plugins: dict[str, dict[str, Any]]) -> None:
        install_plugins(plugins)
        torch.set_num_threads(cfg.train.torch_threads)
        learner = Builder(_on_given_device(cfg, "irl")).reward_learner()
        assert learner is not None
        self.learner = learner
        self.replay = replay
        self.num_episodes = cfg.irl.num_agent_episodes

    def train(self, num_updates: int, policy_weights: Weights) -> tuple[list[dict[str, float]], Any]:
        self.learner.set_policy_weights(policy_weights)
        metrics: list[dict[str, float]] = []
        backoff = _MIN_BACKOFF_S
        while len(metrics) < num_updates:
            episodes = ray.get(self.replay.sample_episodes.remote(self.num_episodes, "reward"))
            if episodes is None and ray.get(self.replay.stop_waiting.remote("reward")):
                break  # a checkpoint's cut (see `_SACLearner.train`), or no episode will ever come
            if episodes is None:
                time.sleep(backoff)
                backoff = min(2 * backoff, _MAX_BACKOFF_S)
                continue
            backoff = _MIN_BACKOFF_S
            metrics.append(self.learner.update(episodes))
        return metrics, ray.put(self.learner.weights())

    def train_on_rollouts(self, rollouts: Any) -> tuple[list[dict[str, float]], Any]:
        """One reward update on roll-outs a worker made with the latest policy."""
        metrics = self.learner.update(rollouts.episodes)
        metrics["rollout_success_rate"] = float(rollouts.success.mean())
        return [metrics], ray.put(self.learner.weights())

    def publish(self) -> Any:
        return ray.put(self.learner.weights())

    def device(self) -> str:
        """The device its updates run on."""
        return str(self.learner.model.device)

    def set_policy_weights(self, weights: Weights) -> None:
        self.learner.set_policy_weights(weights)

    def state_dict(self) -> dict[str, Any]:
        return self.learner.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.learner.load_state_dict(state)
