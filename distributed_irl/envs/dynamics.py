"""The batched crowd simulator core shared by the single and the vector env (pure numpy).

One `CrowdCore` per scene holds the replayed pedestrians; `CrowdState` holds B episodes as
arrays with a leading episode axis. `step_state` is the deterministic kinematics; everything the
envs return (features, reward, termination, evaluation info) comes from `CrowdCore.observe`.
No ray, no torch, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from distributed_irl.config import EnvConfig, FeaturesConfig
from distributed_irl.data.scenes import Scene
from distributed_irl.envs.reward import handcrafted_reward
from distributed_irl.envs.social_force import anisotropy, elliptical_repulsion
from distributed_irl.features.risk import feature_dim, risk_features

INTIMATE_DISTANCE_M = 0.5
"""Hall's intimate zone [0, 0.5] m, used by the intrusion counts."""
PERSONAL_DISTANCE_M = 1.2
"""Hall's personal zone (0.5, 1.2] m."""
STILL_DISTANCE_M = 1e-4
"""A step shorter than this (metres) keeps the previous heading, for the tracker and the experts alike."""
_OFF_TRACK_M = 1e-3
"""A pedestrian closer to its recorded track than this changes no neighbour's force (below a millimetre, the
change is lost in the data's own noise), and skipping it keeps the pair count small."""
CROWD_FIELDS = ("crowd_offset", "crowd_velocity_offset", "crowd_displacement_max")
"""The `CrowdState` fields of the reacting crowd."""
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
    crowd_offset: np.ndarray
    """(B, C, 2) float64 how far each of the scene's pedestrians is off its recorded position. C is the scene's
    pedestrian count in a social-force crowd and 0 in replay (where nobody leaves its track)."""
    crowd_velocity_offset: np.ndarray
    """(B, C, 2) float64 each pedestrian's velocity minus its recorded velocity."""
    crowd_displacement_max: np.ndarray
    """(B, C) float64 the largest |crowd_offset| of each pedestrian so far in the episode."""


@dataclass(frozen=True)
class Observation:
    """What one call of `CrowdCore.observe` computes for B episodes."""

    features: np.ndarray
    """(B, F) float32 risk features: the policy's observation."""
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


def step_state(
    state: CrowdState, action: np.ndarray, cfg: EnvConfig, dt: float, crowd: dict[str, np.ndarray] | None = None
) -> CrowdState:
    """Deterministic unicycle kinematics: the heading turns first, then the agent moves along it.

    Args:
        action: (B, 2) in [-1, 1] (clipped): target forward speed (-1 -> 0, 1 -> max_speed_mps)
            and heading rate (-1 -> -max, 1 -> +max rad/s).
        crowd: the crowd fields one step on (`CrowdCore.move_crowd`); None keeps them (replay).
    """
    if crowd is None:
        crowd = {name: getattr(state, name) for name in CROWD_FIELDS}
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
        **crowd,
    )


def _initial_heading(positions: np.ndarray) -> float:
    travel = np.linalg.norm(positions - positions[0], axis=1)
    far = np.flatnonzero(travel >= _MIN_HEADING_TRAVEL_M)
    target = positions[far[0]] if len(far) else positions[-1]
    delta = target - positions[0]
    return float(np.arctan2(delta[1], delta[0])) if np.any(delta) else 0.0


def _excess(force: np.ndarray, baseline: np.ndarray, floor: float = 0.0) -> np.ndarray:
    """(K, 2) `force` with its strength less `baseline`'s, down to `floor` (below 0 the force turns around)."""
    strength = np.hypot(force[:, 0], force[:, 1])
    excess = np.maximum(strength - np.hypot(baseline[:, 0], baseline[:, 1]), floor)
    return force * (excess / np.maximum(strength, 1e-12))[:, None]


