"""Crowd models by name (`env.crowd`, `registry.CROWDS`): the built-ins, and a crowd defined in this file alone."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from distributed_irl.components.builder import Builder
from distributed_irl.components.rollout import RolloutWorker
from distributed_irl.config import ConfigError, EnvConfig, ExperimentConfig, load_config
from distributed_irl.data.scenes import Scene, load_scene
from distributed_irl.envs.crowd_nav import CrowdNavEnv
from distributed_irl.envs.crowd_nav_vec import CrowdNavVectorEnv
from distributed_irl.envs.crowds import ReplayCrowd, SocialForceCrowd, present_rows
from distributed_irl.envs.rollouts import run_episodes
from distributed_irl.envs.simulator import CrowdState
from distributed_irl.features.risk import risk_features
from distributed_irl.registry import CROWDS
from distributed_irl.runs import latest_checkpoint, load_checkpoint, read_metrics
from distributed_irl.runtime.serial import train_serial

REPO = Path(__file__).resolve().parents[2]
STANDING = "standing_still"


class StandingCrowd:
    """Everyone present at an episode's first frame stands still where it is then, to the episode's end;
    nobody else comes. Its displacement is how far each stands from where the recording has it."""

    def __init__(self, scene: Scene, env_cfg: EnvConfig) -> None:
        self.scene = scene

    def _present(self, pedestrian: np.ndarray, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(episode, who, row) of everyone the recording has at each frame, flat."""
        rows, mask = present_rows(self.scene, frame, pedestrian)
        episode, slot = np.nonzero(mask)
        row = rows[episode, slot]
        return episode, self.scene.sample_pedestrian[row], row

    def reset(self, pedestrian: np.ndarray, frame: np.ndarray) -> dict[str, np.ndarray]:
        shape = (len(frame), self.scene.num_pedestrians)
        pos, present = np.zeros((*shape, 2)), np.zeros(shape, bool)
        episode, who, row = self._present(pedestrian, frame)
        pos[episode, who] = self.scene.positions[row]
        present[episode, who] = True
        return {"pos": pos, "present": present, "displacement_max": np.zeros(shape)}

    def step(self, state: CrowdState) -> dict[str, np.ndarray]:
        episode, who, row = self._present(state.pedestrian, state.frame + 1)
        standing = state.crowd["present"][episode, who]
        episode, who, row = episode[standing], who[standing], row[standing]
        gap = np.linalg.norm(state.crowd["pos"][episode, who] - self.scene.positions[row], axis=1)
        displacement = state.crowd["displacement_max"].copy()
        displacement[episode, who] = np.maximum(displacement[episode, who], gap)
        return {**state.crowd, "displacement_max": displacement}

    def pedestrians(self, state: CrowdState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return state.crowd["pos"], np.zeros_like(state.crowd["pos"]), state.crowd["present"]

    def step_velocities(self, state: CrowdState) -> np.ndarray:
        return np.zeros_like(state.crowd["pos"])  # nobody moves

    def max_displacement(self, state: CrowdState) -> np.ndarray:
        return state.crowd["displacement_max"]


@pytest.fixture
def standing() -> Iterator[str]:
    CROWDS.register(STANDING, StandingCrowd)
    yield STANDING
    CROWDS.unregister(STANDING)


def _cfg(experiment_cfg: ExperimentConfig, *overrides: str) -> ExperimentConfig:
    return dataclasses.replace(load_config(REPO / "configs" / "base.yaml", list(overrides)), data=experiment_cfg.data)


def test_the_built_in_crowds_are_registered_by_name() -> None:
    assert {"replay", "social_force"} <= set(CROWDS.names())
    assert CROWDS.get("replay") is ReplayCrowd and CROWDS.get("social_force") is SocialForceCrowd


def test_an_unknown_crowd_is_a_one_line_config_error_naming_env_crowd() -> None:
    with pytest.raises(ConfigError) as raised:
        load_config(REPO / "configs" / "base.yaml", [f"env.crowd={STANDING}"])  # not registered outside the fixture
    message = str(raised.value)
    assert "\n" not in message
    assert message == (
        f"override 'env.crowd={STANDING}': env.crowd: must be one of {list(CROWDS.names())}, got {STANDING!r}"
    )


def test_a_crowd_registered_in_a_test_file_stands_still_while_the_replay_walks(
    standing: str, experiment_cfg: ExperimentConfig
) -> None:
    cfg = _cfg(experiment_cfg, f"env.crowd={standing}", "env.scene=students003")
    replay_cfg = dataclasses.replace(cfg.env, crowd="replay")
    env, replay = (
        CrowdNavEnv(None, cfg.env, cfg.features, cfg.data),
        CrowdNavEnv(None, replay_cfg, cfg.features, cfg.data),
    )
    assert isinstance(env.core.crowd, StandingCrowd) and isinstance(replay.core.crowd, ReplayCrowd)
    scene, pedestrian = env.core.scene, 40
    _, info = env.reset(options={"pedestrian": pedestrian})
    _, replay_info = replay.reset(options={"pedestrian": pedestrian})
    assert env.state is not None and replay.state is not None
    start_pos, _, start_mask = env.core.crowd_at(env.state)
    start = start_pos[0][start_mask[0]]
    # At the first frame both crowds are the recording: the same people, at the same distances.
    frame = scene.start_frames[pedestrian]
    assert len(start) == scene.frame_offsets[frame + 1] - scene.frame_offsets[frame] - 1 == 36
    np.testing.assert_array_equal(np.sort(info["distances"]), np.sort(replay_info["distances"]))

    rng = np.random.default_rng(0)
    replay_moved = 0.0
    for _ in range(150):  # 6 s, within the episode's data
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        features, _, terminated, truncated, info = env.step(action)
        replay.step(action)
        assert not (terminated or truncated)
        pos, vel, mask = env.core.crowd_at(env.state)
        np.testing.assert_array_equal(mask, start_mask)  # nobody comes, nobody leaves
        np.testing.assert_array_equal(pos[0][mask[0]], start)  # nobody moves
        assert not vel.any()
        s = env.state
        distances = np.linalg.norm(start - s.pos[0], axis=1)
        np.testing.assert_allclose(np.sort(info["distances"]), np.sort(distances), rtol=1e-12)
        assert info["nearest_distance"] == pytest.approx(distances.min(), rel=1e-12)
        expected = risk_features(
            s.pos, s.prev_pos, s.heading, s.prev_heading, s.goal, pos, vel, mask, cfg.features, env.core.dt
        )
        np.testing.assert_array_equal(features, expected[0])
        # The same people in the replay, where they are still recorded.
        replay_pos, _, replay_mask = replay.core.crowd_at(replay.state)
        rows, _ = present_rows(scene, replay.state.frame, replay.state.pedestrian)
        who = scene.sample_pedestrian[rows[0][replay_mask[0]]]
        same = env.state.crowd["present"][0, who]
        gap = np.linalg.norm(replay_pos[0][replay_mask[0]][same] - env.state.crowd["pos"][0, who[same]], axis=1)
        replay_moved = max(replay_moved, float(gap.max(initial=0.0)))
    assert replay_moved > 5.0  # metres: meanwhile the recorded people walked on (measured 7.1 m)


def test_the_crowds_own_displacement_reaches_the_episode_metrics(
    standing: str, experiment_cfg: ExperimentConfig
) -> None:
    cfg = _cfg(experiment_cfg, f"env.crowd={standing}", "env.scene=students003", "env.max_steps=100")
    env = CrowdNavEnv(None, cfg.env, cfg.features, cfg.data)
    core, scene = env.core, env.core.scene
    pedestrians = np.array([40, 41, 300])
    rollouts = run_episodes(core, pedestrians, lambda obs, state: core.ground_truth_action(state))
    for row, pedestrian in enumerate(pedestrians):
        first, length = scene.start_frames[pedestrian], rollouts.length[row]
        rows, mask = present_rows(scene, first[None], pedestrian[None])
        expected = np.zeros(scene.num_pedestrians)
        for p, position in zip(scene.sample_pedestrian[rows[0][mask[0]]], scene.positions[rows[0][mask[0]]]):
            frames, positions, _ = scene.track(int(p))
            during = (frames > first) & (frames <= first + length)
            expected[p] = np.linalg.norm(positions[during] - position, axis=1).max(initial=0.0)
        got = rollouts.crowd_displacement[row]
        seen = ~np.isnan(got)
        np.testing.assert_allclose(got[seen], expected[seen], rtol=1e-12, atol=0)
        assert expected[~seen].max(initial=0.0) == 0  # absent pedestrians are NaN, never a number
        assert got[seen].max() > 4.0  # metres: the recorded people walk on from where they stand (measured 5.0-6.5)


def test_a_crowd_registered_in_a_test_file_trains_serially_to_its_budget(standing: str, tiny_cfg: Callable) -> None:
    cfg = tiny_cfg("train.log_every=50", "train.checkpoint_every=100", "train.iterations=300", f"env.crowd={standing}")
    run_dir, last = train_serial(cfg, progress=False)
    assert [m["iteration"] for m in read_metrics(run_dir)] == [50, 100, 150, 200, 250, 300]
    assert last["iteration"] == 300 and last["env_steps"] == 300 and last["sac_updates"] == 200
    state, _ = load_checkpoint(latest_checkpoint(run_dir))  # type: ignore[arg-type]
    assert load_config(run_dir / "config.yaml").env.crowd == standing
    # The checkpoint carries the crowd's own state, one row per scene pedestrian.
    saved = state["workers"][0]["env_state"]
    width = load_scene(cfg.env.scene, cfg.data).num_pedestrians
    assert {name: tuple(saved[name].shape) for name in saved if name.startswith("crowd_")} == {
        "crowd_pos": (1, width, 2),
        "crowd_present": (1, width),
        "crowd_displacement_max": (1, width),
    }


def test_a_rollout_worker_restores_the_crowds_own_state_exactly(
    standing: str, experiment_cfg: ExperimentConfig
) -> None:
    cfg = _cfg(experiment_cfg, f"env.crowd={standing}", "sac.hidden_sizes=[16]", "env.max_steps=40", "train.num_envs=3")
    worker = RolloutWorker(**Builder(cfg).worker_kwargs(0, 1))
    worker.collect(30, random=True)
    saved = worker.state_dict()
    assert worker.env.state is not None and worker.env.state.crowd["displacement_max"].max() > 0
    ahead = worker.collect(60, random=True).transitions
    assert ahead.truncated.any()  # through autoresets (episodes of at most 40 steps)
    crowd = worker.env.state.crowd
    other = RolloutWorker(**Builder(cfg).worker_kwargs(0, 1))
    other.load_state_dict(saved)
    again = other.collect(60, random=True).transitions
    for field in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(again, field), getattr(ahead, field))
    assert other.env.state is not None and crowd.keys() == other.env.state.crowd.keys()
    for name, array in crowd.items():
        np.testing.assert_array_equal(other.env.state.crowd[name], array)


