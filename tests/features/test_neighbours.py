"""The neighbour observation on constructed scenes: order, frame, padding, people entering and leaving."""

from __future__ import annotations

import math

import numpy as np
import pytest

from distributed_irl.config import DataConfig, EnvConfig, FeaturesConfig
from distributed_irl.envs.crowd_nav import make_core
from distributed_irl.features.neighbours import (
    NEIGHBOUR_DIM,
    OWN_DIM,
    ObservationLayout,
    neighbour_observation,
    observation_layout,
)
from distributed_irl.features.risk import feature_dim, risk_features

DT = 0.04
MAX_TURN = 1.5 * math.pi * DT


def observe(people: list[tuple[float, float, float, float]], present: list[bool] | None = None, k: int = 3, **agent):
    """The block for one agent at the origin heading +y (unless given), goal 5 m ahead, moving 1 m/s forward."""
    heading = agent.get("heading", math.pi / 2)
    pos = np.array([[0.0, 0.0]])
    prev = pos - 0.04 * np.array([[math.cos(heading), math.sin(heading)]])
    ped = np.array([p[:2] for p in people], float).reshape(1, -1, 2)
    vel = np.array([p[2:] for p in people], float).reshape(1, -1, 2)
    mask = np.array(present if present is not None else [True] * len(people)).reshape(1, -1)
    prev_heading = np.array([agent.get("prev_heading", heading)])
    goal = np.array([agent.get("goal", (0.0, 5.0))])
    return neighbour_observation(pos, prev, np.array([heading]), prev_heading, goal, ped, vel, mask, k, DT, MAX_TURN)[0]


def neighbours_of(block: np.ndarray) -> np.ndarray:
    return block[OWN_DIM:].reshape(-1, NEIGHBOUR_DIM)


def test_the_own_state_is_in_the_agents_frame() -> None:
    # Heading +y (world), the goal 3 m to the world's -x: to the agent's left.
    block = observe([], goal=(-3.0, 0.0), prev_heading=math.pi / 2 - 0.5 * MAX_TURN)
    distance, cos, sin, speed, turn = block[:OWN_DIM]
    assert distance == pytest.approx(3.0)
    assert (cos, sin) == pytest.approx((0.0, 1.0), abs=1e-6)
    assert speed == pytest.approx(1.0)
    assert turn == pytest.approx(0.5)  # half the largest turn, to the left


def test_neighbours_come_nearest_first_in_the_agents_frame() -> None:
    # The agent heads +y at 1 m/s. A person 2 m ahead walking towards it at 1 m/s, one 1 m to its right standing.
    block = observe([(0.0, 2.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0)])
    first, second, padding = neighbours_of(block)
    # Nearest first: the one on the right (x forward, y left: right is -y), standing, so closing at -1 m/s along x.
    np.testing.assert_allclose(first, [0.0, -1.0, -1.0, 0.0, 1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(second, [2.0, 0.0, -2.0, 0.0, 2.0, 1.0], atol=1e-6)
    np.testing.assert_array_equal(padding, np.zeros(NEIGHBOUR_DIM))


def test_absent_people_and_those_beyond_k_are_left_out() -> None:
    people = [(0.0, 1.0, 0.0, 0.0), (0.0, 3.0, 0.0, 0.0), (0.0, 0.5, 0.0, 0.0), (0.0, 2.0, 0.0, 0.0)]
    block = observe(people, present=[True, True, False, True], k=2)
    assert block.shape == (OWN_DIM + 2 * NEIGHBOUR_DIM,)
    np.testing.assert_allclose(neighbours_of(block)[:, 4], [1.0, 2.0])  # the absent one at 0.5 m is not seen


def test_nobody_present_is_all_padding() -> None:
    block = observe([(np.nan, np.nan, np.nan, np.nan)], present=[False])
    assert np.all(neighbours_of(block) == 0.0) and np.all(np.isfinite(block))


def test_the_env_observation_is_the_risk_features_then_the_block() -> None:
    env_cfg = EnvConfig(scene="students003", observation="neighbours", num_neighbours=4)
    core = make_core(None, env_cfg, FeaturesConfig(), DataConfig())
    assert (
        core.layout
        == ObservationLayout(feature_dim(FeaturesConfig()), 4)
        == observation_layout(env_cfg, FeaturesConfig())
    )
    state, obs = core.reset(np.arange(20))
    for _ in range(10):
        state, obs = core.step(state, np.zeros((20, 2)))
    assert obs.features.shape == (20, 80 + OWN_DIM + 4 * NEIGHBOUR_DIM)
    ped_pos, ped_vel, mask = core.crowd_at(state)
    seen = (state.pos, state.prev_pos, state.heading, state.prev_heading, state.goal, ped_pos, ped_vel, mask)
    np.testing.assert_array_equal(obs.features[:, :80], risk_features(*seen, core.features_cfg, core.dt))
    # Each episode's nearest neighbour is the nearest present pedestrian of the evaluation info.
    nearest = obs.features[:, 80 + OWN_DIM + 4]
    seen = obs.features[:, 80 + OWN_DIM + 5] == 1
    np.testing.assert_allclose(nearest[seen], obs.nearest_distance[seen], rtol=1e-6)
    assert np.all(np.isinf(obs.nearest_distance[~seen]))


def test_pedestrians_entering_and_leaving_appear_and_disappear(crossing_scene: DataConfig) -> None:
    # The agent stands in the place of the crossing scene's first walker: its partner walks from frame 0 to 50,
    # then nobody is there until the next pair starts at frame 100.
    env_cfg = EnvConfig(scene="crossing", observation="neighbours", num_neighbours=2, max_steps=140)
    core = make_core(None, env_cfg, FeaturesConfig(), crossing_scene)
    state, obs = core.reset(np.array([0]))
    present, seen = [], []
    for _ in range(130):
        _, _, mask = core.crowd_at(state)
        present.append(int(mask.sum()))
        seen.append(neighbours_of(obs.features[0, 80:])[:, -1].sum())
        state, obs = core.step(state, np.array([[-1.0, 0.0]]))  # standing still
    np.testing.assert_array_equal(seen, present)  # each present person seen (k = 2 is enough here)
    assert present[0] == 1 and present[60] == 0 and present[110] == 2
