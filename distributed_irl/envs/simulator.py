"""The batched crowd simulator core shared by the single and the vector env (pure numpy).

One `CrowdCore` per scene holds the recorded pedestrians and the crowd model that moves them
(`env.crowd`, `envs.crowds`); `CrowdState` holds B episodes as arrays with a leading episode axis.
`step_state` is the agent's deterministic kinematics; everything the envs return (features, reward,
termination, evaluation info) comes from `CrowdCore.observe`. No ray, no torch, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from distributed_irl.config import EnvConfig, FeaturesConfig
from distributed_irl.data.scenes import Scene
from distributed_irl.envs.crowds import CrowdArrays, CrowdModel, recorded_crowd
from distributed_irl.envs.reward import handcrafted_reward
from distributed_irl.features.neighbours import neighbour_observation, observation_layout
from distributed_irl.features.risk import risk_features
from distributed_irl.registry import CROWDS

INTIMATE_DISTANCE_M = 0.5
"""Hall's intimate zone [0, 0.5] m, used by the intrusion counts."""
PERSONAL_DISTANCE_M = 1.2
"""Hall's personal zone (0.5, 1.2] m."""
STILL_DISTANCE_M = 1e-4
"""A step shorter than this (metres) keeps the previous heading, for the tracker and the experts alike."""
CROWD_PREFIX = "crowd_"
"""`state_arrays` names the crowd model's arrays with this prefix (no agent field starts with it)."""
_MIN_HEADING_TRAVEL_M = 0.05
"""A pedestrian's initial heading is the direction to where it first gets this far from its start."""


@dataclass(frozen=True)
class CrowdState:
    """B episodes of the crowd simulator, every field with a leading episode axis.

    Positions are metres in the scene's world frame; headings radians CCW from +x.
    """

    pedestrian: np.ndarray
    """(B,) int64 index of the pedestrian the agent replaces."""
    frame: np.ndarray
    """(B,) int64 scene frame of the current state."""
    step: np.ndarray
    """(B,) int64 steps taken in the episode."""
    pos: np.ndarray
    """(B, 2) float64 agent position."""
    prev_pos: np.ndarray
    """(B, 2) float64 agent position one step earlier (== pos at reset)."""
    heading: np.ndarray
    """(B,) float64 agent heading."""
    prev_heading: np.ndarray
    """(B,) float64 agent heading one step earlier (== heading at reset)."""
    goal: np.ndarray
    """(B, 2) float64 the replaced pedestrian's last position."""
    end_frame: np.ndarray
    """(B,) int64 last frame with data for this episode; reaching it truncates."""
    num_collisions: np.ndarray
    """(B,) int64 steps so far that began in collision."""
    crowd: CrowdArrays
    """The crowd model's own state (`CrowdModel`): named arrays, each with the leading episode axis."""


def state_arrays(state: CrowdState) -> dict[str, np.ndarray]:
    """Every array of `state` by name, the crowd's prefixed `CROWD_PREFIX` (a checkpoint's `env_state`)."""
    arrays = {f.name: getattr(state, f.name) for f in fields(CrowdState) if f.name != "crowd"}
    return {**arrays, **{CROWD_PREFIX + name: array for name, array in state.crowd.items()}}


def state_from_arrays(arrays: dict[str, np.ndarray]) -> CrowdState:
    """The state whose `state_arrays` are `arrays`."""
    crowd = {name[len(CROWD_PREFIX) :]: array for name, array in arrays.items() if name.startswith(CROWD_PREFIX)}
    return CrowdState(**{name: a for name, a in arrays.items() if not name.startswith(CROWD_PREFIX)}, crowd=crowd)


@dataclass(frozen=True)
class Observation:
    """What one call of `CrowdCore.observe` computes for B episodes."""

    features: np.ndarray
    """(B, F) float32 the observation (`CrowdCore.layout`): the risk features, then the neighbour block where
    `env.observation` is neighbours."""
    reward: np.ndarray
    """(B,) float64 hand-crafted reward of the step that led here (0 at reset)."""
    terminated: np.ndarray
    """(B,) bool the goal is reached, or a collision ended the episode (`collided`)."""
    truncated: np.ndarray
    """(B,) bool out of steps or out of data (never together with terminated)."""
    collision: np.ndarray
    """(B,) bool a pedestrian centre is closer than one diameter."""
    collided: np.ndarray
    """(B,) bool a collision ended the episode (a core built with `end_on_collision`; `terminated` is set too)."""
    collision_by_agent: np.ndarray
    """(B,) bool the agent caused the collision (`agent_caused_contact`); False where there is none."""
    nearest_distance: np.ndarray
    """(B,) float64 metres to the nearest present pedestrian (inf if none)."""
    num_intimate: np.ndarray
    """(B,) int64 pedestrians within [0, 0.5] m."""
    num_personal: np.ndarray
    """(B,) int64 pedestrians within (0.5, 1.2] m."""
    goal_distance: np.ndarray
    """(B,) float64 metres to the goal."""
    ground_truth_pos: np.ndarray
    """(B, 2) float64 where the replaced pedestrian was at this frame (its last position once its track ends)."""
    distances: np.ndarray
    """(B, N) float64 metres to the present pedestrians, inf where `ped_mask` is False."""


