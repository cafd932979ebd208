"""Evaluation metrics on hand-built scenes whose answers are known, the seed statistics, and the paced
ground truth (on hand-built and real scenes)."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable

import numpy as np
import pytest

from distributed_irl.cli import main
from distributed_irl.config import DataConfig, EnvConfig, FeaturesConfig
from distributed_irl.data.scenes import Scene, load_scene
from distributed_irl.envs.rollouts import run_episodes
from distributed_irl.envs.simulator import CrowdCore, CrowdState, agent_caused_contact
from distributed_irl.eval.metrics import (
    aggregate,
    crowd_displacement,
    curve_band,
    moving_average,
    rollout_metrics,
    seed_means,
    t_interval,
)
from distributed_irl.eval.tolerance import paced_ground_truth

FPS = 25.0


def make_scene(tracks: list[tuple[int, np.ndarray]]) -> Scene:
    """A scene from (start frame, (T, 2) positions) tracks, with velocities by central differences."""
    lengths = [len(xy) for _, xy in tracks]
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    positions = np.concatenate([xy for _, xy in tracks])
    velocities = np.concatenate([np.gradient(xy, axis=0) * FPS for _, xy in tracks])
    frames = np.concatenate([start + np.arange(len(xy)) for start, xy in tracks])
    num_frames = int(frames.max()) + 1
    order = np.argsort(frames, kind="stable")
    return Scene(
        name="hand-built",
        fps=FPS,
        num_frames=num_frames,
        pedestrian_ids=np.arange(1, len(tracks) + 1),
        sources=("hand",) * len(tracks),
        track_offsets=offsets,
        start_frames=np.array([start for start, _ in tracks], dtype=np.int64),
        positions=positions,
        velocities=velocities,
        frame_offsets=np.concatenate([[0], np.cumsum(np.bincount(frames, minlength=num_frames))]).astype(np.int64),
        frame_order=order,
        sample_pedestrian=np.repeat(np.arange(len(tracks)), lengths),
        data_end_frames=np.full(len(tracks), num_frames - 1, dtype=np.int64),
        homography=np.eye(3),
        image_path="",
        stats={},
    )


def walker(num_frames: int = 101) -> np.ndarray:
    """1 m/s along +x from (-2, 0) to (2, 0)."""
    x = np.linspace(-2.0, 2.0, num_frames)
    return np.stack([x, np.zeros_like(x)], axis=1)


def ground_truth_metrics(scene: Scene) -> dict[str, np.ndarray]:
    core = CrowdCore(scene, EnvConfig(), FeaturesConfig())
    rollouts = run_episodes(core, np.array([0]), lambda obs, state: core.ground_truth_action(state))
    return rollout_metrics(core, rollouts)


def test_passing_one_pedestrian_at_0_4_m_for_5_steps_counts_5_intimate_intrusions() -> None:
    path = walker()
    beside = path[20:25] + np.array([0.0, 0.4])  # keeps 0.4 m to the side of the walker for frames 20-24
    m = ground_truth_metrics(make_scene([(0, path), (20, beside)]))
    assert m["intimate_intrusions"][0] == 5
    assert m["personal_intrusions"][0] == 0
    assert m["min_distance_m"][0] == pytest.approx(0.4, abs=1e-6)
    assert m["num_collisions"][0] == 0 and m["success"][0]


def test_personal_zone_is_half_open_above_the_intimate_zone() -> None:
    path = walker()
    at_one_metre = path[30:33] + np.array([0.0, 1.0])
    m = ground_truth_metrics(make_scene([(0, path), (30, at_one_metre)]))
    assert (m["intimate_intrusions"][0], m["personal_intrusions"][0]) == (0, 3)


def test_ground_truth_has_zero_drift_and_the_path_and_time_of_the_track() -> None:
    m = ground_truth_metrics(make_scene([(0, walker())]))
    assert np.nanmax(m["drift_m"][0]) < 1e-9
    assert m["drift_mean_m"][0] < 1e-9
    assert m["reached_goal"][0] and m["success"][0]
    # The goal radius (0.1 m) is reached 0.1 m before the end: 97.5 of the 100 steps of 0.04 m.
    assert m["path_length_m"][0] == pytest.approx(3.92, abs=1e-9)
    assert m["time_to_goal_s"][0] == pytest.approx(98 / FPS)
    assert np.isnan(m["min_distance_m"][0])  # nobody else in the scene
    # drift is recorded for the first 10 s only, NaN after the episode ended
    assert m["drift_m"].shape == (1, 250)
    assert np.isnan(m["drift_m"][0, 98:]).all() and not np.isnan(m["drift_m"][0, :98]).any()


def test_one_collision_means_no_success_even_at_the_goal() -> None:
    path = walker()
    # 0.1 m beside the walker at frame 50 (a collision: < 0.2 m), 3 m away at frame 51.
    in_the_way = np.array([[0.0, 0.1], [0.0, 3.0]])
    m = ground_truth_metrics(make_scene([(0, path), (50, in_the_way)]))
    assert m["reached_goal"][0]
    assert m["num_collisions"][0] == 1
    assert not m["success"][0]
    assert m["outcome"][0] == "goal_with_collision"


def test_outcomes_tell_the_time_limit_from_the_end_of_the_data() -> None:
    # The walker's data end at frame 100; the other pedestrian's track keeps the scene going to frame 300.
    scene = make_scene([(0, walker()), (0, np.full((301, 2), 10.0))])
    standing = lambda obs, state: np.array([[-1.0, 0.0]] * len(obs))  # noqa: E731 - speed 0, never reaches the goal
    for max_steps, outcome, length in ((50, "time_limit", 50), (1000, "data_end", 300)):
        core = CrowdCore(scene, EnvConfig(max_steps=max_steps), FeaturesConfig())
        m = rollout_metrics(core, run_episodes(core, np.array([0]), standing))
        assert m["outcome"][0] == outcome and m["episode_steps"][0] == length
        assert m["closest_goal_distance_m"][0] == pytest.approx(4.0)  # it never moved from (-2, 0)
    core = CrowdCore(scene, EnvConfig(), FeaturesConfig())
    m = rollout_metrics(core, run_episodes(core, np.array([0]), lambda obs, state: core.ground_truth_action(state)))
    assert m["outcome"][0] == "success" and m["closest_goal_distance_m"][0] <= 0.1
    means = seed_means(m)
    assert means["outcome_success"] == 1.0 and means["outcome_time_limit"] == 0.0


def test_policy_drift_grows_with_the_gap_to_the_true_path() -> None:
    scene = make_scene([(0, walker())])
    core = CrowdCore(scene, EnvConfig(), FeaturesConfig())
    standing = run_episodes(core, np.array([0]), lambda obs, state: np.array([[-1.0, 0.0]]))  # speed 0
    m = rollout_metrics(core, standing)
    # The walker moves 0.04 m per frame; an agent that stands still is 0.04 k m behind after k steps.
    np.testing.assert_allclose(m["drift_m"][0, :100], 0.04 * np.arange(1, 101), atol=1e-9)
    assert m["path_length_m"][0] == 0.0
    assert not m["reached_goal"][0] and np.isnan(m["time_to_goal_s"][0])


def test_crowd_displacement_summarises_the_pedestrians_present() -> None:
    # Episode 0: one absent pedestrian (NaN), three present, one of them pushed past 0.1 m; episode 1: nobody.
    moved = np.array([[np.nan, 0.0, 0.3, 0.05], [np.nan, np.nan, np.nan, np.nan]])
    out = crowd_displacement(moved)
    np.testing.assert_allclose(out["crowd_displacement_mean_m"], [0.35 / 3, 0.0])
    np.testing.assert_allclose(out["crowd_displacement_max_m"], [0.3, 0.0])
    np.testing.assert_array_equal(out["crowd_pushed"], [1, 0])


def test_a_replayed_crowd_is_never_displaced() -> None:
    metrics = ground_truth_metrics(make_scene([(0, walker()), (0, walker()[::-1] + [0.0, 0.3])]))
    assert metrics["crowd_displacement_max_m"][0] == 0 and metrics["crowd_pushed"][0] == 0


def test_t_interval_of_identical_seeds_has_zero_width() -> None:
    assert t_interval(np.array([0.3, 0.3, 0.3])) == (pytest.approx(0.3), 0.0)


def test_t_interval_matches_the_student_t_formula() -> None:
    mean, half = t_interval(np.array([1.0, 2.0, 3.0]))
    assert mean == 2.0
    assert half == pytest.approx(4.302652729911275 * 1.0 / np.sqrt(3))  # t_{0.975, 2} * s / sqrt(n)
    assert np.isnan(t_interval(np.array([1.0]))[1])


def test_aggregate_and_curve_band_summarise_over_seeds() -> None:
    stats = aggregate([{"success": 0.5}, {"success": 0.7}])
    assert stats["success"]["mean"] == pytest.approx(0.6)
    assert stats["success"]["num_seeds"] == 2
    mean, half = curve_band(np.array([[0.0, 1.0], [0.0, 3.0]]))
    np.testing.assert_allclose(mean, [0.0, 2.0])
    assert half[0] == 0.0 and half[1] > 0


def test_moving_average_is_trailing_and_skips_nans() -> None:
    np.testing.assert_allclose(moving_average(np.array([1.0, 3.0, np.nan, 5.0]), 2), [1.0, 2.0, 3.0, 5.0])


def test_levelling_off_is_where_90_percent_of_the_improvement_is_made() -> None:
    from distributed_irl.eval.report import levelling_off

    steps = np.array([1e3, 1e4, 1e5, 1e6])
    assert levelling_off(steps, np.array([1.0, 0.5, 0.12, 0.1])) == 1e5
    assert np.isnan(levelling_off(steps, np.array([np.nan, 1.0, 1.0, 0.99])))  # no real improvement


def test_a_path_walked_faster_runs_into_the_walker_ahead_and_a_slower_one_is_run_into() -> None:
    # Two people 0.3 m apart on one line at 1 m/s (0.04 m per frame). Walked at 1.25x, the one behind
    # closes 0.01 m per frame: within 0.2 m from frame 11 until it has passed through, by frame 50.
    behind, ahead = walker() - np.array([0.3, 0.0]), walker()
    core = CrowdCore(make_scene([(0, behind), (0, ahead)]), EnvConfig(), FeaturesConfig())
    assert paced_ground_truth(core, 1.0)["success"] == 1.0
    faster = paced_ground_truth(core, 1.25)
    slower = paced_ground_truth(core, 0.8)
    # Faster: the one behind collides, the one ahead gets away. Slower: the one ahead is run into from
    # frame 13 to 62 (0.008 m per frame), and neither has arrived when the data end (frame 100).
    assert faster["success"] == 0.5 and faster["outcome_goal_with_collision"] == 0.5
    assert faster["num_collisions"] == pytest.approx(39 / 2, abs=1.0)
    assert slower["success"] == 0.0 and slower["outcome_data_end"] == 1.0
    assert slower["num_collisions"] == pytest.approx(50 / 2, abs=1.0)


def test_the_paced_track_at_pace_1_is_the_next_true_position(data_cfg: DataConfig) -> None:
    scene = load_scene("students003", data_cfg)
    core = CrowdCore(scene, EnvConfig(scene="students003"), FeaturesConfig())
    state, _ = core.reset(np.arange(0, scene.num_pedestrians, 7))
    for _ in range(30):
        np.testing.assert_array_equal(
            core.paced_track_position(state, 1.0),
            core.ground_truth_position(dataclasses.replace(state, frame=state.frame + 1)),
        )
        state, _ = core.step(state, core.ground_truth_action(state, pace=1.1))


def test_replay_punishes_the_recorded_paths_walked_10_percent_slower(
    data_cfg: DataConfig, capsys: pytest.CaptureFixture[str]
) -> None:
    paths = [f"data.ucy_dir={data_cfg.ucy_dir}", f"data.cache_dir={data_cfg.cache_dir}"]
    assert main(["data", "tolerance", "--json", "--scenes", "students003", "--paces", "1,0.9", *paths]) == 0
    exact, slower = json.loads(capsys.readouterr().out)
    assert (exact["pace"], slower["pace"]) == (1.0, 0.9)
    assert exact["episodes"] == slower["episodes"] == 358
    assert exact["success"] >= 0.95 and exact["num_collisions"] < 0.1  # the ground truth
    # Measured 0.598 and 9.0 collision steps: nobody makes way for a person who is late.
    assert slower["success"] < 0.7 and slower["num_collisions"] > 5
    with pytest.raises(SystemExit):
        main(["data", "tolerance", "--paces", "1,0", *paths])
    assert "expected positive numbers like 0.9,1,1.1, got '1,0'" in capsys.readouterr().err


def test_the_report_orders_and_labels_any_registered_objective() -> None:
    from distributed_irl.eval.report import COLOURS, GROUND_TRUTH, colour, label, method_order

    names = ["toy_b", GROUND_TRUTH, "sac_handcrafted", "toy_a", "replay_irl"]
    assert method_order(names) == ["replay_irl", "sac_handcrafted", "toy_a", "toy_b", GROUND_TRUTH]
    assert method_order(["det_medirl"]) == ["det_medirl"]
    assert (label("replay_irl"), label("toy_a")) == ("ReplayIRL", "toy_a")  # a new objective goes by its name
    assert colour("toy_a") == colour("toy_a") and colour("toy_a") not in COLOURS.values()


# ------------------------------------------------------------------ who caused each collision step


def still(num_frames: int, at: tuple[float, float]) -> np.ndarray:
    return np.tile(np.array(at, dtype=np.float64), (num_frames, 1))


def line(start: float, step: float, num_frames: int) -> np.ndarray:
    """Along the x axis from `start`, `step` metres per frame."""
    x = start + step * np.arange(num_frames)
    return np.stack([x, np.zeros_like(x)], axis=1)


Policy = Callable[[np.ndarray, CrowdState], np.ndarray]


def attributed(scene: Scene, act: Policy | None = None) -> dict[str, np.ndarray]:
    """The metrics of pedestrian 0 replaced by the ground-truth tracker, or by `act`."""
    core = CrowdCore(scene, EnvConfig(), FeaturesConfig())
    policy = act if act is not None else (lambda obs, state: core.ground_truth_action(state))
    return rollout_metrics(core, run_episodes(core, np.array([0]), policy))


def stand(obs: np.ndarray, state: CrowdState) -> np.ndarray:
    return np.array([[-1.0, 0.0]] * len(obs))  # speed 0, no turn


def test_a_still_agent_walked_into_by_a_pedestrian_is_the_pedestrians_doing() -> None:
    # The agent stands at (-2, 0); from frame 10 someone walks at 1 m/s toward it along -x and is within
    # 0.2 m (in contact) at frames 18, 19 and 20 (0.18, 0.14 and 0.10 m), where its track ends.
    m = attributed(make_scene([(0, walker()), (10, line(-1.5, -0.04, 11))]), stand)
    assert m["num_collisions"][0] == 3
    assert (m["collisions_by_pedestrian"][0], m["collisions_by_agent"][0]) == (3, 0)


def test_a_contact_is_charged_in_whole_to_who_started_it_so_walking_through_a_still_agent_is_the_walkers() -> None:
    # The same walker walks on through the standing agent: 5 steps closing in, then 5 steps moving away while
    # still in contact, where judged alone the agent's closing speed 0 is above the pedestrian's -1 m/s.
    m = attributed(make_scene([(0, walker()), (10, line(-1.5, -0.04, 31))]), stand)
    assert m["num_collisions"][0] == 10
    assert (m["collisions_by_pedestrian"][0], m["collisions_by_agent"][0]) == (10, 0)


def test_a_second_contact_is_judged_again() -> None:
    # Walked into while standing (frames 18-20, the walker's), then from step 30 the agent walks along +x at
    # 0.75 m/s through a person standing at (-1.0, 0): within 0.2 m for 13 steps, its own.
    def act(obs: np.ndarray, state: CrowdState) -> np.ndarray:
        return np.array([[-1.0 if state.step[0] < 30 else 0.0, 0.0]])  # stand, then walk along +x at 0.75 m/s

    m = attributed(make_scene([(0, walker()), (10, line(-1.5, -0.04, 11)), (0, still(100, (-1.0, 0.0)))]), act)
    assert m["num_collisions"][0] == 16
    assert (m["collisions_by_pedestrian"][0], m["collisions_by_agent"][0]) == (3, 13)


def test_an_agent_that_walks_into_a_still_person_caused_it() -> None:
    # The tracker walks the agent along +x at 1 m/s from (-2, 0); a person stands at (-1.01, 0) until frame 22:
    # within 0.2 m at frames 20-22 (0.19, 0.15 and 0.11 m).
    m = attributed(make_scene([(0, walker()), (0, still(23, (-1.01, 0.0)))]))
    assert m["num_collisions"][0] == 3
    assert (m["collisions_by_agent"][0], m["collisions_by_pedestrian"][0]) == (3, 0)


@pytest.mark.parametrize(
    ("start", "step", "frames", "contacts", "by_agent"),
    [
        (0.0, -0.02, 34, 3, 3),  # 0.5 m/s against the agent's 1 m/s: frames 31-33, the agent's
        (0.01, -0.06, 21, 2, 0),  # 1.5 m/s: frames 19 and 20, the pedestrian's
    ],
)
def test_in_a_head_on_approach_the_faster_one_caused_it(
    start: float, step: float, frames: int, contacts: int, by_agent: int
) -> None:
    m = attributed(make_scene([(0, walker()), (0, line(start, step, frames))]))
    assert m["num_collisions"][0] == contacts
    assert (m["collisions_by_agent"][0], m["collisions_by_pedestrian"][0]) == (by_agent, contacts - by_agent)


def test_agent_caused_contact_compares_the_closing_speeds_and_gives_ties_to_an_agent_that_closed_in() -> None:
    # Episode rows: a pedestrian 0.1 m ahead (+x) of the agent, with these velocities (agent, pedestrian).
    cases = {
        "still agent, walked into": ((0.0, 0.0), (-1.0, 0.0), False),
        "agent walks into a still person": ((1.0, 0.0), (0.0, 0.0), True),
        "head on, the agent faster": ((1.0, 0.0), (-0.5, 0.0), True),
        "head on, the pedestrian faster": ((0.5, 0.0), (-1.0, 0.0), False),
        "head on, equal speeds": ((1.0, 0.0), (-1.0, 0.0), True),
        "both still: nobody closed in": ((0.0, 0.0), (0.0, 0.0), False),
        "both moving away: nobody closed in": ((-1.0, 0.0), (1.0, 0.0), False),
        "the agent backs off slower than the pedestrian leaves": ((-0.5, 0.0), (1.0, 0.0), False),
        "sideways motion does not close in": ((0.0, 3.0), (-0.1, 0.0), False),
    }
    agent = np.array([a for a, _, _ in cases.values()])
    ped = np.array([p for _, p, _ in cases.values()])[:, None, :]
    offset = np.tile([[[0.1, 0.0]]], (len(cases), 1, 1))
    got = agent_caused_contact(offset, np.full((len(cases), 1), 0.1), agent, ped, 0.2)
    np.testing.assert_array_equal(got, [expected for _, _, expected in cases.values()])
    # Beyond one diameter, or absent (inf): no contact, nobody caused anything.
    assert not agent_caused_contact(offset[:1], np.array([[0.25]]), agent[1:2], ped[1:2], 0.2)[0]
    assert not agent_caused_contact(offset[:1], np.array([[np.inf]]), agent[1:2], ped[1:2], 0.2)[0]
    # The agent walks at 1 m/s between a person standing 0.1 m ahead and one catching up from 0.1 m behind at
    # 2 m/s: it closes in on the first, so the step is its own; with the first gone, it is the second's.
    offset, distances = np.array([[[0.1, 0.0], [-0.1, 0.0]]]), np.array([[0.1, 0.1]])
    agent, ped = np.array([[1.0, 0.0]]), np.array([[[0.0, 0.0], [2.0, 0.0]]])
    assert agent_caused_contact(offset, distances, agent, ped, 0.2)[0]
    assert not agent_caused_contact(offset, np.array([[np.inf, 0.1]]), agent, ped, 0.2)[0]
    # A pedestrian exactly on the agent has no direction: neither closes in, so the agent caused nothing.
    assert not agent_caused_contact(np.zeros((1, 1, 2)), np.zeros((1, 1)), np.ones((1, 2)), np.ones((1, 1, 2)), 0.2)[0]


@pytest.mark.parametrize("crowd", ["replay", "social_force"])
def test_the_collision_steps_split_into_the_agents_and_the_pedestrians(data_cfg: DataConfig, crowd: str) -> None:
    scene = load_scene("students003", data_cfg)
    core = CrowdCore(scene, EnvConfig(scene="students003", crowd=crowd, max_steps=150), FeaturesConfig())
    pedestrians = np.arange(0, scene.num_pedestrians, 9)
    uniform = np.random.default_rng(0)
    rollouts = run_episodes(core, pedestrians, lambda obs, state: uniform.uniform(-1, 1, (len(obs), 2)))
    m = rollout_metrics(core, rollouts)
    np.testing.assert_array_equal(m["collisions_by_agent"] + m["collisions_by_pedestrian"], m["num_collisions"])
    assert (m["collisions_by_agent"] >= 0).all() and (m["collisions_by_pedestrian"] >= 0).all()
    assert m["collisions_by_agent"].sum() > 0 and m["collisions_by_pedestrian"].sum() > 0


# ------------------------------------------------------------------ the path beside the paper's metrics

FULL_SPEED, STAND, QUARTER_TURN_STEPS = [1.0, 0.0], [-1.0, 0.0], 10
"""1.5 m/s (0.06 m per step), speed 0; at 5/6 of the heading rate (0.05 pi per step) a right angle takes 10 steps."""


def scripted(*legs: tuple[int, list[float]]) -> Policy:
    """A policy that takes each leg's action for its number of steps, then stands."""
    plan = np.concatenate([np.tile(action, (steps, 1)) for steps, action in legs])

    def act(obs: np.ndarray, state: CrowdState) -> np.ndarray:
        step = state.step
        return np.where((step < len(plan))[:, None], plan[np.minimum(step, len(plan) - 1)], STAND)

    return act


