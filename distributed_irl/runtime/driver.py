"""The actor-learner runtime on Ray, its driver loop: the same shells as serial mode, each in its own process.

Rollout workers (`RolloutWorker`) collect chunks of transitions with their policy copy and write
each chunk into the `ReplayBuffer` actor themselves; the driver only schedules them and reads a
receipt (counts, finished episodes' statistics, the policy version). The SAC learner actor pulls batches from
the replay (several requests in flight), relabels them with the latest reward weights and
updates; the reward learner actor pulls whole episodes and updates the reward net. Weights go out
as one `ray.put` object per publication, tagged with a version, and the same reference is handed
to every consumer. The replay's rate limits keep the paper's ratios (one SAC update per env step,
one reward update per `reward_every` env steps), so asynchrony changes speed, not the algorithm.

Faults: a rollout worker whose process dies is restarted by Ray (`max_restarts`) and gets the
latest weights with its next chunk; a learner or replay actor that dies makes the driver rebuild
all three from the last checkpoint (replay snapshot included). A killed driver is continued with
`--resume`. Checkpoints are taken at a consistent cut: the driver drains every call in flight.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import ray
from ray.exceptions import ActorUnavailableError, RayActorError, RayTaskError
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
from tqdm import tqdm

from distributed_irl.actors.replay import ReplayBuffer
from distributed_irl.config import ExperimentConfig
from distributed_irl.runs import (
    MetricsLogger,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from distributed_irl.runtime.loop import MetricsWindow, env_step_budget
from distributed_irl.runtime.placement import _bundle_placements, connect
from distributed_irl.runtime.ray_actors import _RewardLearner, _RolloutWorker, _SACLearner
from distributed_irl.runtime.serial import (
    finished_line,
    replay_kwargs,
    run_seeds,
    start_run,
    worker_kwargs,
)
from distributed_irl.types import TransitionBatch, Weights

_WAIT_S = 0.05
_MAX_REBUILDS = 3
_MAX_RESTART_S = 300


class RayTrainer:
    """The driver: starts the actors, moves chunks, schedules learner calls, logs and checkpoints."""

    def __init__(self, cfg: ExperimentConfig, run_dir: Path, progress: bool = True) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.progress = progress
        rt = cfg.runtime
        self.irl = cfg.train.algo != "sac_handcrafted"
        seeds = run_seeds(cfg)
        self.placements = _bundle_placements(cfg)
        # Torch inside each worker follows OMP_NUM_THREADS (set in the runtime env) = train.torch_threads.
        worker_cls = ray.remote(_RolloutWorker)
        self.workers = [
            worker_cls.options(
                num_cpus=rt.worker_cpus, max_restarts=rt.max_worker_restarts, max_task_retries=0, **self.placements[i]
            ).remote(**worker_kwargs(cfg, seeds, i, rt.num_rollout_workers))
            for i in range(rt.num_rollout_workers)
        ]
        self._start_stateful_actors()
        self.budget = env_step_budget(cfg.train)
        train = cfg.train
        self.target_sac = max(0, (self.budget - train.warmup_steps) // train.sac_every)
        if train.algo == "replay_irl":
            self.target_reward = max(0, (self.budget - train.warmup_steps) // train.reward_every)
        elif train.algo == "det_medirl":
            self.target_reward = train.iterations
        else:
            self.target_reward = 0
        self.inserted = 0
        """Transitions in the replay: the largest count a receipt reported (receipts may come out of order)."""
        self.replay_open = True
        """Whether the replay took more chunks at the last receipt; asked afresh when no chunk is in flight."""
        self.rollout_steps = 0
        self.sac_updates = 0
        self.reward_updates = 0
        self.elapsed_s = 0.0
        self.worker_restarts = 0
        self.actor_rebuilds = 0
        self.sent_versions = [-1] * len(self.workers)
        """Policy version last sent to each worker."""
        self.used_versions = [-1] * len(self.workers)
        self.worker_processes: list[str | None] = [None] * len(self.workers)
        """Process of each worker's last chunk (None: unknown, or its death was already counted)."""
        """Policy version each worker's last chunk was collected with."""
        self.window = MetricsWindow()

    def _start_stateful_actors(self) -> None:
        rt = self.cfg.runtime
        # The replay lives on the driver's node, so its snapshots land in the run directory.
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        kwargs = replay_kwargs(self.cfg, run_seeds(self.cfg), error_buffer=rt.error_buffer)
        self.replay = ray.remote(ReplayBuffer).options(num_cpus=0, scheduling_strategy=here).remote(**kwargs)
        placements = self.placements[rt.num_rollout_workers :]  # SAC, then reward
        self.sac = ray.remote(_SACLearner).options(num_cpus=rt.sac_cpus, **placements[0]).remote(self.cfg, self.replay)
        self.reward = (
            ray.remote(_RewardLearner).options(num_cpus=rt.reward_cpus, **placements[1]).remote(self.cfg, self.replay)
            if self.irl
            else None
        )
        self.policy_ref = ray.get(self.sac.publish.remote())
        self.policy_version = ray.get(self.policy_ref).version
        self.reward_ref = ray.get(self.reward.publish.remote()) if self.reward is not None else None

    # ------------------------------------------------------------------ counters, logs, events

    @property
    def iteration(self) -> int:
        train = self.cfg.train
        return self.reward_updates if train.algo == "det_medirl" else self.inserted // train.num_envs

    @property
    def env_steps(self) -> int:
        return self.inserted + self.rollout_steps

    def done(self) -> bool:
        return (
            self.inserted >= self.budget
            and self.sac_updates >= self.target_sac
            and self.reward_updates >= self.target_reward
        )

    def event(self, kind: str, quiet: bool = False, **details: Any) -> None:
        """Append an event (a fault, a recovery, a checkpoint) to events.jsonl; say it on stderr unless quiet."""
        record = {"time": time.strftime("%Y-%m-%dT%H:%M:%S"), "event": kind, "iteration": self.iteration, **details}
        with (self.run_dir / "events.jsonl").open("a") as handle:
            handle.write(json.dumps(record) + "\n")
        if not quiet:
            tqdm.write(f"[distributed-irl] {kind}: {details}")

    def counters(self, rates: dict[str, float]) -> dict[str, Any]:
        lag = [self.policy_version - v for v in self.used_versions if v >= 0]
        return {
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "sac_updates": self.sac_updates,
            "reward_updates": self.reward_updates,
            **rates,
            "wall_time_s": round(self.elapsed_s, 3),
            "weight_lag": float(np.mean(lag)) if lag else None,
            "worker_restarts": self.worker_restarts,
        }

    # ------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict[str, Any]:
        ray.get(self.sac.settle.remote())
        states = ray.get([self.sac.state_dict.remote(), self.replay.state_dict.remote()])
        return {
            "iteration": self.iteration,
            "inserted": self.inserted,
            "rollout_steps": self.rollout_steps,
            "env_steps": self.env_steps,
            "elapsed_s": self.elapsed_s,
            "episodes": self.window.state_dict(),
            "sac": states[0],
            "reward": ray.get(self.reward.state_dict.remote()) if self.reward is not None else None,
            "replay": states[1],
            "workers": [],
        }

    def checkpoint(self) -> Path:
        """A consistent cut: called only with no learner or worker call in flight."""
        return save_checkpoint(
            self.run_dir, self.iteration, self.state_dict(), lambda path: ray.get(self.replay.save.remote(str(path)))
        )

    def load_state_dict(self, state: dict[str, Any], replay_path: Path | None) -> None:
        self.inserted = int(state["inserted"])
        self.rollout_steps = int(state["rollout_steps"])
        self.elapsed_s = float(state["elapsed_s"])
        self.window.load_state_dict(state["episodes"])
        calls = [
            self.sac.load_state_dict.remote(state["sac"]),
            self.replay.restore.remote(str(replay_path) if replay_path is not None else None, state["replay"]),
        ]
        if self.reward is not None:
            calls.append(self.reward.load_state_dict.remote(state["reward"]))
        ray.get(calls)
        self.sac_updates = int(state["sac"]["num_updates"])
        self.reward_updates = int(state["reward"]["num_updates"]) if state["reward"] is not None else 0
        self.policy_ref = ray.get(self.sac.publish.remote())
        self.policy_version = ray.get(self.policy_ref).version
        if self.reward is not None:
            self.reward_ref = ray.get(self.reward.publish.remote())

    def rebuild_from_checkpoint(self, reason: str) -> None:
        """A learner or the replay died: start all three afresh from the last checkpoint (or from scratch)."""
        if self.actor_rebuilds >= _MAX_REBUILDS:
            raise RuntimeError(f"{self.run_dir}: giving up after {self.actor_rebuilds} rebuilds; last: {reason}")
        for handle in (self.sac, self.reward, self.replay):
            if handle is not None:
                ray.kill(handle, no_restart=True)
        before = self.env_steps
        self._start_stateful_actors()
        folder = latest_checkpoint(self.run_dir)
        if folder is not None:
            state, replay_path = load_checkpoint(folder)
            self.load_state_dict(state, replay_path)
        else:
            self.inserted = self.rollout_steps = self.sac_updates = self.reward_updates = 0
        self.sent_versions = [-1] * len(self.workers)  # the policy went back to the checkpoint's
        self.actor_rebuilds += 1
        self.event(
            "learners_restored",
            reason=reason,
            checkpoint=folder.name if folder else None,
            lost_transitions=before - self.env_steps,  # collected since the checkpoint: collected again
        )

    # ------------------------------------------------------------------ the loop

    def placement(self) -> dict[str, Any]:
        """The node of each actor (the first 8 hex digits of its id): where the workers and learners run."""
        actors = {"sac": self.sac, **({"reward": self.reward} if self.reward is not None else {})}
        nodes = ray.get([w.node_id.remote() for w in self.workers] + [a.node_id.remote() for a in actors.values()])
        short = [node[:8] for node in nodes]
        here = str(ray.get_runtime_context().get_node_id())[:8]
        return {
            "driver": here,
            "replay": here,  # pinned to the driver's node (its snapshots go to the run directory)
            "workers": short[: len(self.workers)],
            **dict(zip(actors, short[len(self.workers) :])),
        }

    def run(self, logger: MetricsLogger) -> dict[str, Any]:
        cfg, rt, train = self.cfg, self.cfg.runtime, self.cfg.train
        self.event("actors_placed", **self.placement())
        total = train.iterations
        bar = tqdm(
            total=total,
            initial=min(self.iteration, total),
            desc=f"{train.algo} (ray)",
            unit="it",
            disable=not self.progress,
            mininterval=1.0,
        )
        pending: dict[Any, tuple[str, int]] = {}
        sac_launched, reward_launched = self.sac_updates, self.reward_updates  # a resumed run starts from its counters
        failures = [0] * len(self.workers)
        restarting = [0] * len(self.workers)
        """Calls that failed since the worker last answered (each waits a second; `_MAX_RESTART_S` is too many)."""
        answered = [True] * len(self.workers)
        """Whether the worker's process answered since its last failure. A failed call to such a process is a
        death; after one, the worker is asked for its process id until the restarted one answers, and only
        then given chunks again, so a restarted process that dies at once is a death too."""
        chunk_size = rt.chunk_steps * train.num_envs
        next_log = (self.iteration // train.log_every + 1) * train.log_every
        next_checkpoint = (self.iteration // train.checkpoint_every + 1) * train.checkpoint_every
        mark = {
            "time": time.perf_counter(),
            "iteration": self.iteration,
            "env": self.env_steps,
            "sac": self.sac_updates,
            "reward": self.reward_updates,
        }
        line: dict[str, Any] = {}
        last = time.perf_counter()

        def in_flight(kind: str) -> int:
            return sum(1 for k, _ in pending.values() if k == kind)

        def launch_workers() -> None:
            if train.algo == "det_medirl" and in_flight("rollout"):
                return
            busy = {i for k, i in pending.values() if k in ("chunk", "rollout", "ping")}
            room = self.budget - self.inserted - chunk_size * in_flight("chunk")
            if room <= 0:
                return
            if not in_flight("chunk"):  # no receipt is coming to say when the replay reopens
                self.replay_open = ray.get(self.replay.can_insert.remote())
            if not self.replay_open:
                return
            for i, worker in enumerate(self.workers):
                if i in busy or room <= 0:
                    continue
                if not answered[i]:
                    pending[worker.process.remote()] = ("ping", i)
                    continue
                weights = self.policy_ref if self.sent_versions[i] < self.policy_version else None
                random = self.inserted + chunk_size * in_flight("chunk") < train.warmup_steps
                pending[worker.collect_into.remote(self.replay, rt.chunk_steps, random, weights)] = ("chunk", i)
                self.sent_versions[i] = self.policy_version
                room -= chunk_size

        def launch_learners() -> None:
            nonlocal sac_launched, reward_launched
            if not in_flight("sac") and sac_launched < self.target_sac:
                count = min(rt.sac_updates_per_call, self.target_sac - sac_launched)
                pending[self.sac.train.remote(count, self.reward_ref)] = ("sac", 0)
                sac_launched += count
            if self.reward is None or in_flight("reward") or reward_launched >= self.target_reward:
                return
            if train.algo == "replay_irl":
                count = min(rt.reward_updates_per_call, self.target_reward - reward_launched)
                pending[self.reward.train.remote(count, self.policy_ref)] = ("reward", 0)
                reward_launched += count
            elif not in_flight("rollout") and ray.get(self.replay.take_turn.remote("reward")):
                # det-MEDIRL: fresh deterministic roll-outs with the latest policy, then one reward step.
                rollouts = self.workers[0].rollout_episodes.remote(cfg.irl.num_agent_episodes, self.policy_ref)
                pending[rollouts] = ("rollout", 0)
                pending[self.reward.train_det_medirl.remote(rollouts)] = ("reward", 0)
                reward_launched += 1

        def drain() -> None:
            """Finish the calls in flight and launch none: a cut within one learner call and one chunk per worker.

            The replay is told it is draining, so a learner that its rate limit holds back returns at once
            with the updates it made, instead of waiting for chunks that come only after the cut (the
            reward learner waiting for its first episode while the writers wait for SAC would never end).
            """
            nonlocal sac_launched, reward_launched
            ray.get(self.replay.set_draining.remote(True))
            while pending:
                for ref in ray.wait(list(pending), num_returns=1)[0]:
                    if ref in pending:
                        handle(ref)
            ray.get(self.replay.set_draining.remote(False))  # the replay a rebuild made is not draining anyway
            sac_launched, reward_launched = self.sac_updates, self.reward_updates  # what a cut call did not make

        def handle(ref: Any) -> None:
            kind, index = pending.pop(ref)
            try:
                result = ray.get(ref)
            except RayActorError as exc:  # a process died; a RayTaskError (a bug) propagates
                if kind == "chunk" and isinstance(exc, RayTaskError):
                    # The worker lives: its write into the replay failed because the replay died.
                    rebuild(f"replay actor died under a worker's write: {type(exc).__name__}")
                    return
                if kind in ("chunk", "rollout", "ping"):
                    gone = kind == "ping" and not isinstance(exc, ActorUnavailableError)  # no restart left
                    if restarting[index] > _MAX_RESTART_S or gone:
                        raise RuntimeError(f"rollout worker {index} did not come back: {exc}") from exc
                    if kind != "ping" and answered[index]:
                        answered[index] = False
                        self.worker_restarts += 1
                        failures[index] += 1
                        if failures[index] > rt.max_worker_restarts + 1:
                            raise RuntimeError(f"rollout worker {index} keeps failing: {exc}") from exc
                        lost = chunk_size if kind == "chunk" else 0  # the chunk it was collecting
                        self.event("worker_restarted", worker=index, error=type(exc).__name__, lost_transitions=lost)
                    restarting[index] += 1
                    self.sent_versions[index] = -1  # the restarted worker needs the weights again
                    self.worker_processes[index] = None  # counted: its next process is no new death
                    time.sleep(1.0)  # give Ray the moment it needs to bring the process back
                    if kind == "rollout":
                        rebuild(f"roll-out worker {index} died during det-MEDIRL roll-outs")
                    return
                rebuild(f"{kind} actor died: {type(exc).__name__}")
                return
            if kind in ("chunk", "rollout", "ping"):
                if kind != "ping":  # a chunk, not an answer, ends a streak of deaths
                    failures[index] = 0
                restarting[index] = 0
                answered[index] = True
            if kind == "ping":
                self.worker_processes[index] = result  # the restarted process: its receipts are no new restart
            elif kind == "chunk":
                self.inserted = max(self.inserted, result.insert.num_inserted)
                self.replay_open = result.insert.can_insert
                self.window.add_episodes(result.episodes)
                version = result.policy_version
                before, self.worker_processes[index] = self.worker_processes[index], result.process
                if before is not None and result.process != before:
                    # Ray restarted the worker between two calls: no call failed, yet its process is new.
                    self.worker_restarts += 1
                    self.event("worker_restarted", worker=index, error="restarted between calls")
                if version < 0 <= self.sent_versions[index]:
                    self.sent_versions[index] = -1  # weights were sent, yet the chunk knows none: send them again
                self.used_versions[index] = version
            elif kind == "rollout":
                self.rollout_steps += result.num_env_steps
            elif kind == "sac":
                metrics, self.policy_ref = result
                self.sac_updates += len(metrics)
                self.policy_version = self.sac_updates
                for m in metrics:
                    self.window.record(m)
            elif kind == "reward":
                metrics, self.reward_ref = result
                self.reward_updates += len(metrics)
                for m in metrics:
                    self.window.record(m)

        def rebuild(reason: str) -> None:
            """Drop the calls in flight, rebuild learners and replay from the last checkpoint, relaunch from there."""
            nonlocal sac_launched, reward_launched
            drain_quietly()
            self.rebuild_from_checkpoint(reason)
            sac_launched, reward_launched = self.sac_updates, self.reward_updates

        def drain_quietly() -> None:
            for ref in list(pending):
                pending.pop(ref)
                try:
                    ray.get(ref, timeout=30)
                except Exception:  # noqa: BLE001 - the calls of a dead actor fail; they are rebuilt anyway
                    pass

        while not self.done():
            try:
                launch_learners()
                launch_workers()
            except RayActorError as exc:  # the replay, asked directly whether it takes chunks, has died
                rebuild(f"replay actor died: {type(exc).__name__}")
                continue
            if not pending:
                time.sleep(_WAIT_S)
                continue
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                if ref in pending:  # a rebuild may have dropped it
                    handle(ref)
            now = time.perf_counter()
            self.elapsed_s += now - last
            last = now
            bar.update(max(0, min(self.iteration, total) - bar.n))
            # The line at the budget waits for the learners to finish, so it holds the final counters.
            if (next_log <= self.iteration < total) or self.done():
                span = max(now - mark["time"], 1e-9)
                rates = {
                    "iterations_per_s": round((self.iteration - mark["iteration"]) / span, 2),
                    "env_steps_per_s": round((self.env_steps - mark["env"]) / span, 2),
                    "sac_updates_per_s": round((self.sac_updates - mark["sac"]) / span, 2),
                    "reward_updates_per_s": round((self.reward_updates - mark["reward"]) / span, 2),
                }
                line = self.window.line(self.counters(rates))
                logger.log(line)
                mark = {
                    "time": now,
                    "iteration": self.iteration,
                    "env": self.env_steps,
                    "sac": self.sac_updates,
                    "reward": self.reward_updates,
                }
                next_log = (self.iteration // train.log_every + 1) * train.log_every
                bar.set_postfix(
                    {k: f"{line[k]:.3g}" for k in ("success_rate", "feature_rmse") if line.get(k) is not None}
                )
            if (next_checkpoint <= self.iteration < total) or self.done():
                try:
                    cut = time.perf_counter()
                    drain()
                    folder = self.checkpoint()
                    self.event(
                        "checkpoint",
                        due=min(next_checkpoint, total),
                        folder=folder.name,
                        drain_s=round(time.perf_counter() - cut, 3),
                        quiet=True,
                    )
                except RayActorError as exc:  # the replay, asked directly while draining, or an actor in its snapshot
                    rebuild(f"an actor died during a checkpoint: {type(exc).__name__}")
                next_checkpoint = (self.iteration // train.checkpoint_every + 1) * train.checkpoint_every
                last = time.perf_counter()
        drain()
        bar.close()
        return line


def replay_ingest_rate(cfg: ExperimentConfig, num_writers: int = 2, seconds: float = 5.0) -> float:
    """Transitions/s one replay actor stores when `num_writers` actors push chunks at it as fast as it takes them.

    The chunks are `runtime.chunk_steps` x `train.num_envs` transitions of the configured feature
    size (the real shapes; the values do not matter), written with `add_chunk` as the workers do.
    Starts its own local Ray instance unless one is running.
    """
    started = connect(cfg, "local")
    try:
        kwargs = replay_kwargs(cfg, run_seeds(cfg))
        replay = ray.remote(ReplayBuffer).options(num_cpus=0).remote(**{**kwargs, "limits": {}, "budget": None})
        size = cfg.runtime.chunk_steps * cfg.train.num_envs
        rng = np.random.default_rng(cfg.seed)
        dim = kwargs["obs_dim"]
        chunk = TransitionBatch(
            obs=(rng.random((size, dim)) < 0.1).astype(np.float32),
            action=rng.uniform(-1, 1, (size, 2)).astype(np.float32),
            reward=np.zeros(size, np.float32),
            next_obs=(rng.random((size, dim)) < 0.1).astype(np.float32),
            terminated=np.zeros(size, bool),
            truncated=np.arange(size) % 500 == 499,  # episodes end now and then, as in training
            step=np.arange(size, dtype=np.int64) % 500,
            episode_id=np.arange(size, dtype=np.int64) // 500,
            policy_version=np.zeros(size, np.int64),
            behaviour_log_prob=np.zeros(size, np.float32),
            collided=np.zeros(size, bool),
        )

        @ray.remote(num_cpus=0)
        def write(replay: Any, chunk: TransitionBatch, seconds: float) -> int:
            stored, end = 0, time.perf_counter() + seconds
            while time.perf_counter() < end:
                stored += ray.get(replay.add_chunk.remote(chunk)).stored
            return stored

        ray.get(replay.add_chunk.remote(chunk))  # the actor is up
        start = time.perf_counter()
        total = sum(ray.get([write.remote(replay, chunk, seconds) for _ in range(num_writers)]))
        rate = total / (time.perf_counter() - start)
        ray.kill(replay)
        return rate
    finally:
        if started:
            ray.shutdown()


def train_ray(
    cfg: ExperimentConfig,
    mode: str = "local",
    resume: Path | None = None,
    progress: bool = True,
    on_log: Callable[[dict[str, Any], Weights], None] | None = None,
) -> tuple[Path, dict[str, Any]]:
    """Train with every actor in its own process (`mode` local or cluster); `resume` continues a run.

    `on_log`, if given, gets every metrics line with the latest published policy weights.
    """
    cfg, run_dir, restored = start_run(cfg, resume)  # before Ray starts: bad input fails with nothing written
    finished = finished_line(cfg, run_dir, restored)
    if finished is not None:
        return run_dir, finished
    started = connect(cfg, mode)
    try:
        trainer = RayTrainer(cfg, run_dir, progress=progress)
        if restored is not None:
            trainer.load_state_dict(restored.state, restored.replay_path)
            trainer.event("resumed", checkpoint=restored.folder.name, pid=os.getpid())
        logger = MetricsLogger(
            run_dir,
            resume_iteration=trainer.iteration if resume is not None else None,
            on_log=None if on_log is None else lambda line: on_log(line, ray.get(trainer.policy_ref)),
        )
        try:
            last = trainer.run(logger)
        finally:
            logger.close()
        for handle in (*trainer.workers, trainer.sac, trainer.reward, trainer.replay):
            if handle is not None:
                ray.kill(handle, no_restart=True)
    finally:
        if started:
            ray.shutdown()
    return run_dir, last
