"""The paper's hand-crafted reward for the SAC baseline (Eq. 1-3), pure numpy."""

from __future__ import annotations

import numpy as np

from distributed_irl.config import RewardConfig


def handcrafted_reward(
    prev_pos: np.ndarray,
    pos: np.ndarray,
    goal: np.ndarray,
    nearest_distance: np.ndarray,
    pedestrian_radius_m: float,
    goal_radius_m: float,
    cfg: RewardConfig,
) -> np.ndarray:
    """R = R_approach + R_G + R_col for a batch of steps.

    R_approach = w * (x_t - x_{t-1}) . d_rg / |d_rg| with d_rg the robot -> goal vector (taken at
    x_{t-1}, the direction the step was meant to close); R_G = goal_reward within the goal radius;
    R_col = collision_reward if d_min < 2 r_ped, else -near_weight * d_min if d_min < 4 r_ped (the
    paper's literal form, which penalises a farther pedestrian more; `cfg.monotone_near_penalty`
    uses -near_weight * (4 r_ped - d_min) instead).

    Args:
        prev_pos, pos, goal: (B, 2) metres.
        nearest_distance: (B,) metres to the nearest present pedestrian (inf when none).
    Returns:
        (B,) float64 rewards.
    """
    to_goal = goal - prev_pos
    step = pos - prev_pos
    norm = np.sqrt(to_goal[:, 0] ** 2 + to_goal[:, 1] ** 2)
    approach = cfg.approach_weight * (step[:, 0] * to_goal[:, 0] + step[:, 1] * to_goal[:, 1]) / np.maximum(norm, 1e-9)
    left = goal - pos
    reached = left[:, 0] ** 2 + left[:, 1] ** 2 <= goal_radius_m**2
    if cfg.monotone_near_penalty:
        near = -cfg.near_weight * (4 * pedestrian_radius_m - nearest_distance)
    else:
        near = -cfg.near_weight * nearest_distance
    near[nearest_distance >= 4 * pedestrian_radius_m] = 0.0
    near[nearest_distance < 2 * pedestrian_radius_m] = cfg.collision_reward
    return approach + cfg.goal_reward * reached + near