def test_an_l_shaped_walk_has_the_efficiency_irregularity_and_still_time_of_its_shape() -> None:
    # From (-2, 0) heading at the goal (2, 0): 1.5 m along +x, a left quarter turn on the spot, 1.5 m along +y,
    # then standing until the data end (100 steps): 3 m of path ending at (-0.5, 1.5).
    left = [-1.0, 5 / 6]
    m = attributed(
        make_scene([(0, walker())]), scripted((25, FULL_SPEED), (QUARTER_TURN_STEPS, left), (25, FULL_SPEED))
    )
    assert m["episode_steps"][0] == 100 and m["path_length_m"][0] == pytest.approx(3.0)
    assert m["path_efficiency"][0] == pytest.approx(np.hypot(1.5, 1.5) / 3.0)
    assert m["path_irregularity_rad_per_m"][0] == pytest.approx((np.pi / 2) / 3.0)  # the goal needed no turn
    assert m["time_still_s"][0] == pytest.approx((10 + 40) / FPS)  # the turn on the spot and the wait


def test_path_irregularity_leaves_out_the_turn_the_goal_needs() -> None:
    # The replaced pedestrian walks 2 m along +y, then 2 m along +x: the agent starts heading +y, and its goal
    # (2, 2) lies 45 degrees to the right of that.
    up_then_right = np.concatenate([line(0.0, 0.04, 51)[:, ::-1], line(0.04, 0.04, 50) + [0.0, 2.0]])
    scene = make_scene([(0, up_then_right)])
    right = [-1.0, -5 / 6]
    turned = attributed(scene, scripted((QUARTER_TURN_STEPS, right), (25, FULL_SPEED)))
    # It turned a right angle, 45 degrees more than the goal needs, and walked a straight 1.5 m.
    assert turned["path_irregularity_rad_per_m"][0] == pytest.approx((np.pi / 2 - np.pi / 4) / 1.5)
    assert turned["path_efficiency"][0] == pytest.approx(1.0)
    assert turned["time_still_s"][0] == pytest.approx((10 + 65) / FPS)
    # Turning less than the goal needs is no irregularity (clipped at 0).
    straight_on = attributed(scene, scripted((25, FULL_SPEED)))
    assert straight_on["path_irregularity_rad_per_m"][0] == 0.0
    assert straight_on["path_length_m"][0] == pytest.approx(1.5)


