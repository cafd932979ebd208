from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import distributed_irl  # noqa: F401  (registers the env)
from distributed_irl.cli import main
from distributed_irl.config import EnvConfig, ExperimentConfig, RewardConfig
from distributed_irl.data.scenes import Scene, load_scene
from distributed_irl.envs.crowd_nav import CrowdNavEnv
from distributed_irl.envs.crowd_nav_vec import CrowdNavVectorEnv
from distributed_irl.envs.render import write_video
from distributed_irl.envs.reward import handcrafted_reward
from distributed_irl.envs.simulator import CrowdCore, step_state


@pytest.fixture(scope="module")
def scene(experiment_cfg: ExperimentConfig) -> Scene:
    return load_scene("students001", experiment_cfg.data)


@pytest.fixture
def env(scene: Scene, experiment_cfg: ExperimentConfig) -> CrowdNavEnv:
    return CrowdNavEnv(scene, experiment_cfg.env, experiment_cfg.features)


def test_env_checker_passes(env: CrowdNavEnv) -> None:
    check_env(env, skip_render_check=True)


def test_registered_with_gymnasium(experiment_cfg: ExperimentConfig) -> None:
    env = gym.make("distributed_irl/CrowdNav-v0", scene="students003", data_cfg=experiment_cfg.data)
    obs, info = env.reset(seed=3)
    assert obs.shape == (80,) and obs.dtype == np.float32
    assert env.unwrapped.core.scene.name == "students003"


def _rollout(env: CrowdNavEnv, seed: int, steps: int) -> list[tuple[np.ndarray, float, bool, bool]]:
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [(obs, 0.0, False, False)]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        out.append((obs, reward, terminated, truncated))
        if terminated or truncated:
            obs, info = env.reset()
    return out


def test_same_seed_same_rollout(env: CrowdNavEnv, scene: Scene, experiment_cfg: ExperimentConfig) -> None:
    other = CrowdNavEnv(scene, experiment_cfg.env, experiment_cfg.features)
    a, b = _rollout(env, 7, 300), _rollout(other, 7, 300)
    for (oa, ra, ta, ua), (ob, rb, tb, ub) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert (ra, ta, ua) == (rb, tb, ub)


def test_reset_places_agent_on_the_replaced_pedestrian(env: CrowdNavEnv, scene: Scene) -> None:
    obs, info = env.reset(options={"pedestrian": 5})
    frames, positions, _ = scene.track(5)
    np.testing.assert_allclose(info["agent_pos"], positions[0])
    np.testing.assert_allclose(info["goal"], positions[-1])
    assert info["frame"] == frames[0] and info["step"] == 0
    # The replaced pedestrian is not among the others.
    assert np.all(info["distances"] > 0)
    heading = env.state.heading[0]
    direction = positions[np.argmax(np.linalg.norm(positions - positions[0], axis=1) >= 0.05)] - positions[0]
    assert np.cos(heading - np.arctan2(direction[1], direction[0])) > 0.999
    with pytest.raises(ValueError, match="pedestrian"):
        env.reset(options={"pedestrian": scene.num_pedestrians})


def test_kinematics_are_the_documented_unicycle() -> None:
    core_cfg = EnvConfig()
    from distributed_irl.envs.simulator import CrowdState

    one = np.ones(1)
    state = CrowdState(
        pedestrian=np.zeros(1, np.int64),
        frame=np.zeros(1, np.int64),
        step=np.zeros(1, np.int64),
        pos=np.zeros((1, 2)),
        prev_pos=np.zeros((1, 2)),
        heading=np.zeros(1),
        prev_heading=np.zeros(1),
        goal=np.ones((1, 2)),
        end_frame=1000 * one.astype(np.int64),
        num_collisions=np.zeros(1, np.int64),
        crowd={},
    )
    nxt = step_state(state, np.array([[1.0, 1.0]]), core_cfg, 0.04)  # full speed, full left turn
    turn = 1.5 * np.pi * 0.04
    np.testing.assert_allclose(nxt.heading, [turn])
    np.testing.assert_allclose(nxt.pos, [[1.5 * 0.04 * np.cos(turn), 1.5 * 0.04 * np.sin(turn)]])
    stop = step_state(state, np.array([[-1.0, -1.0]]), core_cfg, 0.04)
    np.testing.assert_allclose(stop.pos, [[0.0, 0.0]])
    np.testing.assert_allclose(stop.heading, [-turn])
    assert nxt.step[0] == 1 and nxt.frame[0] == 1


