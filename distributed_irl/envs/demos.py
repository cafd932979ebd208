"""Expert demonstrations: each pedestrian's risk-feature trajectory along its true path.

The pedestrian plays the agent: its position per frame is the agent's, its heading the direction
of its last displacement (held while it stands still; at t = 0 the env's initial heading), and
the other pedestrians are those the env would show. The features come from the env core's own
`observe`, so demonstrations and agent observations are computed by the same code. Cached as
Parquet next to the scene, keyed by the scene's cache key and the feature and env configs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from distributed_irl.config import DataConfig, EnvConfig, FeaturesConfig, config_to_dict
from distributed_irl.data.scenes import load_scene, scene_cache_path, write_parquet_atomic
from distributed_irl.envs.simulator import STILL_DISTANCE_M, CrowdCore, CrowdState
from distributed_irl.types import EpisodeBatch

DEMOS_VERSION = 1


@dataclass(frozen=True)
class ExpertDemos:
    """Feature trajectories of every pedestrian of a scene, concatenated episode after episode."""

    scene: str
    features: np.ndarray
    """(S, F) float32 0/1 features."""
    episode_offsets: np.ndarray
    """(E+1,) int64: episode e is rows episode_offsets[e]:episode_offsets[e+1]; t restarts at 0."""
    pedestrians: np.ndarray
    """(E,) int64 the scene pedestrian index of each episode."""
    reached_goal: np.ndarray
    """(E,) bool: the whole track fits the env's episode cap, so the episode ends at its goal."""

    @property
    def num_episodes(self) -> int:
        return len(self.pedestrians)

    def episode(self, index: int) -> np.ndarray:
        """(T, F) features of one episode, t = 0..T-1."""
        return self.features[self.episode_offsets[index] : self.episode_offsets[index + 1]]

    def sample_episodes(self, num_episodes: int, rng: np.random.Generator, action_dim: int = 2) -> EpisodeBatch:
        """`num_episodes` expert episodes drawn uniformly, as the states at which the expert acted.

        An episode of T states contributes its first T - 1 (the last state takes no action), so
        expert and replay episodes cover the same kind of (state, action) steps. Actions are
        unobserved and left at zero; the expert density is a constant.
        """
        picks = rng.integers(self.num_episodes, size=num_episodes)
        starts = self.episode_offsets[picks]
        lengths = np.maximum(self.episode_offsets[picks + 1] - starts - 1, 1)
        episode = np.repeat(np.arange(num_episodes), lengths)
        step = np.arange(len(episode)) - np.repeat(np.cumsum(lengths) - lengths, lengths)
        obs = self.features[np.repeat(starts, lengths) + step]
        return EpisodeBatch(
            obs=obs,
            action=np.zeros((len(obs), action_dim), np.float32),
            step=step.astype(np.int64),
            episode=episode,
            num_episodes=num_episodes,
            behaviour_log_prob=np.zeros(len(obs), np.float32),
            terminated=self.reached_goal[picks],
            collided=np.zeros(num_episodes, bool),
        )

    def time_steps(self) -> np.ndarray:
        """(S,) int64 step index t of every row within its episode."""
        lengths = np.diff(self.episode_offsets)
        return np.arange(len(self.features)) - np.repeat(self.episode_offsets[:-1], lengths)


