"""The baselines that learn nothing: the straight walk and the social-force robot, on constructed cases."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from distributed_irl.config import EnvConfig, SocialForceRobotConfig
from distributed_irl.envs.controllers import command_action, social_force_robot, straight_walk

ROBOT = SocialForceRobotConfig(speed_mps=1.25, strength_mps=2.0, range_m=0.4, cutoff_m=3.0)
DIAMETER = 0.2


def robot(people: list[tuple[float, float]], mask: list[bool] | None = None) -> tuple[float, float]:
    """(speed, heading to turn toward) of a robot at the origin, heading +x, goal at (10, 0), among `people`."""
    people_pos = np.array(people, dtype=np.float64).reshape(1, -1, 2)
    present = np.array(mask if mask is not None else [True] * len(people), dtype=bool).reshape(1, -1)
    speed, turn_to = social_force_robot(
        np.zeros((1, 2)),
        np.zeros(1),
        np.array([[10.0, 0.0]]),
        people_pos,
        np.zeros_like(people_pos),
        present,
        ROBOT,
        DIAMETER,
    )
    return float(speed[0]), float(turn_to[0])


def test_the_straight_walk_heads_at_the_goal_at_its_speed() -> None:
    pos = np.array([[0.0, 0.0], [1.0, 1.0]])
    speed, turn_to = straight_walk(pos, np.zeros(2), np.array([[0.0, 5.0], [0.0, 0.0]]), 1.25)
    np.testing.assert_allclose(speed, [1.25, 1.25])
    np.testing.assert_allclose(turn_to, [math.pi / 2, -3 * math.pi / 4])


def test_the_social_force_robot_alone_is_the_straight_walk() -> None:
    assert robot([]) == pytest.approx((1.25, 0.0))
    assert robot([(1.0, 0.5)], mask=[False]) == pytest.approx((1.25, 0.0))  # padding pushes nothing
    assert robot([(0.0, 3.5)]) == pytest.approx((1.25, 0.0))  # beyond the cutoff


def test_a_person_pushes_the_robot_away_by_the_exponential_of_the_gap() -> None:
    # A person 0.6 m to the left (+y): the gap between the discs is 0.4 m, one range: a push of 2 / e m/s to -y.
    speed, turn_to = robot([(0.0, 0.6)])
    push = 2.0 * math.exp(-1.0)
    assert speed == pytest.approx(math.hypot(1.25, push))
    assert turn_to == pytest.approx(math.atan2(-push, 1.25))
    # At contact the push is the whole strength; a person straight ahead at contact stops it and pushes it back.
    assert robot([(0.2, 0.0)]) == pytest.approx((0.75, math.pi))
    # Two people mirrored about the path cancel sideways: it walks on, slower, in the same direction.
    speed, turn_to = robot([(0.5, 0.4), (0.5, -0.4)])
    assert turn_to == pytest.approx(0.0, abs=1e-12) and speed < 1.25


def test_the_push_does_not_depend_on_the_order_of_the_people() -> None:
    rng = np.random.default_rng(0)
    people = rng.uniform(-2, 2, (7, 2))
    forward = robot([tuple(p) for p in people])
    backward = robot([tuple(p) for p in people[::-1]])
    assert forward == pytest.approx(backward)


def test_a_command_becomes_the_envs_action_within_the_heading_rate_limit() -> None:
    env, dt = EnvConfig(), 0.04
    step = env.max_heading_rate_rad_s * dt
    action = command_action(
        np.array([0.75, 5.0, 0.0]), np.array([0.5 * step, 3 * math.pi / 4, -math.pi / 2]), np.zeros(3), env, dt
    )
    # 0.75 m/s of 1.5 is the middle of [-1, 1]; faster than the limit is the limit; a turn beyond one step's
    # rate is the whole rate, either way round.
    np.testing.assert_allclose(action, [[0.0, 0.5], [1.0, 1.0], [-1.0, -1.0]])


@pytest.mark.slow
def test_baselines_tune_measures_each_cell_on_every_pedestrian(
    capsys: pytest.CaptureFixture[str], experiment_cfg: Any, tmp_path: Path
) -> None:
    from distributed_irl.cli import main
    from distributed_irl.config import save_config

    config = tmp_path / "config.yaml"
    save_config(experiment_cfg, config)  # the session's data cache
    args = ["baselines", "tune", "--config", str(config), "--strengths", "4,0.5", "--ranges", "0.2", "--json"]
    assert main(args) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert (result["scene"], result["episodes"]) == ("students001", 337)
    assert [(r["strength_mps"], r["range_m"]) for r in result["grid"]] == [(4.0, 0.2), (0.5, 0.2)]
    strong, weak = result["grid"]
    # Measured 0.932 and 0.582: a weak push walks into people, as the straight walk does.
    assert strong["success"] > 0.9 > 0.7 > weak["success"]
    assert strong["collisions_by_agent"] < weak["collisions_by_agent"]
    assert result["best"] == strong
    assert captured.err.count("strength ") == 2  # progress, one line a cell
    with pytest.raises(SystemExit):
        main(["baselines", "tune", "--strengths", "0,1"])
    assert "expected positive numbers like 0.9,1,1.1, got '0,1'" in capsys.readouterr().err
