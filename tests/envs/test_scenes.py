"""Training on several recordings: the env slots spread over the scenes, each slot exactly as a one-scene env
would run it, and the demonstrations of every scene."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from distributed_irl.components.builder import Builder
from distributed_irl.components.rollout import RolloutWorker
from distributed_irl.config import ConfigError, ExperimentConfig, load_config
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.crowd_nav_vec import CrowdNavVectorEnv
from distributed_irl.envs.demos import load_demos, training_demos
from distributed_irl.runtime.serial import train_serial

REPO = Path(__file__).resolve().parents[2]
SCENES = ("students003", "zara01")


def _cfg(experiment_cfg: ExperimentConfig, *overrides: str) -> ExperimentConfig:
    return dataclasses.replace(load_config(REPO / "configs" / "base.yaml", list(overrides)), data=experiment_cfg.data)


def test_the_zara_recordings_are_scenes_of_their_own(experiment_cfg: ExperimentConfig) -> None:
    counts = [load_scene(name, experiment_cfg.data).num_pedestrians for name in ("zara01", "zara02", "zara03")]
    assert sum(counts) == load_scene("zara", experiment_cfg.data).num_pedestrians  # the paper's zara: all three
    assert min(counts) > 100


@pytest.mark.parametrize("share", [0.0, 0.5])
def test_each_slot_runs_as_the_one_scene_env_of_its_scene_would(experiment_cfg: ExperimentConfig, share: float) -> None:
    """Slot i of a two-scene env runs in scene i mod 2: its episodes are step for step those of the same slot of a
    one-scene env of that scene seeded alike, through autoresets, among both crowds (`share` 0.5: the last half
    of the slots among the social force, in each scene)."""
    cfg = _cfg(experiment_cfg, "env.max_steps=30")
    scenes = [load_scene(name, cfg.data) for name in SCENES]
    both = CrowdNavVectorEnv(4, scenes, cfg.env, cfg.features, social_force_share=share)
    alone = [CrowdNavVectorEnv(2, scene, cfg.env, cfg.features, social_force_share=share) for scene in scenes]
    seed = 7
    obs = both.reset(seed=seed)[0]
    firsts = [env.reset(seed=[seed + k, seed + k + 2])[0] for k, env in enumerate(alone)]
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(70):
        for k, first in enumerate(firsts):
            np.testing.assert_array_equal(obs[k::2], first)
            assert both.state is not None and alone[k].state is not None
            np.testing.assert_array_equal(both.state.pos[k::2], alone[k].state.pos)
        action = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
        obs, reward, terminated, truncated, _ = both.step(action)
        steps = [env.step(action[k::2]) for k, env in enumerate(alone)]
        firsts = [step[0] for step in steps]
        for k, step in enumerate(steps):
            np.testing.assert_array_equal(reward[k::2], step[1])
        ended += int((terminated | truncated).sum())
    assert ended >= 4  # the slots went through autoresets
    assert both.state is not None
    for k, scene in enumerate(scenes):
        assert both.state.pedestrian[k::2].max() < scene.num_pedestrians
    if share:
        assert both.state.crowd["offset"].shape[1] == max(s.num_pedestrians for s in scenes)  # the widest scene's
        assert both.state.crowd["offset"][2:].any() and not both.state.crowd["offset"][:2].any()


def test_a_two_scene_worker_restores_exactly_and_learns_from_both_scenes(experiment_cfg: ExperimentConfig) -> None:
    overrides = ("env.scenes=[students003, zara01]", "env.social_force_share=0.5", "env.max_steps=40")
    cfg = _cfg(experiment_cfg, *overrides, "sac.hidden_sizes=[16]", "train.num_envs=4")
    worker = RolloutWorker(**Builder(cfg).worker_kwargs(0, 1))
    worker.collect(50, random=True)
    saved = worker.state_dict()
    ahead = worker.collect(50, random=True).transitions
    other = RolloutWorker(**Builder(cfg).worker_kwargs(0, 1))
    other.load_state_dict(saved)
    again = other.collect(50, random=True).transitions
    for field in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(again, field), getattr(ahead, field))
    # The reward learner's demonstrations are both scenes', episode after episode.
    demos = training_demos(list(cfg.env.scenes), cfg.data, cfg.env, cfg.features)
    parts = [load_demos(name, cfg.data, cfg.env, cfg.features) for name in SCENES]
    assert demos.num_episodes == sum(part.num_episodes for part in parts)
    np.testing.assert_array_equal(demos.features, np.concatenate([part.features for part in parts]))
    first = parts[0].num_episodes
    np.testing.assert_array_equal(demos.episode(first), parts[1].episode(0))
    np.testing.assert_array_equal(demos.episode(first - 1), parts[0].episode(first - 1))
    learner = Builder(cfg).reward_learner()
    assert learner is not None and learner.demos.num_episodes == demos.num_episodes


def test_an_unknown_or_repeated_training_scene_is_a_one_line_error() -> None:
    for value, message in (("[students001, nowhere]", "unknown scene 'nowhere'"), ("[zara01, zara01]", "twice")):
        with pytest.raises(ConfigError) as raised:
            load_config(None, [f"env.scenes={value}"])
        assert "env.scenes" in str(raised.value) and message in str(raised.value)
        assert len(str(raised.value).splitlines()) == 1


def test_a_replay_irl_run_on_two_scenes_trains_to_its_budget(tiny_cfg: Any) -> None:
    cfg = tiny_cfg("env.scenes=[students003, zara01]", "train.iterations=200", "train.name=two-scenes")
    run_dir, last = train_serial(cfg, progress=False)
    assert last["iteration"] == 200 and last["reward_updates"] > 0
    assert load_config(run_dir / "config.yaml").env.scenes == SCENES