def agent_caused_contact(
    offset: np.ndarray,
    distances: np.ndarray,
    agent_velocity: np.ndarray,
    ped_velocity: np.ndarray,
    diameter_m: float,
) -> np.ndarray:
    """(B,) bool: the agent caused its contact with the crowd, judged at one step.

    For each pedestrian in contact (closer than `diameter_m`), with u the unit vector from the agent to it, the
    agent closes in at agent_velocity . u and the pedestrian at -ped_velocity . u, each velocity its own
    displacement over the step that brought the contact. The agent caused the step if, for at least one of them,
    it closed in (speed > 0) at least as fast as the pedestrian: a party that did not close in never caused a
    contact, and ties between two that did go to the agent, so that what a policy causes is not understated. A
    pedestrian exactly on the agent has no direction, so neither closes in. No contact: False.

    Args:
        offset: (B, N, 2) metres from the agent to each pedestrian.
        distances: (B, N) metres to each pedestrian, inf where nobody is present.
        agent_velocity: (B, 2) m/s.
        ped_velocity: (B, N, 2) m/s.
    """
    contact = distances < diameter_m
    unit = np.divide(
        offset,
        distances[..., None],
        out=np.zeros_like(offset),
        where=contact[..., None] & (distances[..., None] > 0),
    )
    agent_closing = np.einsum("bk,bnk->bn", agent_velocity, unit)
    ped_closing = -np.einsum("bnk,bnk->bn", ped_velocity, unit)
    return np.any(contact & (agent_closing > 0) & (agent_closing >= ped_closing), axis=1)


def step_state(
    state: CrowdState, action: np.ndarray, cfg: EnvConfig, dt: float, crowd: CrowdArrays | None = None
) -> CrowdState:
    """Deterministic unicycle kinematics: the heading turns first, then the agent moves along it.

    Args:
        action: (B, 2) in [-1, 1] (clipped): target forward speed (-1 -> 0, 1 -> max_speed_mps)
            and heading rate (-1 -> -max, 1 -> +max rad/s).
        crowd: the crowd's state one step on (`CrowdModel.step`); None keeps `state.crowd`.
    """
    action = np.clip(action, -1.0, 1.0)
    distance = (action[:, 0] + 1.0) * (0.5 * cfg.max_speed_mps * dt)
    heading = state.heading + action[:, 1] * (cfg.max_heading_rate_rad_s * dt)
    heading = (heading + np.pi) % (2 * np.pi) - np.pi
    pos = np.empty_like(state.pos)
    pos[:, 0] = state.pos[:, 0] + distance * np.cos(heading)
    pos[:, 1] = state.pos[:, 1] + distance * np.sin(heading)
    return CrowdState(
        pedestrian=state.pedestrian,
        frame=state.frame + 1,
        step=state.step + 1,
        pos=pos,
        prev_pos=state.pos,
        heading=heading,
        prev_heading=state.heading,
        goal=state.goal,
        end_frame=state.end_frame,
        num_collisions=state.num_collisions.copy(),
        crowd=state.crowd if crowd is None else crowd,
    )


def _initial_heading(positions: np.ndarray) -> float:
    travel = np.linalg.norm(positions - positions[0], axis=1)
    far = np.flatnonzero(travel >= _MIN_HEADING_TRAVEL_M)
    target = positions[far[0]] if len(far) else positions[-1]
    delta = target - positions[0]
    return float(np.arctan2(delta[1], delta[0])) if np.any(delta) else 0.0


