"""Two navigation baselines that learn nothing: the straight walk and the social-force robot. Pure numpy.

Each takes what `deploy.Navigator` takes, batched over B robots: positions (B, 2), headings (B,), goals (B, 2) and
the people around them (positions and velocities (B, N, 2), a presence mask (B, N)), and returns a command: a
forward speed (B,) in m/s and a heading (B,) to turn toward. `command_action` turns a command into the env's
action in [-1, 1]^2 (the speed's target and the turn within the heading-rate limit), so a robot can run them
as the evaluation does.

- The straight walk ignores everyone and walks at a fixed speed straight at its goal: the plainest policy
  there is (trajectory forecasting's constant-velocity model plays the same part there).
- The social-force robot walks at its speed toward the goal, pushed off each person it sees now (no
  prediction) by an exponential repulsion on the gap between the two discs: the desired velocity is
  speed * (unit vector to the goal) + sum_i strength * exp(-gap_i / range) * (unit vector from person i),
  in the spirit of CrowdNav's social-force baseline (Helbing & Molnar's pedestrians, without their anisotropy).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from distributed_irl.config import BaselinesConfig, EnvConfig, SocialForceRobotConfig
from distributed_irl.envs.simulator import CrowdCore, CrowdState

_STILL = 1e-9
"""A desired velocity below this (m/s) has no direction: the robot keeps its heading."""


def _toward(origin: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, 2) unit vectors from `origin` to `target` (0 where they coincide) and (B,) the distances."""
    delta = target - origin
    distance = np.sqrt(delta[:, 0] ** 2 + delta[:, 1] ** 2)
    return delta / np.maximum(distance, _STILL)[:, None], distance


def straight_walk(
    pos: np.ndarray, heading: np.ndarray, goal: np.ndarray, speed_mps: float
) -> tuple[np.ndarray, np.ndarray]:
    """(speed (B,), heading to turn toward (B,)): `speed_mps` straight at the goal."""
    direction, _ = _toward(pos, goal)
    return np.full(len(pos), float(speed_mps)), np.arctan2(direction[:, 1], direction[:, 0])


def social_force_robot(
    pos: np.ndarray,
    heading: np.ndarray,
    goal: np.ndarray,
    people_pos: np.ndarray,
    people_vel: np.ndarray,
    mask: np.ndarray,
    cfg: SocialForceRobotConfig,
    diameter_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(speed (B,), heading to turn toward (B,)): the goal's pull plus each present person's push (module docstring).

    The gap is the distance between the centres less one diameter (0 at a contact); people beyond `cfg.cutoff_m`
    push nothing. `people_vel` is unused (the robot reacts to where people are now) and kept so that the
    signature is Navigator's.
    """
    to_goal, _ = _toward(pos, goal)
    desired = cfg.speed_mps * to_goal
    away = pos[:, None, :] - people_pos  # (B, N, 2) from each person to the robot
    distance = np.sqrt(np.einsum("bnk,bnk->bn", away, away))
    near = mask & (distance <= cfg.cutoff_m)
    push = cfg.strength_mps * np.exp(-np.maximum(distance - diameter_m, 0.0) / cfg.range_m)
    push = np.where(near, push / np.maximum(distance, _STILL), 0.0)
    desired = desired + np.einsum("bn,bnk->bk", push, away)
    speed = np.sqrt(desired[:, 0] ** 2 + desired[:, 1] ** 2)
    turn_to = np.where(speed > _STILL, np.arctan2(desired[:, 1], desired[:, 0]), heading)
    return speed, turn_to


def command_action(
    speed: np.ndarray, turn_to: np.ndarray, heading: np.ndarray, env_cfg: EnvConfig, dt: float
) -> np.ndarray:
    """(B, 2) env actions in [-1, 1]: the speed (clipped to [0, max_speed_mps]) and the turn toward `turn_to`
    within one step's heading-rate limit."""
    speed_action = 2.0 * np.clip(speed / env_cfg.max_speed_mps, 0.0, 1.0) - 1.0
    turn = (turn_to - heading + np.pi) % (2 * np.pi) - np.pi
    rate = np.clip(turn / (env_cfg.max_heading_rate_rad_s * dt), -1.0, 1.0)
    return np.stack([speed_action, rate], axis=1)


STRAIGHT_WALK = "straight_walk"
SOCIAL_FORCE_ROBOT = "social_force_robot"
BASELINES = (STRAIGHT_WALK, SOCIAL_FORCE_ROBOT)
"""The baselines' method names, as evaluation stores them."""


def baseline_actor(core: CrowdCore, name: str, cfg: BaselinesConfig) -> Callable[[np.ndarray, CrowdState], np.ndarray]:
    """What acts for baseline `name` in an episode of `core`: its command from the crowd the agent sees."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; the baselines are {', '.join(BASELINES)}")
    env_cfg = core.env_cfg

    def act(obs: np.ndarray, state: CrowdState) -> np.ndarray:
        if name == STRAIGHT_WALK:
            speed, turn_to = straight_walk(state.pos, state.heading, state.goal, cfg.straight_walk_speed_mps)
        else:
            people_pos, people_vel, mask = core.crowd_at(state)
            speed, turn_to = social_force_robot(
                state.pos,
                state.heading,
                state.goal,
                people_pos,
                people_vel,
                mask,
                cfg.social_force_robot,
                env_cfg.pedestrian_diameter_m,
            )
        return command_action(speed, turn_to, state.heading, env_cfg, core.dt)

    return act
