"""ONNX export and `Navigator`: the exported policy equals the torch one, and a navigator fed what a robot
perceives drives an env episode exactly as the env's own policy loop does."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from distributed_irl.cli import main
from distributed_irl.config import ExperimentConfig, save_config
from distributed_irl.deploy import METADATA_KEY, DeployConstants, Navigator, export_onnx, onnx_policy_bytes
from distributed_irl.envs.crowd_nav import CrowdNavEnv
from distributed_irl.features.neighbours import NEIGHBOUR_DIM, OWN_DIM, ObservationLayout, observation_layout
from distributed_irl.nets.policy import TanhGaussianPolicy
from distributed_irl.runs import load_policy
from distributed_irl.runtime.serial import train_serial

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

SCENE = "students003"


@pytest.fixture(scope="module", params=["risk", "neighbours"])
def trained_run(module_tiny_cfg: Any, request: pytest.FixtureRequest) -> Path:
    """One short training per observation, shared by the tests: they only read it."""
    observation = request.param
    cfg = module_tiny_cfg("train.iterations=150", f"train.name=deploy-{observation}", f"env.observation={observation}")
    run_dir, _ = train_serial(cfg, progress=False)
    return run_dir


def observations(layout: ObservationLayout, num: int, rng: np.random.Generator) -> np.ndarray:
    """`num` observations of `layout`: sparse binary risk features, then (with neighbours) a block of metres and
    m/s with a random set of neighbours present (none in the first row) and zeros for the padding."""
    obs = (rng.random((num, layout.dim)) < 0.15).astype(np.float32)
    if layout.num_neighbours:
        obs[:, layout.risk_dim :] = rng.normal(0.0, 2.0, (num, layout.dim - layout.risk_dim))
        block = obs[:, layout.risk_dim + OWN_DIM :].reshape(num, layout.num_neighbours, NEIGHBOUR_DIM)
        block[..., -1] = rng.random(block.shape[:2]) < 0.6
        block[0, :, -1] = 0.0
        block[block[..., -1] == 0] = 0.0
    obs[0, : layout.risk_dim] = 0.0
    return obs


@pytest.mark.parametrize("observation", ["risk", "neighbours", "risk_and_neighbours"])
def test_onnx_policy_equals_torch_on_1000_observations(
    experiment_cfg: ExperimentConfig, tmp_path: Path, observation: str
) -> None:
    cfg = dataclasses.replace(experiment_cfg, env=dataclasses.replace(experiment_cfg.env, observation=observation))
    constants = DeployConstants.from_config(cfg)
    torch.manual_seed(0)
    policy = TanhGaussianPolicy.from_config(constants.layout, cfg.sac)  # the paper's 2x256 policy
    with torch.no_grad():  # spread the outputs over the whole tanh range, saturated ends included
        policy.net[-1].weight.mul_(50.0)
    path = tmp_path / "policy.onnx"
    path.write_bytes(onnx_policy_bytes(policy.state_dict(), constants.to_json()))
    features = observations(constants.layout, 1000, np.random.default_rng(0))
    navigator = Navigator.from_onnx(path)
    onnx_actions = navigator._act(features)
    with torch.no_grad():
        torch_actions = policy.deterministic(torch.from_numpy(features)).numpy()
    assert onnx_actions.shape == (1000, 2)
    assert np.abs(torch_actions).max() > 0.99 and torch_actions.std() > 0.3  # not a constant policy
    np.testing.assert_allclose(onnx_actions, torch_actions, atol=1e-5, rtol=0)


def test_export_metadata_holds_the_run_constants(trained_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "exported" / "policy.onnx"
    summary = export_onnx(trained_run, out)
    cfg, _ = load_policy(trained_run)
    model = onnx.load(str(out))
    props = {p.key: p.value for p in model.metadata_props}
    meta = json.loads(props[METADATA_KEY])
    assert meta["dt_s"] == pytest.approx(1.0 / cfg.data.fps) == pytest.approx(0.04)
    assert meta["max_speed_mps"] == cfg.env.max_speed_mps
    assert meta["max_heading_rate_rad_s"] == cfg.env.max_heading_rate_rad_s
    assert meta["checkpoint"] == summary["checkpoint"] == "iter-000000150"
    assert Navigator.from_onnx(out).constants == DeployConstants.from_config(cfg)
    assert summary["features"] == observation_layout(cfg.env, cfg.features).dim == Navigator.from_onnx(out).num_features
    assert [p.name for p in tmp_path.joinpath("exported").iterdir()] == ["policy.onnx"]


def _perception(env: CrowdNavEnv) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]:
    """What a robot would perceive in the env's current state: its pose, its goal, the others' positions and
    velocities (the replaced pedestrian excluded)."""
    state = env.state
    assert state is not None
    people, velocities, mask = env.core.pedestrians_at(state.frame, state.pedestrian)
    return state.pos[0], float(state.heading[0]), state.goal[0], people[0][mask[0]], velocities[0][mask[0]]


def test_navigator_drives_an_episode_exactly_as_the_env_policy_loop(trained_run: Path, tmp_path: Path) -> None:
    cfg, policy = load_policy(trained_run)
    export_onnx(trained_run, tmp_path / "policy.onnx")
    by_torch, by_onnx = Navigator.from_run(trained_run), Navigator.from_onnx(tmp_path / "policy.onnx")
    pedestrian, steps = 7, 200

    def episode(drive: Any) -> tuple[np.ndarray, np.ndarray]:
        env = CrowdNavEnv(SCENE, cfg.env, cfg.features, cfg.data)
        obs, _ = env.reset(options={"pedestrian": pedestrian})
        actions, path = [], []
        for _ in range(steps):
            action = drive(env, obs)
            obs, _, terminated, truncated, _ = env.step(action)
            actions.append(action)
            path.append(env.state.pos[0].copy())  # type: ignore[union-attr]
            if terminated or truncated:
                break
        return np.array(actions), np.array(path)

    def env_policy(env: CrowdNavEnv, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return policy.deterministic(torch.from_numpy(obs[None]))[0].numpy()

    seen = {"people": 0, "features": 0}

    def navigator(env: CrowdNavEnv, obs: np.ndarray) -> np.ndarray:
        perceived = _perception(env)
        onnx_command = by_onnx.step(*perceived)
        command = by_torch.step(*perceived)
        np.testing.assert_array_equal(by_torch.last_features, obs)  # the env's very features
        np.testing.assert_allclose(by_onnx.last_action, by_torch.last_action, atol=1e-5, rtol=0)
        assert onnx_command.speed_mps == pytest.approx(command.speed_mps, abs=1e-4)
        speed = command.speed_mps / cfg.env.max_speed_mps * 2.0 - 1.0  # the command is the action in units
        assert speed == pytest.approx(by_torch.last_action[0], abs=1e-6)
        assert command.heading_rate_rad_s / cfg.env.max_heading_rate_rad_s == pytest.approx(
            by_torch.last_action[1], abs=1e-6
        )
        seen["people"] += len(perceived[3])
        seen["features"] += int(obs[: observation_layout(cfg.env, cfg.features).risk_dim].sum())
        return by_torch.last_action

    expected_actions, expected_path = episode(env_policy)
    actions, path = episode(navigator)
    assert len(actions) > 50 and seen["people"] > 0 and seen["features"] > 0
    np.testing.assert_array_equal(actions, expected_actions)
    np.testing.assert_array_equal(path, expected_path)


def test_export_refuses_a_run_without_checkpoint(
    experiment_cfg: ExperimentConfig, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "untrained"
    run.mkdir()
    save_config(experiment_cfg, run / "config.yaml")
    out = tmp_path / "policy.onnx"
    assert main(["export", "--run", str(run), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "no checkpoint yet" in err and str(run) in err and len(err.splitlines()) == 1
    assert main(["export", "--run", str(run), "--out", str(tmp_path / "policy.txt")]) == 2
    assert "must end in .onnx" in capsys.readouterr().err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["untrained"]


def test_onnx_navigator_needs_neither_torch_nor_ray(trained_run: Path, tmp_path: Path) -> None:
    export_onnx(trained_run, tmp_path / "policy.onnx")
    script = (
        "import sys\n"
        "from distributed_irl.deploy import Navigator\n"
        f"nav = Navigator.from_onnx({str(tmp_path / 'policy.onnx')!r})\n"
        "speed, rate = nav.step((0, 0), 0.0, (5, 0), [(1, 0.2), (3, -1)], [(-1, 0), (0, 1)])\n"
        "assert 0 <= speed <= 1.5 and abs(rate) <= 4.72, (speed, rate)\n"
        "print(sorted(m for m in ('torch', 'ray') if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_an_onnx_navigator_sees_the_goal_distance_block_it_was_trained_with(
    experiment_cfg: ExperimentConfig, tmp_path: Path
) -> None:
    features_cfg = dataclasses.replace(experiment_cfg.features, goal_distance_edges_m=(0.25, 0.5, 1.0, 2.0))
    cfg = dataclasses.replace(experiment_cfg, features=features_cfg)
    constants = DeployConstants.from_config(cfg)
    torch.manual_seed(0)
    policy = TanhGaussianPolicy(85, 2, (16,), cfg.sac.log_std_min, cfg.sac.log_std_max)
    path = tmp_path / "policy.onnx"
    path.write_bytes(onnx_policy_bytes(policy.state_dict(), constants.to_json()))
    navigator = Navigator.from_onnx(path)
    assert navigator.constants == constants and navigator.num_features == 85
    navigator.step((1.0, 2.0), 0.0, (1.0, 2.3), np.zeros((0, 2)), np.zeros((0, 2)))  # the goal 0.3 m ahead
    np.testing.assert_array_equal(navigator.last_features[80:], [0, 1, 0, 0, 0])
    # Metadata written without the key (the paper's features) reads as no block.
    meta = json.loads(DeployConstants.from_config(experiment_cfg).to_json())
    del meta["features"]["goal_distance_edges_m"]
    assert DeployConstants.from_json(json.dumps(meta), "old.onnx") == DeployConstants.from_config(experiment_cfg)
