"""The social-force crowd (`env.crowd: social_force`): its force law, and how it moves UCY's recorded people."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from distributed_irl.config import DataConfig, EnvConfig, FeaturesConfig, SocialForceConfig
from distributed_irl.data.scenes import Scene, load_scene
from distributed_irl.envs.crowd_nav_vec import CrowdNavVectorEnv
from distributed_irl.envs.crowds import present_rows
from distributed_irl.envs.demos import compute_demos, load_demos
from distributed_irl.envs.rollouts import run_episodes, select
from distributed_irl.envs.simulator import CrowdCore
from distributed_irl.envs.social_force import anisotropy, elliptical_repulsion
from distributed_irl.eval.metrics import crowd_displacement
from distributed_irl.nets.policy import episode_actor

SCENE = "students003"


@pytest.fixture(scope="module")
def scene() -> Scene:
    return load_scene(SCENE, DataConfig())


def _core(scene: Scene, crowd: str = "social_force", **social_force: float) -> CrowdCore:
    env = EnvConfig(scene=SCENE, crowd=crowd, social_force=SocialForceConfig(**social_force))  # type: ignore[arg-type]
    return CrowdCore(scene, env, FeaturesConfig())


def test_a_still_source_repels_along_the_line_with_the_exponential_law() -> None:
    offset = np.array([[0.5, 0.0], [0.0, -1.2], [3.0, 0.0]])
    force = elliptical_repulsion(offset, np.zeros((3, 2)), strength=2.1, range_m=0.3, cutoff_m=2.0)
    # b = |r| for a still source: |F| = V0 / sigma exp(-|r| / sigma), away from the source.
    np.testing.assert_allclose(force[0], [2.1 / 0.3 * np.exp(-0.5 / 0.3), 0.0], rtol=1e-12)
    np.testing.assert_allclose(force[1], [0.0, -2.1 / 0.3 * np.exp(-1.2 / 0.3)], rtol=1e-12)
    np.testing.assert_array_equal(force[2], [0.0, 0.0])  # beyond the cutoff


def test_the_force_of_a_moving_source_is_minus_the_gradient_of_its_potential() -> None:
    rng = np.random.default_rng(0)
    offset = rng.uniform(-1.5, 1.5, (200, 2))
    step = rng.uniform(-0.6, 0.6, (200, 2))

    def potential(r: np.ndarray) -> np.ndarray:
        total = np.linalg.norm(r, axis=1) + np.linalg.norm(r - step, axis=1)
        b = 0.5 * np.sqrt(total**2 - np.sum(step**2, axis=1))
        return 2.1 * np.exp(-b / 0.3)

    h = 1e-6
    gradient = np.stack([(potential(offset + h * e) - potential(offset - h * e)) / (2 * h) for e in np.eye(2)], axis=1)
    keep = np.linalg.norm(offset, axis=1) > 0.05  # away from the source itself
    force = elliptical_repulsion(offset, step, strength=2.1, range_m=0.3, cutoff_m=10.0)
    np.testing.assert_allclose(force[keep], -gradient[keep], rtol=1e-5, atol=1e-7)
    # Ahead of a moving source it pushes harder than behind it, at the same distance.
    ahead = elliptical_repulsion(np.array([[1.0, 0.0]]), np.array([[0.5, 0.0]]), 2.1, 0.3, 10.0)
    behind = elliptical_repulsion(np.array([[-1.0, 0.0]]), np.array([[0.5, 0.0]]), 2.1, 0.3, 10.0)
    assert ahead[0, 0] > -behind[0, 0] > 0


def test_anisotropy_weighs_sources_ahead_fully_and_behind_by_lambda() -> None:
    walking = np.array([[1.0, 0.0]] * 4 + [[0.0, 0.0]])
    # The force points away from its source: a source ahead pushes backwards.
    force = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 2.0], [-1.0, 1.0], [1.0, 0.0]])
    weight = anisotropy(walking, force, least=0.5)
    np.testing.assert_allclose(weight, [1.0, 0.5, 0.75, 0.5 + 0.25 * (1 + np.sqrt(0.5)), 0.75])


def test_a_crowd_left_alone_follows_its_recorded_tracks(scene: Scene) -> None:
    pedestrians = np.arange(0, scene.num_pedestrians, 3)
    core = _core(scene)  # mutual repulsion on
    # The agent walks the replaced pedestrian's own path (the tracker): the recorded crowd already made room for
    # it, so it moves nobody beyond millimetres where the tracker keeps to the path (the human sometimes turns
    # faster than the agent can, and the agent then pushes its neighbours a little: 7 cm at most here).
    rollouts = run_episodes(core, pedestrians, episode_actor(core, None))
    drift = np.zeros(len(pedestrians))
    np.maximum.at(
        drift, rollouts.episodes.episode, np.linalg.norm(rollouts.trace.pos - rollouts.trace.ground_truth_pos, axis=1)
    )
    moved = crowd_displacement(rollouts.crowd_displacement)["crowd_displacement_max_m"]
    on_path = drift <= 0.05
    assert on_path.sum() >= 100  # of 120 (measured 107)
    assert moved[on_path].max() < 0.01  # measured 4.6 mm
    assert np.median(moved) < 0.002 and moved.max() < 0.1  # measured 0.9 mm and 7.2 cm

    # The agent 1 km away, standing still: everyone keeps to its recorded track exactly.
    state, _ = core.reset(pedestrians)
    away = state.pos + 1000.0
    state = dataclasses.replace(state, pos=away, prev_pos=away)
    replay = _core(scene, crowd="replay")
    for _ in range(200):  # 8 s, within every episode's data
        state, obs = core.step(state, np.tile([-1.0, 0.0], (len(pedestrians), 1)))
        assert state.crowd["offset"].max() == 0
        recorded = replay.observe(dataclasses.replace(state, crowd=replay.crowd.reset(state.pedestrian, state.frame)))
        np.testing.assert_array_equal(obs.distances, recorded.distances)


def test_a_pedestrian_on_a_collision_course_steps_aside(scene: Scene) -> None:
    core = _core(scene)
    state, _ = core.reset(np.array([10]))
    rows, mask = present_rows(scene, state.frame, state.pedestrian)
    rows = rows[0][mask[0]]
    fastest = int(np.argmax(np.linalg.norm(scene.velocities[rows], axis=1)))
    target = int(scene.sample_pedestrian[rows[fastest]])
    position, velocity = scene.positions[rows[fastest]], scene.velocities[rows[fastest]]
    ahead = position + 3.0 * velocity / np.linalg.norm(velocity)  # 3 m ahead, walking straight at it
    heading = np.array([np.arctan2(-velocity[1], -velocity[0])])
    state = dataclasses.replace(state, pos=ahead[None], prev_pos=ahead[None], heading=heading, prev_heading=heading)
    closest = np.inf
    for _ in range(100):
        state, _ = core.step(state, np.array([[1.0, 0.0]]))
        pos, _, present = core.crowd_at(state)
        them = (scene.sample_pedestrian[present_rows(scene, state.frame, state.pedestrian)[0][0]] == target) & present[
            0
        ]
        if them.any():
            closest = min(closest, float(np.linalg.norm(pos[0][them][0] - state.pos[0])))
    assert state.crowd["displacement_max"][0, target] > 0.1  # it gave way (measured 0.25 m)
    assert closest > core.env_cfg.pedestrian_diameter_m  # and no collision (measured 0.27 m)
    # In replay it walks through the agent.
    replayed = select(core.reset(np.array([10]))[0], np.array([0]))
    assert replayed.crowd["displacement_max"].max() == 0


def test_without_the_agents_push_the_crowd_is_the_replay_exactly(scene: Scene) -> None:
    reactive, replay = _core(scene, agent_strength_m2_s2=0.0), _core(scene, crowd="replay")
    pedestrians = np.arange(0, scene.num_pedestrians, 25)
    rng = np.random.default_rng(3)
    a, obs_a = reactive.reset(pedestrians)
    b, obs_b = replay.reset(pedestrians)
    for _ in range(200):
        action = rng.uniform(-1, 1, (len(pedestrians), 2))
        a, obs_a = reactive.step(a, action)
        b, obs_b = replay.step(b, action)
        np.testing.assert_array_equal(obs_a.features, obs_b.features)
        np.testing.assert_array_equal(obs_a.distances, obs_b.distances)
        np.testing.assert_array_equal(obs_a.reward, obs_b.reward)
    assert a.crowd["displacement_max"].max() == 0


def test_the_same_seed_gives_the_same_episodes() -> None:
    def run() -> list[np.ndarray]:
        env = CrowdNavVectorEnv(4, SCENE, EnvConfig(scene=SCENE, crowd="social_force"))
        out = [env.reset(seed=7)[0]]
        rng = np.random.default_rng(1)
        for _ in range(150):
            features, reward, *_ = env.step(rng.uniform(-1, 1, (4, 2)).astype(np.float32))
            out += [features, reward]
        assert env.state is not None
        return [*out, env.state.crowd["offset"]]

    first, second = run(), run()
    for x, y in zip(first, second, strict=True):
        np.testing.assert_array_equal(x, y)
    assert np.abs(first[-1]).max() > 0.01  # the crowd did react


def test_the_experts_walk_among_the_recorded_crowd_whichever_crowd_the_agent_trains_in(scene: Scene) -> None:
    data = DataConfig()
    reactive = load_demos(SCENE, data, EnvConfig(scene=SCENE, crowd="social_force"), FeaturesConfig())
    replayed = load_demos(SCENE, data, EnvConfig(scene=SCENE), FeaturesConfig())
    np.testing.assert_array_equal(reactive.features, replayed.features)
    fresh = compute_demos(_core(scene, crowd="replay"), EnvConfig().max_steps)
    np.testing.assert_array_equal(reactive.features, fresh.features)