def test_ground_truth_actions_follow_the_true_path_and_reach_the_goal(env: CrowdNavEnv, scene: Scene) -> None:
    reached, fits, drifts = 0, 0, []
    for pedestrian in range(0, scene.num_pedestrians, 17):
        fits += scene.track_length(pedestrian) <= env.core.env_cfg.max_steps
        obs, info = env.reset(options={"pedestrian": pedestrian})
        episode = []
        while True:
            obs, reward, terminated, truncated, info = env.step(env.ground_truth_action())
            episode.append(np.linalg.norm(info["agent_pos"] - info["ground_truth_pos"]))
            if terminated or truncated:
                break
        reached += terminated and scene.track_length(pedestrian) <= env.core.env_cfg.max_steps
        drifts.append(np.mean(episode[:250]))
    assert fits >= 10 and reached == fits  # every track that fits in an episode ends at its goal
    assert np.median(drifts) < 0.01  # metres
    assert np.mean(drifts) < 0.05


def test_truncation_after_max_steps(scene: Scene, experiment_cfg: ExperimentConfig) -> None:
    env = CrowdNavEnv(scene, EnvConfig(max_steps=20), experiment_cfg.features)
    env.reset(options={"pedestrian": 0})
    for step in range(1, 21):
        _, _, terminated, truncated, info = env.step(np.array([-1.0, 0.0], np.float32))  # stand still
        assert not terminated and truncated == (step == 20)


def _walk_into_a_pedestrian(env: CrowdNavEnv | CrowdNavVectorEnv) -> dict[str, Any]:
    """Put the agent where another pedestrian will be at the next frame, stand still; the step's info."""
    import dataclasses

    env.reset(options={"pedestrian": 0} if isinstance(env, CrowdNavEnv) else {"pedestrians": np.array([0])})
    state = env.state
    ped_pos, _, mask = env.core.pedestrians_at(state.frame + 1, state.pedestrian)
    other = ped_pos[0][np.flatnonzero(mask[0])[0]]
    env.state = dataclasses.replace(state, pos=other[None].copy(), prev_pos=other[None].copy())
    action = np.array([-1.0, 0.0], np.float32)
    _, reward, terminated, truncated, info = env.step(action if isinstance(env, CrowdNavEnv) else action[None])
    return {"reward": reward, "terminated": terminated, "truncated": truncated, **info}


def test_collision_is_counted_and_does_not_end_the_episode(env: CrowdNavEnv, scene: Scene) -> None:
    info = _walk_into_a_pedestrian(env)
    assert info["collision"] and info["num_collisions"] == 1 and info["nearest_distance"] < 1e-9
    assert not info["terminated"] and not info["truncated"]
    assert info["reward"] == pytest.approx(-1.0, abs=0.01)  # R_col, with only a sliver of approach reward
    _, _, _, _, info = env.step(np.array([1.0, 0.0], np.float32))
    assert info["num_collisions"] == 1 + int(info["collision"])


def test_end_on_collision_ends_a_training_episode_but_never_an_evaluation(
    scene: Scene, experiment_cfg: ExperimentConfig
) -> None:
    import dataclasses

    from distributed_irl.eval.evaluate import Evaluator

    cfg = dataclasses.replace(experiment_cfg.env, end_on_collision=True)
    training = CrowdNavVectorEnv(1, scene, cfg, experiment_cfg.features, end_on_collision=True)  # as a worker builds it
    info = _walk_into_a_pedestrian(training)
    assert info["collision"][0] and info["collided"][0] and info["num_collisions"][0] == 1
    assert info["terminated"][0] and not info["truncated"][0] and info["goal_distance"][0] > cfg.goal_radius_m
    # Built from the same config, the env users and evaluation read run past the collision.
    info = _walk_into_a_pedestrian(CrowdNavEnv(scene, cfg, experiment_cfg.features))
    assert info["collision"] and not info["terminated"]
    evaluator = Evaluator(cfg, experiment_cfg.features, experiment_cfg.data, ["students001"])
    assert not evaluator.cores["students001"].end_on_collision  # evaluation counts every collision


def test_vector_env_matches_single_envs(scene: Scene, experiment_cfg: ExperimentConfig) -> None:
    num = 4
    short = EnvConfig(max_steps=60)  # so the comparison covers autoresets
    vector = CrowdNavVectorEnv(num, scene, short, experiment_cfg.features)
    singles = [CrowdNavEnv(scene, short, experiment_cfg.features) for _ in range(num)]
    obs, _ = vector.reset(seed=11)
    for i, single in enumerate(singles):
        single_obs, _ = single.reset(seed=11 + i)
        np.testing.assert_array_equal(obs[i], single_obs)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(200):
        actions = rng.uniform(-1, 1, size=(num, 2)).astype(np.float32)
        obs, reward, terminated, truncated, info = vector.step(actions)
        for i, single in enumerate(singles):
            single_obs, single_reward, t, u, single_info = single.step(actions[i])
            if t or u:
                ended += 1
                np.testing.assert_array_equal(info["final_obs"][i], single_obs)
                single_obs, _ = single.reset()
            np.testing.assert_array_equal(obs[i], single_obs)
            assert reward[i] == single_reward and terminated[i] == t and truncated[i] == u
            assert info["num_intimate"][i] == single_info["num_intimate"]
    assert ended >= num


