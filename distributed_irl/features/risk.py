"""The 80-entry binary risk features of Konar et al. (det-MEDIRL), ported to metres.

This module holds one pure function, `risk_features`, vectorised over a batch of B episodes and N
pedestrians (no Python loop over either), plus the column layout (`FEATURE_BLOCKS`,
`feature_dim`, `feature_names`). It imports only numpy: no ray, no torch, and it does no I/O. The
same function builds the agent's observations and the expert demonstrations, so the two cannot
drift apart.

Layout (IMPLEMENTATION_NOTES §1.1), with the default 6 speed bins:

=========  ====  ==============  ==========================================================
columns    size  block           encoding
=========  ====  ==============  ==========================================================
0-3        4     heading_error   one-hot, unsigned angle between motion and goal direction
4-12       9     goal_direction  one-hot over the first 8; column 12 is always 0
13-17      5     heading_change  one-hot, nearest of 0/20/40/60/80 degrees
18-65      48    risk            16 sectors x (low, medium, high), one-hot per sector
66-73      8     intimate        multi-hot, a pedestrian closer than `intimate_radius_m`
74-79      6     speed           one-hot, equal-width bins over [0, max_speed_mps)
=========  ====  ==============  ==========================================================

Frames: world vectors are right-handed with angles counter-clockwise from +x. The agent frame's
forward axis is the heading; an angle alpha relative to the heading is CCW-positive, so
alpha = +pi/2 is LEFT. The 8 directions, in order: 0 forward-left (+pi/4), 1 forward (0),
2 forward-right (-pi/4), 3 right (-pi/2), 4 back-right (-3pi/4), 5 back (pi), 6 back-left
(+3pi/4), 7 left (+pi/2); "nearest direction" means the 45-degree sector centred on one of them.
Risk sectors 0-7 are the inner ring (distance <= inner_radius_m), 8-15 the outer ring.

Departures from the authors' code (`ranok92/deepirl`, `DroneFeatureRisk_speedv2`) and why:

1. Units: metres and seconds instead of UCY pixels and frames. Radii 0.65 m / 1.0 m are the
   ReplayIRL paper's; tau_risk = r_int = 0.34 m and 6 speed bins over [0, 1.5) m/s follow the
   metric port of IMPLEMENTATION_NOTES §1.4. Every constant is a `FeaturesConfig` field.
2. Frame: world angles are CCW from +x with forward = heading, instead of the original
   (row, col) image frame with "up" = (-1, 0) and clockwise headings in degrees. Only the frame
   changes; left and right are the agent's true left and right.
3. Real velocities for the agent AND the pedestrians: the agent's velocity is its displacement
   over the last step divided by `dt`. The original multiplied a replayed expert's displacement
   by its speed, so expert "velocities" had magnitude ~speed^2 (§1.4); that quirk is dropped.
4. Heading error with a (near) zero displacement (|displacement| <= 1e-9 m, also the first step
   when `agent_prev_pos == agent_pos`) uses the heading direction instead of the displacement.
   The original's angle function returns 0 for a zero vector, so a stationary agent always read
   "heading straight at the goal" (bin 0) and, with no history, it assumed the motion was "up".
5. Goal direction when the goal coincides with the agent (|goal - agent| <= 1e-9 m): "forward".
   The original took the arg-min over eight all-zero angles, i.e. "forward-left". (The heading
   error is then bin 0, as in the original.) The heading is taken from `agent_heading`, not
   from the last displacement, so the original's "speed 0 -> previous heading" rule is implied
   by whatever the caller passes as heading.
6. Heading change is the unsigned angle between `agent_prev_heading` and `agent_heading`; with
   no history the caller passes equal headings, which gives bin 0 as in the original.
7. Sector look-up is done by sign and magnitude comparisons after a pi/8 rotation instead of an
   arg-min over arctan2 angles. It is the same nearest-direction rule; only exact ties on a
   sector boundary (a measure-zero set, unreachable with the original's integer pixels too,
   since tan(pi/8) is irrational) may fall on the other side. A pedestrian at exactly the
   agent's position goes to the inner "forward" sector (the original's arg-min gave
   forward-left).
8. The miss-distance test is rewritten without trigonometry: |d| |tan phi| < tau is
   |d|^2 (u x d)^2 < tau^2 (u . d)^2 with u . d > 0, and the "sin" variant (|d| sin phi, the
   true closest approach, `cfg.miss_distance == "sin"`) is (u x d)^2 < tau^2 |u|^2.
9. Zero relative velocity (|u| <= 1e-9 m/s) or zero distance counts as HIGH risk. This is the
   original's behaviour kept on purpose (its angle function returns 0 for a zero vector, which
   reads as "closing with zero miss distance"); only the exact-zero test becomes a tolerance.
   A pedestrian without velocity history should be passed with zero velocity (the original
   treated it as stationary).
10. Pedestrians can be absent (`ped_mask` False): they are ignored entirely, as are pedestrians
    at distance >= outer_radius_m (for the risk and the intimate bits alike, as in the original,
    which only looks at pedestrians kept in the 16 sectors).

Faithful quirks kept: the double snapping of the goal direction (quantisation error up to 45
degrees), the always-zero column 12, |tan phi| rather than sin phi by default, and the
heading-error bins being half-open on the left ([e_k, e_{k+1})).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from distributed_irl.config import FeaturesConfig

FEATURE_BLOCKS: tuple[tuple[str, int], ...] = (
    ("heading_error", 4),
    ("goal_direction", 9),
    ("heading_change", 5),
    ("risk", 48),
    ("intimate", 8),
    ("speed", FeaturesConfig().num_speed_bins),
)
"""(block name, size) in column order; the speed block's size is the default config's."""

_DIRECTIONS: tuple[str, ...] = (
    "forward_left",
    "forward",
    "forward_right",
    "right",
    "back_right",
    "back",
    "back_left",
    "left",
)
_RISK_LEVELS: tuple[str, ...] = ("low", "medium", "high")

# Column offsets of the blocks (the speed block's size is the only config-dependent one).
_HEADING_ERROR = 0
_GOAL_DIRECTION = 4
_HEADING_CHANGE = 13
_RISK = 18
_INTIMATE = 66
_SPEED = 74

_EPS_M = 1e-9
"""Displacements, goal vectors and distances shorter than this (metres) count as zero."""
_EPS_SQ = _EPS_M * _EPS_M
_EPS_VEL_SQ = 1e-18
"""Relative velocities with squared norm below this ((m/s)^2) count as zero (high risk)."""

# Direction index from a 3-bit code of a vector w rotated by (pi/8 - heading):
# 4 * (y' < 0) + 2 * (x' < 0) + (|y'| > |x'|). After the pi/8 rotation the 45-degree sectors
# centred on the 8 directions become the 8 octants [m pi/4, (m+1) pi/4), m = 0 (forward) ...
# 7, counter-clockwise, and direction index = (1 - m) mod 8.
_OCTANT_TO_DIRECTION = np.array([1, 0, 6, 7, 2, 3, 5, 4], dtype=np.intp)


def feature_dim(cfg: FeaturesConfig) -> int:
    """Length of the feature vector: 74 + `cfg.num_speed_bins` (80 by default)."""
    return _SPEED + cfg.num_speed_bins


def feature_names(cfg: FeaturesConfig) -> tuple[str, ...]:
    """One readable name per column, in column order.

    Args:
        cfg: feature constants (bin edges and the number of speed bins).

    Returns:
        A tuple of `feature_dim(cfg)` names, e.g. "heading_error_0-22.5deg", "goal_dir_back",
        "heading_change_20deg", "risk_inner_forward_high", "intimate_left", "speed_0.00-0.25".
    """
    edges_deg = [0.0, *(math.degrees(e) for e in cfg.heading_error_edges_rad), 180.0]
    names = [f"heading_error_{lo:.4g}-{hi:.4g}deg" for lo, hi in zip(edges_deg[:-1], edges_deg[1:], strict=True)]
    names += [f"goal_dir_{d}" for d in _DIRECTIONS] + ["goal_dir_unused"]
    names += [f"heading_change_{c:.4g}deg" for c in cfg.heading_change_centres_deg]
    names += [f"risk_{ring}_{d}_{level}" for ring in ("inner", "outer") for d in _DIRECTIONS for level in _RISK_LEVELS]
    names += [f"intimate_{d}" for d in _DIRECTIONS]
    width = cfg.max_speed_mps / cfg.num_speed_bins
    names += [f"speed_{k * width:.2f}-{(k + 1) * width:.2f}" for k in range(cfg.num_speed_bins)]
    return tuple(names)


class _Constants(NamedTuple):
    dim: int
    neg_cos_error_edges: np.ndarray  # (3,) increasing: -cos(edge)
    change_midpoints_rad: np.ndarray  # (4,) midpoints between heading-change centres
    speed_width: float
    last_speed_bin: int
    inner_sq: float
    outer_sq: float
    intimate_sq: float
    tau_sq: float
    use_sin: bool


@functools.lru_cache(maxsize=32)
def _constants(cfg: FeaturesConfig) -> _Constants:
    centres = np.radians(np.asarray(cfg.heading_change_centres_deg, dtype=np.float64))
    return _Constants(
        dim=feature_dim(cfg),
        neg_cos_error_edges=-np.cos(np.asarray(cfg.heading_error_edges_rad, dtype=np.float64)),
        change_midpoints_rad=0.5 * (centres[1:] + centres[:-1]),
        speed_width=cfg.max_speed_mps / cfg.num_speed_bins,
        last_speed_bin=cfg.num_speed_bins - 1,
        inner_sq=cfg.inner_radius_m**2,
        outer_sq=cfg.outer_radius_m**2,
        intimate_sq=cfg.intimate_radius_m**2,
        tau_sq=cfg.risk_threshold_m**2,
        use_sin=cfg.miss_distance == "sin",
    )


def _direction_index(x: np.ndarray, y: np.ndarray, cos_b: np.ndarray | float, sin_b: np.ndarray | float) -> np.ndarray:
    """Nearest of the 8 agent-frame directions for world vectors (x, y).

    Args:
        x, y: (...) world-frame vector components.
        cos_b, sin_b: broadcastable to (...): cos and sin of (pi/8 - heading).

    Returns:
        (...) intp direction index in 0..7 (0 forward-left ... 7 left). A zero vector gives 1.
    """
    rx = x * cos_b - y * sin_b
    ry = x * sin_b + y * cos_b
    code = (ry < 0) * 4 + (rx < 0) * 2 + (np.abs(ry) > np.abs(rx))
    return _OCTANT_TO_DIRECTION[code]


def risk_features(
    agent_pos: np.ndarray,
    agent_prev_pos: np.ndarray,
    agent_heading: np.ndarray,
    agent_prev_heading: np.ndarray,
    goal: np.ndarray,
    ped_pos: np.ndarray,
    ped_vel: np.ndarray,
    ped_mask: np.ndarray,
    cfg: FeaturesConfig,
    dt: float,
) -> np.ndarray:
    """Binary risk features of B agents among N pedestrians (IMPLEMENTATION_NOTES §1.3).

    Args:
        agent_pos: (B, 2) float, agent position in metres, world frame.
        agent_prev_pos: (B, 2) float, agent position one step earlier (== agent_pos with no
            history); the agent's velocity is (agent_pos - agent_prev_pos) / dt.
        agent_heading: (B,) float, current heading in radians, CCW from +x.
        agent_prev_heading: (B,) float, heading one step earlier (== agent_heading with no history).
        goal: (B, 2) float, goal position in metres.
        ped_pos: (B, N, 2) float, pedestrian positions in metres (N may be 0; absent entries may
            hold anything, NaN included).
        ped_vel: (B, N, 2) float, pedestrian velocities in m/s.
        ped_mask: (B, N) bool, True where the pedestrian is present.
        cfg: feature constants.
        dt: seconds per step (0.04 for UCY at 25 fps).

    Returns:
        (B, feature_dim(cfg)) float32 array of 0s and 1s, columns as in `feature_names(cfg)`.
    """
    const = _constants(cfg)
    num_envs = agent_pos.shape[0]
    num_peds = ped_pos.shape[1]
    dim = const.dim
    out = np.zeros((num_envs, dim), dtype=np.float32)
    flat = out.reshape(-1)
    row_start = np.arange(0, num_envs * dim, dim)

    # ------------------------------------------------------------------ agent-only blocks
    disp = agent_pos - agent_prev_pos
    disp_x = disp[:, 0]
    disp_y = disp[:, 1]
    disp_sq = disp_x * disp_x + disp_y * disp_y
    cos_h = np.cos(agent_heading)
    sin_h = np.sin(agent_heading)
    to_goal = goal - agent_pos
    goal_x = to_goal[:, 0]
    goal_y = to_goal[:, 1]
    goal_sq = goal_x * goal_x + goal_y * goal_y
    goal_present = goal_sq > _EPS_SQ

    # 1. Heading error: unsigned angle between the goal direction and the motion (the heading
    #    when the agent did not move), binned by comparing its cosine with cos(edges).
    moving = disp_sq > _EPS_SQ
    motion_x = np.where(moving, disp_x, cos_h)
    motion_y = np.where(moving, disp_y, sin_h)
    motion_sq = np.where(moving, disp_sq, 1.0)
    cos_error = (goal_x * motion_x + goal_y * motion_y) / np.sqrt(np.maximum(goal_sq * motion_sq, _EPS_SQ * _EPS_SQ))
    cos_error = np.where(goal_present, cos_error, 1.0)
    heading_error = np.searchsorted(const.neg_cos_error_edges, -cos_error, side="right")

    # 2. Goal direction: snap the heading to a multiple of 45 degrees, then snap the goal
    #    direction relative to that snapped heading.
    snapped = np.round(agent_heading * (4.0 / math.pi)) * (math.pi / 4.0)
    goal_direction = _direction_index(goal_x, goal_y, np.cos(math.pi / 8 - snapped), np.sin(math.pi / 8 - snapped))
    goal_direction = np.where(goal_present, goal_direction, 1)

    # 3. Heading change: unsigned wrapped angle, nearest centre (ties to the lower bin).
    change = np.abs(np.remainder(agent_heading - agent_prev_heading + math.pi, 2 * math.pi) - math.pi)
    heading_change = np.searchsorted(const.change_midpoints_rad, change, side="left")

    # 6. Speed: floor(speed / width), clipped to the last bin.
    speed_bin = (np.sqrt(disp_sq) / dt / const.speed_width).astype(np.intp)
    np.minimum(speed_bin, const.last_speed_bin, out=speed_bin)

    flat[row_start + heading_error] = 1.0
    flat[row_start + (_GOAL_DIRECTION + goal_direction)] = 1.0
    flat[row_start + (_HEADING_CHANGE + heading_change)] = 1.0
    flat[row_start + (_SPEED + speed_bin)] = 1.0

    # ------------------------------------------------------------------ pedestrian blocks
    # d = p_agent - p_ped for every pedestrian; keep the present ones closer than outer radius.
    d_x = agent_pos[:, 0:1] - ped_pos[:, :, 0]
    d_y = agent_pos[:, 1:2] - ped_pos[:, :, 1]
    dist_sq = d_x * d_x + d_y * d_y
    kept = np.flatnonzero((dist_sq < const.outer_sq) & ped_mask)
    if kept.size == 0:
        out[:, _RISK:_INTIMATE:3] = 1.0  # every sector low
        return out

    env = kept // num_peds
    d_x = d_x.reshape(-1)[kept]
    d_y = d_y.reshape(-1)[kept]
    dist_sq = dist_sq.reshape(-1)[kept]
    vel = ped_vel.reshape(-1, 2)[kept]
    inv_dt = 1.0 / dt
    # u = v_ped - v_agent, the pedestrian's velocity relative to the agent.
    u_x = vel[:, 0] - (disp_x * inv_dt)[env]
    u_y = vel[:, 1] - (disp_y * inv_dt)[env]
    dot = u_x * d_x + u_y * d_y  # > 0 <=> phi < pi/2: closing in
    cross = u_x * d_y - u_y * d_x
    u_sq = u_x * u_x + u_y * u_y
    if const.use_sin:
        near_miss = cross * cross < const.tau_sq * u_sq  # |d| sin(phi) < tau
    else:
        near_miss = dist_sq * (cross * cross) < const.tau_sq * (dot * dot)  # |d| |tan(phi)| < tau
    degenerate = (u_sq <= _EPS_VEL_SQ) | (dist_sq <= _EPS_SQ)  # angle 0 in the original: high
    closing = dot > 0
    high = (closing & near_miss) | degenerate
    level = (closing | degenerate).astype(np.intp) + high

    # Sector of p_ped - p_agent = -d relative to the exact heading: rotate by pi/8 - h + pi.
    angle = math.pi / 8 - agent_heading
    sector = _direction_index(d_x, d_y, -np.cos(angle)[env], -np.sin(angle)[env])
    start = row_start[env]
    # Risk column 18 + 3 k + level with k = sector + 8 (outer ring).
    flat[start + (_RISK + 3 * sector + level) + 24 * (dist_sq > const.inner_sq)] = 1.0
    intimate = dist_sq < const.intimate_sq
    if intimate.any():
        flat[(start + sector)[intimate] + _INTIMATE] = 1.0

    # Sector level = max over its pedestrians: drop "medium" where "high" is set, then set
    # "low" where neither is.
    risk = out[:, _RISK:_INTIMATE].reshape(num_envs, 16, 3)
    risk[:, :, 1] = risk[:, :, 1] > risk[:, :, 2]
    risk[:, :, 0] = (risk[:, :, 1] + risk[:, :, 2]) == 0
    return out