class CrowdCore:
    """A scene's pedestrians frame by frame, with one of them replaced by the agent.

    The others move as the crowd model `env.crowd` names (`registry.CROWDS`) has them, built once here.

    `end_on_collision` (the training workers pass `env.end_on_collision`) ends an episode at its first
    collision; every other user of the core (evaluation, renders, demonstrations) runs past collisions.
    """

    def __init__(
        self, scene: Scene, env_cfg: EnvConfig, features_cfg: FeaturesConfig, end_on_collision: bool = False
    ) -> None:
        self.scene = scene
        self.env_cfg = env_cfg
        self.end_on_collision = end_on_collision
        self.features_cfg = features_cfg
        self.dt = scene.dt
        self.layout = observation_layout(env_cfg, features_cfg)
        """The observation's columns: the risk features, then the neighbour block where there is one."""
        self.num_features = self.layout.dim
        starts = scene.track_offsets[:-1]
        ends = scene.track_offsets[1:] - 1
        self.start_pos = scene.positions[starts]
        self.goal_pos = scene.positions[ends]
        self.start_heading = np.array(
            [_initial_heading(scene.track(p)[1]) for p in range(scene.num_pedestrians)], dtype=np.float64
        )
        self.end_frame = np.minimum(scene.data_end_frames, scene.num_frames - 1)
        self.pedestrian_radius = 0.5 * env_cfg.pedestrian_diameter_m
        self.crowd: CrowdModel = CROWDS.get(env_cfg.crowd)(scene, env_cfg)

    def reset(self, pedestrians: np.ndarray) -> tuple[CrowdState, Observation]:
        """Start B episodes, one replacing each given pedestrian at its first frame and position."""
        pedestrians = np.asarray(pedestrians, dtype=np.int64)
        num = len(pedestrians)
        heading = self.start_heading[pedestrians]
        pos = self.start_pos[pedestrians]
        frame = self.scene.start_frames[pedestrians].copy()
        state = CrowdState(
            pedestrian=pedestrians,
            frame=frame,
            step=np.zeros(num, dtype=np.int64),
            pos=pos.copy(),
            prev_pos=pos.copy(),
            heading=heading.copy(),
            prev_heading=heading.copy(),
            goal=self.goal_pos[pedestrians].copy(),
            end_frame=self.end_frame[pedestrians],
            num_collisions=np.zeros(num, dtype=np.int64),
            crowd=self.crowd.reset(pedestrians, frame),
        )
        return state, self.observe(state, at_reset=True)

    def restore(self, arrays: dict[str, np.ndarray]) -> CrowdState:
        """The state whose `state_arrays` a checkpoint holds, with the crowd arrays this core's model keeps: one
        the checkpoint lacks starts as in a fresh episode, one the model does not keep is dropped (such as the
        social-force arrays of width 0 in a replay checkpoint)."""
        state = state_from_arrays(arrays)
        fresh = self.crowd.reset(state.pedestrian, state.frame)
        crowd = {name: state.crowd.get(name, array) for name, array in fresh.items()}
        return replace(state, crowd=crowd)

    def step(self, state: CrowdState, action: np.ndarray) -> tuple[CrowdState, Observation]:
        """One simulator step of every episode: the agent's kinematics and the crowd's, then the new observation."""
        action = np.asarray(action, dtype=np.float64).reshape(len(state.frame), 2)
        moved = step_state(state, action, self.env_cfg, self.dt, self.crowd.step(state))
        obs = self.observe(moved)
        moved.num_collisions[:] += obs.collision  # the state was created by step_state above
        return moved, obs

    def pedestrians_at(self, frame: np.ndarray, exclude: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Recorded positions (B, N, 2), velocities (B, N, 2) and presence mask (B, N) of everyone at each frame."""
        return recorded_crowd(self.scene, frame, exclude)

    def crowd_at(self, state: CrowdState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (B, N, 2), velocities (B, N, 2) and mask (B, N) of the crowd the agent sees, as the crowd
        model has it."""
        return self.crowd.pedestrians(state)

    def ground_truth_position(self, state: CrowdState) -> np.ndarray:
        """(B, 2) where each replaced pedestrian really was at the state's frame."""
        scene = self.scene
        p = state.pedestrian
        index = np.clip(state.frame - scene.start_frames[p], 0, scene.track_offsets[p + 1] - scene.track_offsets[p] - 1)
        return scene.positions[scene.track_offsets[p] + index]

    def observe(self, state: CrowdState, at_reset: bool = False) -> Observation:
        """Features, reward, termination and evaluation info of the current state."""
        ped_pos, ped_vel, mask = self.crowd_at(state)
        offset = ped_pos - state.pos[:, None, :]
        distances = np.where(mask, np.sqrt(np.einsum("bnk,bnk->bn", offset, offset)), np.inf)
        nearest = distances.min(axis=1, initial=np.inf)
        intimate = (distances <= INTIMATE_DISTANCE_M).sum(axis=1)
        seen = (state.pos, state.prev_pos, state.heading, state.prev_heading, state.goal, ped_pos, ped_vel, mask)
        features = risk_features(*seen, self.features_cfg, self.dt)
        if self.layout.num_neighbours:
            turn = self.env_cfg.max_heading_rate_rad_s * self.dt
            block = neighbour_observation(*seen, self.layout.num_neighbours, self.dt, turn)
            features = np.concatenate([features, block], axis=1)
        to_goal = state.goal - state.pos
        goal_distance = np.sqrt(to_goal[:, 0] ** 2 + to_goal[:, 1] ** 2)
        collision = nearest < self.env_cfg.pedestrian_diameter_m
        collided = collision & (self.end_on_collision and not at_reset)
        terminated = (goal_distance <= self.env_cfg.goal_radius_m) | collided
        truncated = ~terminated & ((state.step >= self.env_cfg.max_steps) | (state.frame >= state.end_frame))
        if at_reset:
            reward = np.zeros(len(state.frame))
        else:
            reward = handcrafted_reward(
                state.prev_pos,
                state.pos,
                state.goal,
                nearest,
                self.pedestrian_radius,
                self.env_cfg.goal_radius_m,
                self.env_cfg.reward,
            )
        return Observation(
            features=features,
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            collision=collision,
            collided=collided,
            collision_by_agent=self._collision_by_agent(state, collision, offset, distances),
            nearest_distance=nearest,
            num_intimate=intimate,
            num_personal=(distances <= PERSONAL_DISTANCE_M).sum(axis=1) - intimate,
            goal_distance=goal_distance,
            ground_truth_pos=self.ground_truth_position(state),
            distances=distances,
        )

    def _collision_by_agent(
        self, state: CrowdState, collision: np.ndarray, offset: np.ndarray, distances: np.ndarray
    ) -> np.ndarray:
        """(B,) `agent_caused_contact` of the episodes in collision, with everyone's displacement over the step that
        led here (`CrowdModel.step_velocities`); judged only where there is a collision. At reset the agent has not
        moved (prev_pos == pos), so a contact the episode starts in is never the agent's."""
        by_agent = np.zeros_like(collision)
        hit = np.flatnonzero(collision)
        if len(hit):
            agent_velocity = (state.pos[hit] - state.prev_pos[hit]) / self.dt
            ped_velocity = self.crowd.step_velocities(state)[hit]
            by_agent[hit] = agent_caused_contact(
                offset[hit], distances[hit], agent_velocity, ped_velocity, self.env_cfg.pedestrian_diameter_m
            )
        return by_agent

    def paced_track_position(self, state: CrowdState, pace: float) -> np.ndarray:
        """(B, 2) where each replaced pedestrian's path is at the next frame when walked at `pace` times its
        recorded speed: the track at (frame + 1 - start) * pace frames, interpolated, held at its ends."""
        scene = self.scene
        p = state.pedestrian
        last = scene.track_offsets[p + 1] - scene.track_offsets[p] - 1
        elapsed = np.clip((state.frame + 1 - scene.start_frames[p]) * pace, 0, last)
        lo = np.floor(elapsed).astype(np.int64)
        weight = (elapsed - lo)[:, None]
        rows = scene.track_offsets[p] + lo
        return (1.0 - weight) * scene.positions[rows] + weight * scene.positions[rows + (lo < last)]

    def ground_truth_action(self, state: CrowdState, pace: float = 1.0) -> np.ndarray:
        """(B, 2) actions in [-1, 1] that steer each agent onto its pedestrian's next true position.

        A closed-loop tracker: the heading turns toward the next position (within the rate limit)
        and the speed covers the remaining distance (within the speed limit), so replaying them
        follows the true path with near-zero drift wherever the pedestrian stays inside the limits.
        With `pace` != 1 it follows the same path at pace times the recorded speed
        (`paced_track_position`): how a person who walked a little slower or faster would fare.
        """
        target = self.paced_track_position(state, pace)  # at pace 1 exactly the next true position
        delta = target - state.pos
        distance = np.linalg.norm(delta, axis=1)
        desired = np.where(distance > STILL_DISTANCE_M, np.arctan2(delta[:, 1], delta[:, 0]), state.heading)
        turn = (desired - state.heading + np.pi) % (2 * np.pi) - np.pi
        rate = np.clip(turn / (self.env_cfg.max_heading_rate_rad_s * self.dt), -1.0, 1.0)
        # Where the turn is rate-limited, move only as far as brings the agent closest to the target.
        residual = turn - rate * self.env_cfg.max_heading_rate_rad_s * self.dt
        along = distance * np.maximum(np.cos(residual), 0.0)
        speed = np.clip(along / self.dt / self.env_cfg.max_speed_mps, 0.0, 1.0)
        return np.stack([2.0 * speed - 1.0, rate], axis=1)