def test_vector_env_autoresets_with_final_observation(scene: Scene, experiment_cfg: ExperimentConfig) -> None:
    vector = CrowdNavVectorEnv(3, scene, EnvConfig(max_steps=5), experiment_cfg.features)
    vector.reset(seed=0)
    for _ in range(4):
        _, _, _, truncated, info = vector.step(np.zeros((3, 2), np.float32))
        assert not truncated.any()
    obs, _, _, truncated, info = vector.step(np.zeros((3, 2), np.float32))
    assert truncated.all() and info["_final_obs"].all()
    assert np.all(vector.state.step == 0)  # fresh episodes started in the same step
    assert info["final_info"]["step"].tolist() == [5, 5, 5]


def test_handcrafted_reward_terms() -> None:
    cfg = RewardConfig()
    prev = np.zeros((4, 2))
    pos = np.array([[0.06, 0.0], [0.0, 0.06], [0.06, 0.0], [0.06, 0.0]])
    goal = np.array([[1.0, 0.0], [1.0, 0.0], [0.1, 0.0], [1.0, 0.0]])
    nearest = np.array([np.inf, np.inf, np.inf, 0.3])
    reward = handcrafted_reward(prev, pos, goal, nearest, 0.1, 0.1, cfg)
    np.testing.assert_allclose(reward, [0.006, 0.0, 0.006 + 1.0, 0.006 - 0.01 * 0.3])
    collide = handcrafted_reward(prev, pos, goal, np.array([0.15] * 4), 0.1, 0.1, cfg)
    np.testing.assert_allclose(collide[0], 0.006 - 1.0)
    monotone = handcrafted_reward(prev, pos, goal, nearest, 0.1, 0.1, RewardConfig(monotone_near_penalty=True))
    np.testing.assert_allclose(monotone[3], 0.006 - 0.01 * (0.4 - 0.3))


def test_info_intrusion_counts_match_distances(env: CrowdNavEnv) -> None:
    env.reset(seed=2)
    for _ in range(50):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        d = info["distances"]
        assert info["num_intimate"] == np.sum(d <= 0.5)
        assert info["num_personal"] == np.sum((d > 0.5) & (d <= 1.2))
        assert info["nearest_distance"] == (d.min() if len(d) else np.inf)
        if terminated or truncated:
            break


def test_render_and_video(scene: Scene, experiment_cfg: ExperimentConfig, tmp_path: Path) -> None:
    env = CrowdNavEnv(scene, experiment_cfg.env, experiment_cfg.features, render_mode="rgb_array")
    env.reset(options={"pedestrian": 3})
    frames = [env.render()]
    for _ in range(5):
        env.step(env.ground_truth_action())
        frames.append(env.render())
    assert frames[0].ndim == 3 and frames[0].dtype == np.uint8 and frames[0].shape[2] == 3
    assert frames[0].std() > 10  # the warped reference image, not a blank canvas
    assert not np.array_equal(frames[0], frames[-1])
    gif = write_video(frames, tmp_path / "episode.gif", fps=25)
    assert gif.stat().st_size > 1000
    with pytest.raises(ValueError, match="unsupported"):
        write_video(frames, tmp_path / "episode.avi", fps=25)


def test_render_refuses_a_bad_output_before_any_work(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "episode.avi"
    # Refused before the scene (unknown here, which would be the error otherwise) is looked up.
    assert main(["render", "--scene", "no_such_scene", "--pedestrian", "0", "--out", str(out)]) == 2
    assert (
        capsys.readouterr().err.strip()
        == f"distributed-irl: error: {out}: unsupported video format '.avi' (use .mp4 or .gif)"
    )
    assert not list(tmp_path.iterdir())


def test_core_pedestrians_appear_and_disappear_as_in_the_data(scene: Scene, experiment_cfg: ExperimentConfig) -> None:
    core = CrowdCore(scene, experiment_cfg.env, experiment_cfg.features)
    frames = np.array([100, 2000])
    _, _, mask = core.pedestrians_at(frames, np.array([-1, -1]))
    for row, frame in enumerate(frames):
        present = {
            p
            for p in range(scene.num_pedestrians)
            if scene.start_frames[p] <= frame < scene.start_frames[p] + scene.track_length(p)
        }
        assert mask[row].sum() == len(present)
