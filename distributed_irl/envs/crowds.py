"""Crowd models: how the scene's other pedestrians move around the agent (`env.crowd`, `registry.CROWDS`).

A model is built once per scene, `model(scene, env_cfg)`, and answers for B episodes at a time. What it keeps
per episode is its state: a dict of named arrays, each with a leading episode axis, carried in
`CrowdState.crowd`. The simulator selects, merges and checkpoints that state row by row without knowing what
it holds, so a model needs no code for either. Pure numpy.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import numpy as np

from distributed_irl.config import EnvConfig
from distributed_irl.data.scenes import Scene
from distributed_irl.envs.social_force import anisotropy, elliptical_repulsion

if TYPE_CHECKING:
    from distributed_irl.envs.simulator import CrowdState

CrowdArrays = dict[str, np.ndarray]
"""A crowd model's state of B episodes: named arrays, each with the leading episode axis (B, ...)."""

_OFF_TRACK_M = 1e-3
"""A pedestrian closer to its recorded track than this changes no neighbour's force (below a millimetre, the
change is lost in the data's own noise), and skipping it keeps the pair count small."""


class CrowdModel(Protocol):
    """What the simulator asks of a crowd: a fresh state, one step of motion, and who is where."""

    def reset(self, pedestrian: np.ndarray, frame: np.ndarray) -> CrowdArrays:
        """The state of B fresh episodes, each replacing `pedestrian` (B,) from scene frame `frame` (B,)."""
        ...

    def step(self, state: CrowdState) -> CrowdArrays:
        """The crowd's state one frame after `state`: the others' motion over the step, the agent where `state`
        has it (at `pos`, coming from `prev_pos`). `state.crowd` itself is left unchanged."""
        ...

    def pedestrians(self, state: CrowdState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (B, N, 2), velocities (B, N, 2) and presence mask (B, N) of the pedestrians the agent sees
        at the state's frame (never the replaced one; N is the model's choice)."""
        ...

    def max_displacement(self, state: CrowdState) -> np.ndarray:
        """(B, P) metres: the farthest each of the scene's P pedestrians has been from its recorded position so
        far in the episode (what evaluation reports as the crowd's displacement)."""
        ...


CrowdFactory = Callable[[Scene, EnvConfig], CrowdModel]
"""A registered crowd entry: builds the model of one scene (a `CrowdModel` class is one)."""


def present_rows(scene: Scene, frame: np.ndarray, exclude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample rows (B, N) of everyone the recording has at each frame and their mask (B, N).

    N is the largest head count among the B frames; `exclude` (B,) removes the replaced pedestrian.
    """
    first = scene.frame_offsets[frame]
    counts = scene.frame_offsets[frame + 1] - first
    width = int(counts.max()) if len(counts) else 0
    slot = np.arange(width)
    mask = slot[None, :] < counts[:, None]
    rows = scene.frame_order[np.minimum(first[:, None] + slot[None, :], len(scene.frame_order) - 1)]
    mask &= scene.sample_pedestrian[rows] != exclude[:, None]
    return rows, mask


def recorded_crowd(scene: Scene, frame: np.ndarray, exclude: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Recorded positions (B, N, 2), velocities (B, N, 2) and presence mask (B, N) of everyone at each frame."""
    rows, mask = present_rows(scene, frame, exclude)
    return scene.positions[rows], scene.velocities[rows], mask


class ReplayCrowd:
    """The recording as it is: everyone follows its recorded track and never reacts (the paper's protocol).

    Its state is empty.
    """

    def __init__(self, scene: Scene, env_cfg: EnvConfig) -> None:
        self.scene = scene

    def reset(self, pedestrian: np.ndarray, frame: np.ndarray) -> CrowdArrays:
        return {}

    def step(self, state: CrowdState) -> CrowdArrays:
        return state.crowd

    def pedestrians(self, state: CrowdState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return recorded_crowd(self.scene, state.frame, state.pedestrian)

    def max_displacement(self, state: CrowdState) -> np.ndarray:
        return np.zeros((len(state.frame), self.scene.num_pedestrians))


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


class SocialForceCrowd:
    """The recording, stepping aside for the agent: Helbing & Molnar's social force (`SocialForceConfig`, force
    law in `envs.social_force`) on every pedestrian's deviation from its recorded motion, integrated by
    semi-implicit Euler.

    A pedestrian's acceleration is its recorded one plus (v0 - v) / tau plus the repulsions, with
    v0 = v_recorded - offset / lookahead (toward its track `lookahead_s` ahead). Forces are evaluated only
    where they can be non-zero: the agent's within its cutoff, the change of a mutual one in the pairs within
    the cutoff where someone is off its track (in every other pair it is exactly zero).

    State, one row per scene pedestrian: "offset" (B, P, 2) metres off its recorded position, "velocity_offset"
    (B, P, 2) its velocity minus the recorded one, "displacement_max" (B, P) the largest |offset| so far.
    """

    def __init__(self, scene: Scene, env_cfg: EnvConfig) -> None:
        self.scene = scene
        self.cfg = env_cfg.social_force
        self.dt = scene.dt

    def reset(self, pedestrian: np.ndarray, frame: np.ndarray) -> CrowdArrays:
        num, width = len(pedestrian), self.scene.num_pedestrians
        return {
            "offset": np.zeros((num, width, 2)),
            "velocity_offset": np.zeros((num, width, 2)),
            "displacement_max": np.zeros((num, width)),
        }

    def pedestrians(self, state: CrowdState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rows, mask = present_rows(self.scene, state.frame, state.pedestrian)
        episode, who = np.arange(len(rows))[:, None], self.scene.sample_pedestrian[rows]
        pos = self.scene.positions[rows] + state.crowd["offset"][episode, who]
        vel = self.scene.velocities[rows] + state.crowd["velocity_offset"][episode, who]
        return pos, vel, mask

    def max_displacement(self, state: CrowdState) -> np.ndarray:
        return state.crowd["displacement_max"]

    def step(self, state: CrowdState) -> CrowdArrays:
        scene = self.scene
        rows, mask = present_rows(scene, state.frame, state.pedestrian)
        at, slot = np.nonzero(mask)  # the present pedestrians, flat: episode and slot
        row = rows[at, slot]
        who = scene.sample_pedestrian[row]
        offset = state.crowd["offset"][at, who]
        velocity_offset = state.crowd["velocity_offset"][at, who]
        recorded_pos, recorded_vel = scene.positions[row], scene.velocities[row]
        pos = recorded_pos + offset

        acceleration = (-offset / self.cfg.lookahead_s - velocity_offset) / self.cfg.relaxation_time_s
        near, push = self._agent_push(state, at, pos, recorded_pos, recorded_vel)
        acceleration[near] += push
        off_track = offset[:, 0] ** 2 + offset[:, 1] ** 2 > _OFF_TRACK_M**2
        if self.cfg.pedestrian_strength_m2_s2 > 0 and off_track.any():
            index = np.full(mask.shape, -1)
            index[at, slot] = np.arange(len(at))  # slot -> flat entry
            subject, change = self._mutual_change(
                off_track, at, index, pos, recorded_pos, recorded_vel + velocity_offset, recorded_vel
            )
            for axis in range(2):
                acceleration[:, axis] += np.bincount(subject, change[:, axis], len(at))

        velocity_offset = velocity_offset + self.dt * acceleration
        offset = offset + self.dt * velocity_offset
        crowd = {name: array.copy() for name, array in state.crowd.items()}
        crowd["offset"][at, who] = offset
        crowd["velocity_offset"][at, who] = velocity_offset
        displacement = crowd["displacement_max"]
        displacement[at, who] = np.maximum(displacement[at, who], np.hypot(offset[:, 0], offset[:, 1]))
        return crowd

    def _repulsion(
        self, subject: np.ndarray, source: np.ndarray, source_vel: np.ndarray, walking: np.ndarray, strength: float
    ) -> np.ndarray:
        """(K, 2) the anisotropic elliptical repulsion on subjects at `subject` from sources at `source`."""
        cfg = self.cfg
        force = elliptical_repulsion(
            subject - source, source_vel * cfg.step_time_s, strength, cfg.range_m, cfg.cutoff_m
        )
        return force * anisotropy(walking, force, cfg.behind_weight)[:, None]

    def _agent_push(
        self, state: CrowdState, at: np.ndarray, pos: np.ndarray, recorded_pos: np.ndarray, recorded_vel: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(near, force): the flat entries within the agent's cutoff and the agent's push on each.

        The agent pushes a pedestrian only by as much as its push exceeds the replaced pedestrian's recorded one
        (while its track lasts): each tolerates the pressure it took in the recording, so an agent that walks
        the replaced pedestrian's path moves nobody, and one that keeps away leaves the recorded crowd as it was.
        """
        scene, strength = self.scene, self.cfg.agent_strength_m2_s2
        # Per episode: the agent, and the replaced pedestrian where its recorded track has it.
        agent_vel = (state.pos - state.prev_pos) / self.dt
        track = scene.track_offsets[state.pedestrian] + state.frame - scene.start_frames[state.pedestrian]
        walking_then = track < scene.track_offsets[state.pedestrian + 1]
        track = np.minimum(track, scene.track_offsets[state.pedestrian + 1] - 1)
        # Beyond the cutoff the agent's push is zero, and so is its excess over anything.
        agent = state.pos[at]
        near = np.flatnonzero((pos[:, 0] - agent[:, 0]) ** 2 + (pos[:, 1] - agent[:, 1]) ** 2 <= self.cfg.cutoff_m**2)
        episode = at[near]
        push = self._repulsion(pos[near], agent[near], agent_vel[episode], recorded_vel[near], strength)
        recorded_push = self._repulsion(
            recorded_pos[near],
            scene.positions[track[episode]],
            scene.velocities[track[episode]],
            recorded_vel[near],
            strength,
        )
        return near, _excess(push, recorded_push * walking_then[episode, None])

    def _mutual_change(
        self,
        off_track: np.ndarray,
        at: np.ndarray,
        index: np.ndarray,
        pos: np.ndarray,
        recorded_pos: np.ndarray,
        vel: np.ndarray,
        recorded_vel: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(subject, change): the change of the mutual repulsions from the recorded ones, on each subject entry,
        in the pairs within the cutoff where someone is off its track."""
        strength = self.cfg.pedestrian_strength_m2_s2
        subject, source = _pairs_with(np.flatnonzero(off_track), at, index, pos, self.cfg.cutoff_m)
        off_track_source = off_track[source]
        # Each pair once per direction: the force on the subject, and on an on-track source from it.
        subject, source = (
            np.concatenate([subject, source[~off_track_source]]),
            np.concatenate([source, subject[~off_track_source]]),
        )
        now = self._repulsion(pos[subject], pos[source], vel[source], recorded_vel[subject], strength)
        then = self._repulsion(
            recorded_pos[subject], recorded_pos[source], recorded_vel[source], recorded_vel[subject], strength
        )
        # Only the change in strength acts, along its present direction: the pair is pushed back toward its
        # recorded spacing. (The change of direction of a close pair's force would turn a pair that drifted a
        # millimetre around itself further around, an instability of any residual force.)
        return subject, _excess(now, then, floor=-np.inf)