def _pairs_with(
    off_track: np.ndarray, episode: np.ndarray, index: np.ndarray, pos: np.ndarray, cutoff_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(subject, source) flat entries of the ordered pairs of present pedestrians of one episode whose subject is
    off its track and closer to the source than `cutoff_m`.

    Args:
        off_track: (M,) flat entries of the pedestrians off their tracks.
        episode: (S,) each flat entry's episode.
        index: (B, N) the flat entry of each slot, -1 where nobody is present.
        pos: (S, 2) positions of the flat entries.
    """
    candidate = index[episode[off_track]]  # (M, N): everyone in the subject's episode
    present = candidate >= 0
    candidate = np.where(present, candidate, 0)
    x, y = pos[:, 0], pos[:, 1]
    near = (x[candidate] - x[off_track][:, None]) ** 2 + (y[candidate] - y[off_track][:, None]) ** 2 <= cutoff_m**2
    near &= present & (candidate != off_track[:, None])
    pair, column = np.nonzero(near)
    return off_track[pair], candidate[pair, column]


class CrowdCore:
    """A scene's pedestrians replayed frame by frame, with one of them replaced by the agent.

    With `env.crowd: social_force` the others react to the agent (`move_crowd`); in replay they do not.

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
        self.num_features = feature_dim(features_cfg)
        starts = scene.track_offsets[:-1]
        ends = scene.track_offsets[1:] - 1
        self.start_pos = scene.positions[starts]
        self.goal_pos = scene.positions[ends]
        self.start_heading = np.array(
            [_initial_heading(scene.track(p)[1]) for p in range(scene.num_pedestrians)], dtype=np.float64
        )
        self.end_frame = np.minimum(scene.data_end_frames, scene.num_frames - 1)
        self.pedestrian_radius = 0.5 * env_cfg.pedestrian_diameter_m
        self.reactive = env_cfg.crowd == "social_force"
        self.crowd_width = scene.num_pedestrians if self.reactive else 0
        """C of the state's crowd arrays."""

    def empty_crowd(self, num: int) -> dict[str, np.ndarray]:
        """The crowd fields of B = `num` fresh episodes: everyone on its recorded track."""
        return {
            "crowd_offset": np.zeros((num, self.crowd_width, 2)),
            "crowd_velocity_offset": np.zeros((num, self.crowd_width, 2)),
            "crowd_displacement_max": np.zeros((num, self.crowd_width)),
        }

    def reset(self, pedestrians: np.ndarray) -> tuple[CrowdState, Observation]:
        """Start B episodes, one replacing each given pedestrian at its first frame and position."""
        pedestrians = np.asarray(pedestrians, dtype=np.int64)
        num = len(pedestrians)
        heading = self.start_heading[pedestrians]
        pos = self.start_pos[pedestrians]
        state = CrowdState(
            pedestrian=pedestrians,
            frame=self.scene.start_frames[pedestrians].copy(),
            step=np.zeros(num, dtype=np.int64),
            pos=pos.copy(),
            prev_pos=pos.copy(),
            heading=heading.copy(),
            prev_heading=heading.copy(),
            goal=self.goal_pos[pedestrians].copy(),
            end_frame=self.end_frame[pedestrians],
            num_collisions=np.zeros(num, dtype=np.int64),
            **self.empty_crowd(num),
        )
        return state, self.observe(state, at_reset=True)

    def step(self, state: CrowdState, action: np.ndarray) -> tuple[CrowdState, Observation]:
        """One simulator step of every episode: the agent's kinematics and the crowd's, then the new observation."""
        action = np.asarray(action, dtype=np.float64).reshape(len(state.frame), 2)
        moved = step_state(state, action, self.env_cfg, self.dt, self.move_crowd(state) if self.reactive else None)
        obs = self.observe(moved)
        moved.num_collisions[:] += obs.collision  # the state was created by step_state above
        return moved, obs

    def present_rows(self, frame: np.ndarray, exclude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sample rows (B, N) of everyone present at each frame and their mask (B, N).

        N is the largest head count among the B frames; `exclude` (B,) removes the replaced pedestrian.
        """
        scene = self.scene
        first = scene.frame_offsets[frame]
        counts = scene.frame_offsets[frame + 1] - first
        width = int(counts.max()) if len(counts) else 0
        slot = np.arange(width)
        mask = slot[None, :] < counts[:, None]
        rows = scene.frame_order[np.minimum(first[:, None] + slot[None, :], len(scene.frame_order) - 1)]
        mask &= scene.sample_pedestrian[rows] != exclude[:, None]
        return rows, mask

    def pedestrians_at(self, frame: np.ndarray, exclude: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Recorded positions (B, N, 2), velocities (B, N, 2) and presence mask (B, N) of everyone at each frame."""
        rows, mask = self.present_rows(frame, exclude)
        return self.scene.positions[rows], self.scene.velocities[rows], mask

    def crowd_at(self, state: CrowdState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (B, N, 2), velocities (B, N, 2) and mask (B, N) of the crowd the agent sees: the recorded
        one, moved by the social force where the crowd reacts."""
        rows, mask = self.present_rows(state.frame, state.pedestrian)
        pos, vel = self.scene.positions[rows], self.scene.velocities[rows]
        if self.reactive:
            episode, who = np.arange(len(rows))[:, None], self.scene.sample_pedestrian[rows]
            pos = pos + state.crowd_offset[episode, who]
            vel = vel + state.crowd_velocity_offset[episode, who]
        return pos, vel, mask

    def move_crowd(self, state: CrowdState) -> dict[str, np.ndarray]:
        """The crowd fields one step after `state`: Helbing & Molnar's social force on every pedestrian's
        deviation from its recorded motion (`SocialForceConfig`), integrated by semi-implicit Euler.

        A pedestrian's acceleration is its recorded one plus (v0 - v) / tau plus the repulsions, with
        v0 = v_recorded - offset / lookahead (toward its track `lookahead_s` ahead). Forces are evaluated only
        where they can be non-zero: the agent's within its cutoff, the change of a mutual one in the pairs within
        the cutoff where someone is off its track (in every other pair it is exactly zero).
        """
        sf = self.env_cfg.social_force
        scene = self.scene
        rows, mask = self.present_rows(state.frame, state.pedestrian)
        at, slot = np.nonzero(mask)  # the present pedestrians, flat: episode and slot
        row = rows[at, slot]
        who = scene.sample_pedestrian[row]
        offset = state.crowd_offset[at, who]
        velocity_offset = state.crowd_velocity_offset[at, who]
        recorded_pos, recorded_vel = scene.positions[row], scene.velocities[row]
        pos = recorded_pos + offset

        def repulsion(subject, source, source_vel, walking, strength):
            force = elliptical_repulsion(
                subject - source, source_vel * sf.step_time_s, strength, sf.range_m, sf.cutoff_m
            )
            return force * anisotropy(walking, force, sf.behind_weight)[:, None]

        acceleration = (-offset / sf.lookahead_s - velocity_offset) / sf.relaxation_time_s
        # The agent pushes a pedestrian only by as much as its push exceeds the replaced pedestrian's recorded one
        # (while its track lasts): each tolerates the pressure it took in the recording, so an agent that walks
        # the replaced pedestrian's path moves nobody, and one that keeps away leaves the recorded crowd as it was.
        # Per episode: the agent, and the replaced pedestrian where its recorded track has it.
        agent_vel = (state.pos - state.prev_pos) / self.dt
        track = scene.track_offsets[state.pedestrian] + state.frame - scene.start_frames[state.pedestrian]
        walking_then = track < scene.track_offsets[state.pedestrian + 1]
        track = np.minimum(track, scene.track_offsets[state.pedestrian + 1] - 1)
        # Beyond the cutoff the agent's push is zero, and so is its excess over anything.
        agent = state.pos[at]
        near = np.flatnonzero((pos[:, 0] - agent[:, 0]) ** 2 + (pos[:, 1] - agent[:, 1]) ** 2 <= sf.cutoff_m**2)
        episode = at[near]
        push = repulsion(pos[near], agent[near], agent_vel[episode], recorded_vel[near], sf.agent_strength_m2_s2)
        recorded_push = repulsion(
            recorded_pos[near],
            scene.positions[track[episode]],
            scene.velocities[track[episode]],
            recorded_vel[near],
            sf.agent_strength_m2_s2,
        )
        acceleration[near] += _excess(push, recorded_push * walking_then[episode, None])

        off_track = offset[:, 0] ** 2 + offset[:, 1] ** 2 > _OFF_TRACK_M**2
        if sf.pedestrian_strength_m2_s2 > 0 and off_track.any():
            index = np.full(mask.shape, -1)
            index[at, slot] = np.arange(len(at))  # slot -> flat entry
            subject, source = _pairs_with(np.flatnonzero(off_track), at, index, pos, sf.cutoff_m)
            off_track_source = off_track[source]
            # Each pair once per direction: the force on the subject, and on an on-track source from it.
            subject, source = (
                np.concatenate([subject, source[~off_track_source]]),
                np.concatenate([source, subject[~off_track_source]]),
            )
            strength = sf.pedestrian_strength_m2_s2
            vel = recorded_vel + velocity_offset
            now = repulsion(pos[subject], pos[source], vel[source], recorded_vel[subject], strength)
            then = repulsion(
                recorded_pos[subject], recorded_pos[source], recorded_vel[source], recorded_vel[subject], strength
            )
            # Only the change in strength acts, along today's direction: the pair is pushed back toward its
            # recorded spacing. (The change of direction of a close pair's force would turn a pair that drifted a
            # millimetre around itself further around, an instability of any residual force.)
            change = _excess(now, then, floor=-np.inf)
            for axis in range(2):
                acceleration[:, axis] += np.bincount(subject, change[:, axis], len(at))

        velocity_offset = velocity_offset + self.dt * acceleration
        offset = offset + self.dt * velocity_offset
        crowd = {name: getattr(state, name).copy() for name in CROWD_FIELDS}
        crowd["crowd_offset"][at, who] = offset
        crowd["crowd_velocity_offset"][at, who] = velocity_offset
        displacement = crowd["crowd_displacement_max"]
        displacement[at, who] = np.maximum(displacement[at, who], np.hypot(offset[:, 0], offset[:, 1]))
        return crowd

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
        features = risk_features(
            state.pos,
            state.prev_pos,
            state.heading,
            state.prev_heading,
            state.goal,
            ped_pos,
            ped_vel,
            mask,
            self.features_cfg,
            self.dt,
        )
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
            nearest_distance=nearest,
            num_intimate=intimate,
            num_personal=(distances <= PERSONAL_DISTANCE_M).sum(axis=1) - intimate,
            goal_distance=goal_distance,
            ground_truth_pos=self.ground_truth_position(state),
            distances=distances,
        )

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