def expert_state(core: CrowdCore, pedestrian: int, max_steps: int) -> CrowdState:
    """The pedestrian's own path as a batch of T agent states (one per frame, t = 0..T-1)."""
    frames, positions, _ = core.scene.track(pedestrian)
    steps = min(len(frames), max_steps + 1)
    frames, positions = frames[:steps], positions[:steps]
    delta = np.diff(positions, axis=0)
    moving = np.linalg.norm(delta, axis=1) > STILL_DISTANCE_M
    raw = np.concatenate([[core.start_heading[pedestrian]], np.arctan2(delta[:, 1], delta[:, 0])])
    # Forward-fill the heading over frames where the pedestrian stands still.
    keep = np.concatenate([[True], moving])
    heading = raw[np.maximum.accumulate(np.where(keep, np.arange(steps), 0))]
    prev_index = np.maximum(np.arange(steps) - 1, 0)
    return CrowdState(
        pedestrian=np.full(steps, pedestrian, dtype=np.int64),
        frame=frames,
        step=np.arange(steps),
        pos=positions,
        prev_pos=positions[prev_index],
        heading=heading,
        prev_heading=heading[prev_index],
        goal=np.repeat(core.goal_pos[pedestrian][None], steps, axis=0),
        end_frame=np.full(steps, core.end_frame[pedestrian]),
        num_collisions=np.zeros(steps, dtype=np.int64),
        crowd=core.crowd.reset(np.full(steps, pedestrian, dtype=np.int64), frames),
    )


def compute_demos(core: CrowdCore, max_steps: int) -> ExpertDemos:
    """Features of every pedestrian's true path, at most `max_steps + 1` states each (the env's episode cap)."""
    chunks = []
    for pedestrian in range(core.scene.num_pedestrians):
        chunks.append(core.observe(expert_state(core, pedestrian, max_steps), at_reset=True).features)
    lengths = np.array([len(c) for c in chunks], dtype=np.int64)
    features = np.concatenate(chunks) if chunks else np.zeros((0, core.num_features), np.float32)
    return ExpertDemos(
        scene=core.scene.name,
        features=features,
        episode_offsets=np.concatenate([[0], np.cumsum(lengths)]),
        pedestrians=np.arange(core.scene.num_pedestrians, dtype=np.int64),
        reached_goal=lengths <= max_steps,
    )


class ExpertSteps(NamedTuple):
    """The (state, action) steps of a scene's demonstrations: what behaviour cloning learns from."""

    obs: np.ndarray
    """(N, F) float32 every state at which its pedestrian acted (each episode's last state takes no action)."""
    action: np.ndarray
    """(N, 2) float32 in [-1, 1]: the ground-truth tracker's action at that state."""


def tracker_actions(core: CrowdCore, max_steps: int) -> np.ndarray:
    """(S, 2) float32 the ground-truth tracker's action at every state of `compute_demos(core, max_steps)`, row
    for row: from the pedestrian's true state at t, the speed and turn that take it onto its true position at
    t + 1, within the action limits (a pedestrian standing still gets speed action -1). Cheap next to the
    features (under a second for students001), so computed on demand rather than cached."""
    chunks = [core.ground_truth_action(expert_state(core, p, max_steps)) for p in range(core.scene.num_pedestrians)]
    return np.concatenate(chunks).astype(np.float32) if chunks else np.zeros((0, 2), np.float32)


def load_expert_steps(
    scene: str, data_cfg: DataConfig, env_cfg: EnvConfig, features_cfg: FeaturesConfig
) -> ExpertSteps:
    """A scene's demonstrations (`load_demos`) as (state, tracker action) steps: the states at which the
    experts acted, as `ExpertDemos.sample_episodes` takes them, each with the tracker's action there."""
    demos = load_demos(scene, data_cfg, env_cfg, features_cfg)
    core = CrowdCore(load_scene(scene, data_cfg), dataclasses.replace(env_cfg, crowd="replay"), features_cfg)
    actions = tracker_actions(core, env_cfg.max_steps)
    if len(actions) != len(demos.features):
        raise ValueError(f"{scene}: {len(actions)} tracker actions for {len(demos.features)} demonstration states")
    acted = np.ones(len(actions), bool)
    acted[demos.episode_offsets[1:] - 1] = False
    # The policy's observation of the same states: the cached risk features, or (a neighbour observation, not
    # cached) the core's own.
    obs = demos.features if core.layout.num_neighbours == 0 else compute_demos(core, env_cfg.max_steps).features
    return ExpertSteps(obs[acted], actions[acted])