# ----------------------------------------------------------------------------- env.social_force_share


def _stepped_alike(
    envs: list[CrowdNavVectorEnv], steps: int, seed: int
) -> list[list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]]]:
    """Every step's outcome of `envs`, reset with one seed and given the same random actions."""
    for env in envs:
        env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    outcomes: list[list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]]] = [[] for _ in envs]
    for _ in range(steps):
        action = rng.uniform(-1, 1, (envs[0].num_envs, 2)).astype(np.float32)
        for env, outcome in zip(envs, outcomes, strict=True):
            outcome.append(env.step(action))
    return outcomes


def test_a_social_force_share_runs_its_slots_among_the_social_force_crowd(experiment_cfg: ExperimentConfig) -> None:
    cfg = _cfg(experiment_cfg, "env.scene=students003", "env.max_steps=40")
    scene = load_scene("students003", cfg.data)
    social_cfg = dataclasses.replace(cfg.env, crowd="social_force")
    mixed = CrowdNavVectorEnv(8, scene, cfg.env, cfg.features, social_force_share=0.25)
    replay = CrowdNavVectorEnv(8, scene, cfg.env, cfg.features)
    social = CrowdNavVectorEnv(8, scene, social_cfg, cfg.features)
    assert mixed.first_social_slot == 6 and isinstance(mixed.core.crowd, ReplayCrowd)
    assert mixed.social_core is not None and isinstance(mixed.social_core.crowd, SocialForceCrowd)
    assert replay.social_core is None and social.social_core is None
    # Slots 0-5 step as the replay's, slots 6 and 7 as the social-force crowd's, through autoresets (40 steps).
    ends = 0
    for got, in_replay, in_social in zip(*_stepped_alike([mixed, replay, social], 100, seed=3), strict=True):
        for part, replay_part, social_part in zip(got[:4], in_replay[:4], in_social[:4], strict=True):
            np.testing.assert_array_equal(part[:6], replay_part[:6])
            np.testing.assert_array_equal(part[6:], social_part[6:])
        info, replay_info, social_info = got[4], in_replay[4], in_social[4]
        for key in ("agent_pos", "goal_distance", "nearest_distance", "num_collisions", "pedestrian"):
            np.testing.assert_array_equal(info[key][:6], replay_info[key][:6])
            np.testing.assert_array_equal(info[key][6:], social_info[key][6:])
        ends += int(info.get("_final_obs", np.zeros(8, bool)).sum())
    assert ends == 16  # every slot ended twice
    # The agents pushed the crowd of a social-force slot aside (measured 5.6 cm), never that of a replay slot.
    assert mixed.state is not None and social.state is not None
    displacement = mixed.state.crowd["displacement_max"].max(axis=1)
    np.testing.assert_array_equal(displacement[:6], 0.0)
    np.testing.assert_array_equal(displacement[6:], social.state.crowd["displacement_max"].max(axis=1)[6:])
    assert displacement[6] > 0.05