def test_the_ground_truth_of_a_straight_walk_is_efficient_regular_and_never_still() -> None:
    m = ground_truth_metrics(make_scene([(0, walker())]))
    assert m["path_efficiency"][0] == pytest.approx(1.0, abs=1e-12)
    assert m["path_irregularity_rad_per_m"][0] == pytest.approx(0.0, abs=1e-12)
    assert m["time_still_s"][0] == 0.0  # 1 m/s throughout


def test_an_agent_that_never_moves_has_no_path_shape_and_stood_still_throughout() -> None:
    m = attributed(make_scene([(0, walker())]), stand)
    assert m["path_length_m"][0] == 0.0
    assert np.isnan(m["path_efficiency"][0]) and np.isnan(m["path_irregularity_rad_per_m"][0])
    assert m["time_still_s"][0] == pytest.approx(100 / FPS)


def test_a_pedestrian_whose_recorded_velocity_points_away_at_the_contact_still_closed_in() -> None:
    # The walker comes at the standing agent at 1 m/s and touches it at frame 18 (0.18 m), then turns back at
    # once: its recorded (central-difference) velocity there points away (+3.5 m/s along +x), yet the step that
    # brought the contact was its own walk toward the agent.
    approach = line(-1.5, -0.04, 9)
    track = np.concatenate([approach, line(-1.5, 0.04, 5)])
    scene = make_scene([(0, walker()), (10, track)])
    first_contact = scene.track_offsets[1] + 8
    assert scene.velocities[first_contact, 0] > 0 > scene.step_velocities[first_contact, 0]
    m = attributed(scene, stand)
    assert m["num_collisions"][0] == 1
    assert (m["collisions_by_pedestrian"][0], m["collisions_by_agent"][0]) == (1, 0)


@pytest.mark.parametrize("crowd", ["replay", "social_force"])
def test_an_agent_that_never_moves_causes_no_collision(data_cfg: DataConfig, crowd: str) -> None:
    # Every pedestrian of both test scenes replaced by a body that stands where the episode starts it.
    for name in ("students003", "zara"):
        scene = load_scene(name, data_cfg)
        core = CrowdCore(scene, EnvConfig(scene=name, crowd=crowd), FeaturesConfig())
        m = rollout_metrics(core, run_episodes(core, np.arange(scene.num_pedestrians), stand))
        assert m["num_collisions"].sum() > 0, name  # it is walked into
        assert m["collisions_by_agent"].sum() == 0, name