def demos_cache_path(scene: str, data_cfg: DataConfig, env_cfg: EnvConfig, features_cfg: FeaturesConfig) -> Path:
    """Where the demonstrations of `scene` are cached: the file name holds a digest of everything their features
    depend on (the scene's cache, every feature constant, the episode cap), so another feature config gets
    another file."""
    features = config_to_dict(features_cfg)
    if not features["goal_distance_edges_m"]:
        # No goal-distance block: the key is left out, so the default features keep their file.
        del features["goal_distance_edges_m"]
    key = json.dumps([DEMOS_VERSION, scene_cache_path(scene, data_cfg).name, features, env_cfg.max_steps])
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    return Path(data_cfg.cache_dir) / "demos" / f"{scene}-{digest}.parquet"


def load_demos(scene: str, data_cfg: DataConfig, env_cfg: EnvConfig, features_cfg: FeaturesConfig) -> ExpertDemos:
    """Expert demonstrations of a scene, built and cached on first use."""
    path = demos_cache_path(scene, data_cfg, env_cfg, features_cfg)
    if not path.exists():
        # The experts walk among the recorded crowd, whichever crowd the agent trains in; the reward reads their
        # risk features, whatever the policy observes.
        expert_cfg = dataclasses.replace(env_cfg, crowd="replay", observation="risk")
        core = CrowdCore(load_scene(scene, data_cfg), expert_cfg, features_cfg)
        demos = compute_demos(core, env_cfg.max_steps)
        lengths = np.diff(demos.episode_offsets)
        flat = pa.array(demos.features.astype(np.uint8).reshape(-1), pa.uint8())
        table = pa.table(
            {
                "pedestrian": pa.array(np.repeat(demos.pedestrians, lengths), pa.int32()),
                "t": pa.array(demos.time_steps(), pa.int32()),
                "features": pa.FixedSizeListArray.from_arrays(flat, demos.features.shape[1]),
            }
        )
        write_parquet_atomic(table, path)
    table = pq.read_table(path)
    pedestrian = table.column("pedestrian").to_numpy().astype(np.int64)
    width = table.schema.field("features").type.list_size
    features = table.column("features").combine_chunks().flatten().to_numpy().reshape(-1, width).astype(np.float32)
    starts = np.flatnonzero(table.column("t").to_numpy() == 0)
    offsets = np.concatenate([starts, [len(features)]]).astype(np.int64)
    return ExpertDemos(
        scene=scene,
        features=features,
        episode_offsets=offsets,
        pedestrians=pedestrian[starts],
        reached_goal=np.diff(offsets) <= env_cfg.max_steps,  # a track cut at the cap has max_steps + 1 states
    )


def training_demos(
    scenes: Sequence[str], data_cfg: DataConfig, env_cfg: EnvConfig, features_cfg: FeaturesConfig
) -> ExpertDemos:
    """The demonstrations of every scene a training runs in (`config.training_scenes`), episode after episode:
    the reward learner draws expert episodes uniformly over all of them."""
    parts = [load_demos(scene, data_cfg, env_cfg, features_cfg) for scene in scenes]
    if len(parts) == 1:
        return parts[0]
    lengths = np.concatenate([np.diff(part.episode_offsets) for part in parts])
    return ExpertDemos(
        scene="+".join(scenes),
        features=np.concatenate([part.features for part in parts]),
        episode_offsets=np.concatenate([[0], np.cumsum(lengths)]),
        pedestrians=np.concatenate([part.pedestrians for part in parts]),
        reached_goal=np.concatenate([part.reached_goal for part in parts]),
    )


def training_expert_steps(
    scenes: Sequence[str], data_cfg: DataConfig, env_cfg: EnvConfig, features_cfg: FeaturesConfig
) -> ExpertSteps:
    """`load_expert_steps` of every scene a training runs in, one after the other."""
    parts = [load_expert_steps(scene, data_cfg, env_cfg, features_cfg) for scene in scenes]
    return ExpertSteps(np.concatenate([p.obs for p in parts]), np.concatenate([p.action for p in parts]))