def test_a_social_force_share_of_0_or_of_no_whole_slot_is_the_plain_env(experiment_cfg: ExperimentConfig) -> None:
    cfg = _cfg(experiment_cfg, "env.scene=students003", "env.max_steps=40")
    scene = load_scene("students003", cfg.data)
    plain = CrowdNavVectorEnv(8, scene, cfg.env, cfg.features)
    envs = [CrowdNavVectorEnv(8, scene, cfg.env, cfg.features, social_force_share=share) for share in (0.0, 0.06)]
    social_cfg = dataclasses.replace(cfg.env, crowd="social_force")
    among_it = CrowdNavVectorEnv(8, scene, social_cfg, cfg.features, social_force_share=0.5)  # every slot already
    assert all(env.social_core is None and env.first_social_slot == 8 for env in (*envs, among_it))
    outcomes = _stepped_alike([plain, *envs], 60, seed=5)
    for other in outcomes[1:]:
        for got, expected in zip(other, outcomes[0], strict=True):
            for part, plain_part in zip(got[:4], expected[:4], strict=True):
                np.testing.assert_array_equal(part, plain_part)
    assert plain.state is not None and plain.state.crowd == {}


@pytest.mark.parametrize("crowd", ["replay", STANDING])
def test_a_rollout_worker_with_a_social_force_share_restores_exactly(
    crowd: str, request: pytest.FixtureRequest, experiment_cfg: ExperimentConfig
) -> None:
    if crowd == STANDING:
        request.getfixturevalue("standing")  # a model with arrays of its own beside the social force's
    cfg = _cfg(
        experiment_cfg,
        f"env.crowd={crowd}",
        "env.social_force_share=0.25",
        "sac.hidden_sizes=[16]",
        "env.max_steps=40",
        "train.num_envs=8",
    )
    worker = RolloutWorker(**Builder(cfg).worker_kwargs(0, 1))
    assert worker.env.first_social_slot == 6
    worker.collect(30, random=True)
    saved = worker.state_dict()
    width = worker.env.core.scene.num_pedestrians
    assert saved["env_state"]["crowd_offset"].shape == (8, width, 2)  # every slot carries the social force's arrays
    assert worker.env.state is not None and worker.env.state.crowd["offset"][6:].any()
    ahead = worker.collect(60, random=True).transitions
    assert ahead.truncated.any()  # through autoresets (episodes of at most 40 steps)
    crowd_state = worker.env.state.crowd
    other = RolloutWorker(**Builder(cfg).worker_kwargs(0, 1))
    other.load_state_dict(saved)
    again = other.collect(60, random=True).transitions
    for field in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(again, field), getattr(ahead, field))
    assert other.env.state is not None and crowd_state.keys() == other.env.state.crowd.keys()
    for name, array in crowd_state.items():
        np.testing.assert_array_equal(other.env.state.crowd[name], array)
    np.testing.assert_array_equal(crowd_state["offset"][:6], 0.0)  # never moved in the other slots
