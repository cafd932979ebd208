from __future__ import annotations

import dataclasses

import numpy as np

from distributed_irl.config import ExperimentConfig
from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.crowd_nav import CrowdNavEnv
from distributed_irl.envs.demos import demos_cache_path, load_demos, load_expert_steps
from distributed_irl.features.neighbours import NEIGHBOUR_DIM, OWN_DIM
from distributed_irl.features.risk import feature_dim


def test_demos_cover_every_pedestrian_and_are_cached(experiment_cfg: ExperimentConfig) -> None:
    cfg = experiment_cfg
    demos = load_demos("students003", cfg.data, cfg.env, cfg.features)
    scene = load_scene("students003", cfg.data)
    assert demos.num_episodes == scene.num_pedestrians
    assert demos.features.shape == (demos.episode_offsets[-1], feature_dim(cfg.features))
    lengths = np.diff(demos.episode_offsets)
    expected = [min(scene.track_length(p), cfg.env.max_steps + 1) for p in range(scene.num_pedestrians)]
    np.testing.assert_array_equal(lengths, expected)
    assert set(np.unique(demos.features)) <= {0.0, 1.0}
    again = load_demos("students003", cfg.data, cfg.env, cfg.features)
    np.testing.assert_array_equal(again.features, demos.features)
    assert np.all(demos.time_steps()[demos.episode_offsets[:-1]] == 0)


def test_demos_equal_the_env_observations_along_the_true_path(experiment_cfg: ExperimentConfig) -> None:
    cfg = experiment_cfg
    scene = load_scene("students001", cfg.data)
    demos = load_demos("students001", cfg.data, cfg.env, cfg.features)
    env = CrowdNavEnv(scene, cfg.env, cfg.features)
    same, total = 0, 0
    for pedestrian in (0, 40, 120):
        obs, _ = env.reset(options={"pedestrian": pedestrian})
        expert = demos.episode(pedestrian)
        observed = [obs]
        for _ in range(len(expert) - 1):
            obs, _, terminated, truncated, _ = env.step(env.ground_truth_action())
            observed.append(obs)
            if terminated or truncated:
                break
        observed_arr = np.array(observed)
        np.testing.assert_array_equal(observed_arr[0], expert[0])
        same += int(np.all(observed_arr == expert[: len(observed_arr)], axis=1).sum())
        total += len(observed_arr)
    # Identical but where the tracker had to clip a turn or a speed beyond the action limits.
    assert same / total > 0.97


def test_demos_with_a_goal_distance_block_are_cached_apart(experiment_cfg: ExperimentConfig) -> None:
    cfg = experiment_cfg
    edges = (0.25, 0.5, 1.0, 2.0)
    features_cfg = dataclasses.replace(cfg.features, goal_distance_edges_m=edges)
    default_path = demos_cache_path("students003", cfg.data, cfg.env, cfg.features)
    path = demos_cache_path("students003", cfg.data, cfg.env, features_cfg)
    assert path != default_path and path.parent == default_path.parent
    default = load_demos("students003", cfg.data, cfg.env, cfg.features)
    demos = load_demos("students003", cfg.data, cfg.env, features_cfg)
    assert path.exists() and default_path.exists()
    assert default.features.shape[1] == 80 and demos.features.shape[1] == 85
    np.testing.assert_array_equal(demos.features[:, :80], default.features)
    np.testing.assert_array_equal(demos.episode_offsets, default.episode_offsets)
    # Each state's bin is its distance to the goal along the pedestrian's true path; a track that fits the
    # episode cap ends at its goal, in the first bin.
    scene = load_scene("students003", cfg.data)
    for pedestrian in (0, 40, 120):
        _, positions, _ = scene.track(pedestrian)
        expert = demos.episode(pedestrian)
        distance = np.linalg.norm(positions[-1] - positions[: len(expert)], axis=1)
        np.testing.assert_array_equal(expert[:, 80:].argmax(axis=1), np.searchsorted(edges, distance, "right"))
        np.testing.assert_array_equal(expert[:, 80:].sum(axis=1), 1.0)
    assert demos.episode(0)[-1, 80] == 1.0 and demos.reached_goal[0]


def test_under_the_neighbour_observation_the_reward_sees_the_same_demos(experiment_cfg: ExperimentConfig) -> None:
    """The demonstrations (the reward's) keep the risk features and their cache; the expert steps behaviour cloning
    learns from carry the policy's neighbour observation of the same states."""
    cfg = experiment_cfg
    env_cfg = dataclasses.replace(cfg.env, observation="neighbours", num_neighbours=3)
    assert demos_cache_path("students003", cfg.data, env_cfg, cfg.features) == demos_cache_path(
        "students003", cfg.data, cfg.env, cfg.features
    )
    risk = load_demos("students003", cfg.data, cfg.env, cfg.features)
    demos = load_demos("students003", cfg.data, env_cfg, cfg.features)
    np.testing.assert_array_equal(demos.features, risk.features)
    steps = load_expert_steps("students003", cfg.data, env_cfg, cfg.features)
    plain = load_expert_steps("students003", cfg.data, cfg.env, cfg.features)
    assert steps.obs.shape == (len(plain.obs), 80 + OWN_DIM + 3 * NEIGHBOUR_DIM)
    np.testing.assert_array_equal(steps.obs[:, :80], plain.obs)
    np.testing.assert_array_equal(steps.action, plain.action)
    # Along its own path an expert is at its recorded speed: the own state's speed is the track's step over dt.
    scene = load_scene("students003", cfg.data)
    _, positions, _ = scene.track(0)
    speeds = np.linalg.norm(np.diff(positions, axis=0), axis=1) / scene.dt
    np.testing.assert_allclose(steps.obs[1 : len(speeds), 80 + 3], speeds[: len(speeds) - 1], rtol=1e-5)
