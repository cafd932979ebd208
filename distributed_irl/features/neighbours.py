"""The neighbour observation: the agent's own state and its k nearest people, in the agent's frame.

`env.observation: neighbours` gives the policy and the critics this block in place of the risk
features (`env.observation: risk`, the paper's), `risk_and_neighbours` both. The reward keeps
reading the risk features: the env's observation vector is the risk features followed by this
block (`ObservationLayout`), and the reward nets read only their prefix. One pure function,
vectorised over B episodes and N pedestrians; numpy only, no I/O.

Layout of the block (after the `risk_dim` risk columns):

=======  =============  ==========================================================================
size     block          values
=======  =============  ==========================================================================
5        own            distance to the goal (m); the goal's direction in the agent's frame (cos,
                        sin); the agent's speed over the last step (m/s); its last turn, the heading
                        change over the last step over the largest one (in [-1, 1])
6 x k    neighbour i    position (x, y) and velocity (vx, vy) relative to the agent, in its frame
                        (m, m/s: x along the heading, y to its left); distance (m); present (1, or 0
                        for padding, whose other five values are 0)
=======  =============  ==========================================================================

Neighbours are the k nearest present pedestrians, nearest first; with fewer present the rest is
padding. The relative velocity is the pedestrian's velocity minus the agent's (its last step's
displacement over dt).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from distributed_irl.config import EnvConfig, FeaturesConfig
from distributed_irl.features.risk import feature_dim

OWN_DIM = 5
"""Columns of the agent's own state."""
NEIGHBOUR_DIM = 6
"""Columns per neighbour: x, y, vx, vy, distance, present."""
ABSENT_SCORE = -1e9
"""The attention score of padding in the policy's encoder (`nets.encoder`, and its ONNX export): its softmax
weight underflows to 0 (and is zeroed besides)."""


@dataclass(frozen=True)
class ObservationLayout:
    """The columns of the env's observation vector: `risk_dim` risk features, then (with `num_neighbours` > 0)
    the neighbour block, which is then what the policy and critics read (with `with_risk`, beside the risk
    features)."""

    risk_dim: int
    num_neighbours: int = 0
    """0: the risk features alone (`env.observation: risk`)."""
    with_risk: bool = False
    """The policy reads the risk features too (`env.observation: risk_and_neighbours`)."""

    @classmethod
    def of(cls, observation: str, num_neighbours: int, risk_dim: int) -> ObservationLayout:
        """The layout of `env.observation` with `env.num_neighbours` and `risk_dim` risk features."""
        if observation == "risk":
            return cls(risk_dim)
        return cls(risk_dim, num_neighbours, with_risk=observation == "risk_and_neighbours")

    @property
    def dim(self) -> int:
        return self.risk_dim + (OWN_DIM + NEIGHBOUR_DIM * self.num_neighbours if self.num_neighbours else 0)


def observation_layout(env_cfg: EnvConfig, features_cfg: FeaturesConfig) -> ObservationLayout:
    """The layout of the env's observation under `env.observation` and the feature constants."""
    return ObservationLayout.of(env_cfg.observation, env_cfg.num_neighbours, feature_dim(features_cfg))


def _to_frame(vectors: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """World vectors (..., 2) in the agent frame (x along the heading, y to its left); cos, sin broadcast."""
    x, y = vectors[..., 0], vectors[..., 1]
    return np.stack([x * cos + y * sin, -x * sin + y * cos], axis=-1)


def neighbour_observation(
    agent_pos: np.ndarray,
    agent_prev_pos: np.ndarray,
    agent_heading: np.ndarray,
    agent_prev_heading: np.ndarray,
    goal: np.ndarray,
    ped_pos: np.ndarray,
    ped_vel: np.ndarray,
    ped_mask: np.ndarray,
    num_neighbours: int,
    dt: float,
    max_turn_rad: float,
) -> np.ndarray:
    """(B, OWN_DIM + NEIGHBOUR_DIM * num_neighbours) float32, the block of the module's layout.

    Args:
        agent_pos, agent_prev_pos: (B, 2) metres, now and one step earlier (equal at reset).
        agent_heading, agent_prev_heading: (B,) radians CCW from +x.
        goal: (B, 2) metres.
        ped_pos, ped_vel: (B, N, 2) metres and m/s, world frame.
        ped_mask: (B, N) bool, who is present.
        num_neighbours: k >= 1.
        dt: seconds per step.
        max_turn_rad: the largest heading change of one step (the env's rate limit times dt).
    """
    num = len(agent_pos)
    cos, sin = np.cos(agent_heading), np.sin(agent_heading)
    to_goal = goal - agent_pos
    goal_distance = np.hypot(to_goal[:, 0], to_goal[:, 1])
    direction = _to_frame(to_goal, cos, sin) / np.maximum(goal_distance, 1e-9)[:, None]
    direction[goal_distance == 0] = (1.0, 0.0)  # the goal on the agent: ahead, as the risk features read it
    velocity = (agent_pos - agent_prev_pos) / dt
    turn = (agent_heading - agent_prev_heading + np.pi) % (2 * np.pi) - np.pi
    own = np.column_stack([goal_distance, direction, np.hypot(velocity[:, 0], velocity[:, 1]), turn / max_turn_rad])

    offset = ped_pos - agent_pos[:, None, :]
    distance = np.where(ped_mask, np.hypot(offset[..., 0], offset[..., 1]), np.inf)
    take = min(num_neighbours, distance.shape[1])
    nearest = np.argsort(distance, axis=1, kind="stable")[:, :take]
    near_distance = np.take_along_axis(distance, nearest, axis=1)
    present = np.isfinite(near_distance)
    rows = np.arange(num)[:, None]
    position = _to_frame(offset[rows, nearest], cos[:, None], sin[:, None])
    relative_velocity = _to_frame(ped_vel[rows, nearest] - velocity[:, None, :], cos[:, None], sin[:, None])
    block = np.zeros((num, num_neighbours, NEIGHBOUR_DIM))
    values = np.concatenate([position, relative_velocity, near_distance[..., None], present[..., None]], axis=-1)
    block[:, :take] = np.where(present[..., None], values, 0.0)  # padding is all zeros (whatever absent rows hold)
    return np.concatenate([own, block.reshape(num, -1)], axis=1).astype(np.float32)
