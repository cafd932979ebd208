"""Crowd models: how the scene's other pedestrians move around the agent (`env.crowd`, `registry.CROWDS`).

A model is built once per scene, `model(scene, env_cfg)`, and answers for B episodes at a time. What it keeps
per episode is its state: a dict of named arrays, each with a leading episode axis, carried in
`CrowdState.crowd`. The simulator selects, merges and checkpoints that state row by row without knowing what
it holds, so a model needs no code for either. Pure numpy.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple, Protocol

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

    def step_velocities(self, state: CrowdState) -> np.ndarray:
        """(B, N, 2) m/s in the slots of `pedestrians`: each one's displacement over the step that brought it to
        the state's frame, over the step's time (0 for one that was not there before): who closed in on whom
        at a contact (`simulator.agent_caused_contact`)."""
        ...

    def max_displacement(self, state: CrowdState) -> np.ndarray:
        """(B, P) metres: the farthest each of the scene's P pedestrians has been from its recorded position so
        far in the episode (what evaluation reports as the crowd's displacement)."""
        ...


CrowdFactory = Callable[[Scene, EnvConfig], CrowdModel]
"""A registered crowd entry: builds the model of one scene (a `CrowdModel` class is one)."""


def _frame_slots(scene: Scene, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (B, N) in `scene.frame_order` of everyone the recording has at each frame, clamped to its end,
    and their mask (B, N); N is the largest head count among the B frames."""
    first = scene.frame_offsets[frame]
    counts = scene.frame_offsets[frame + 1] - first
    width = int(counts.max()) if len(counts) else 0
    slot = np.arange(width)
    mask = slot[None, :] < counts[:, None]
    return np.minimum(first[:, None] + slot[None, :], len(scene.frame_order) - 1), mask


def present_rows(scene: Scene, frame: np.ndarray, exclude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample rows (B, N) of everyone the recording has at each frame and their mask (B, N).

    N is the largest head count among the B frames; `exclude` (B,) removes the replaced pedestrian.
    """
    index, mask = _frame_slots(scene, frame)
    rows = scene.frame_order[index]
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

    def step_velocities(self, state: CrowdState) -> np.ndarray:
        rows, _ = present_rows(self.scene, state.frame, state.pedestrian)
        return self.scene.step_velocities[rows]

    def max_displacement(self, state: CrowdState) -> np.ndarray:
        return np.zeros((len(state.frame), self.scene.num_pedestrians))


class _Present(NamedTuple):
    """Everyone the recording has at B frames but each episode's replaced pedestrian (`present_rows`), with what
    the social force reads of them: in slots (B, N) for what the agent sees, in flat entries (S,) for the motion.

    A pure function of the scene, the frames and the replaced pedestrians (`SocialForceCrowd._present` keeps the
    last one: the observation after a step and the next step ask for the same frames).
    """

    mask: np.ndarray
    """(B, N) presence mask."""
    slot_entry: np.ndarray
    """(B, N) each slot's row in the state's arrays flattened to (B * P, ...) (where nobody is, the clamped row
    of `present_rows`)."""
    slot_pos: np.ndarray
    """(B, N, 2) recorded positions of the slots."""
    slot_vel: np.ndarray
    """(B, N, 2) recorded velocities of the slots."""
    slot: np.ndarray
    """(S,) the flat (B * N) slot of each present pedestrian, in row-major order."""
    episode: np.ndarray
    """(S,) each present pedestrian's episode."""
    entry: np.ndarray
    """(S,) each present pedestrian's row in the state's arrays flattened to (B * P, ...)."""
    recorded_pos: np.ndarray
    """(S, 2) recorded positions."""
    recorded_vel: np.ndarray
    """(S, 2) recorded velocities."""


def _points(vectors: np.ndarray) -> np.ndarray:
    """(...) complex128: a C-contiguous float64 (..., 2) array viewed as one element per 2-vector, the same memory.

    numpy scatters (and gathers) 16-byte elements by a flat index several times faster than rows of two floats.
    """
    return vectors.view(np.complex128)[..., 0]


def _scaled(vectors: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """(K, 2) `vectors` * `factor`[:, None], column by column (numpy broadcasts over rows of two slowly)."""
    scaled = np.empty(vectors.shape)
    np.multiply(vectors[:, 0], factor, out=scaled[:, 0])
    np.multiply(vectors[:, 1], factor, out=scaled[:, 1])
    return scaled


def _excess(force: np.ndarray, baseline: np.ndarray, floor: float = 0.0) -> np.ndarray:
    """(K, 2) `force` with its strength less `baseline`'s, down to `floor` (below 0 the force turns around)."""
    # sqrt(x^2 + y^2), several times faster than np.hypot: forces are far from overflow.
    strength = np.sqrt(force[:, 0] ** 2 + force[:, 1] ** 2)
    excess = np.maximum(strength - np.sqrt(baseline[:, 0] ** 2 + baseline[:, 1] ** 2), floor)
    return _scaled(force, excess / np.maximum(strength, 1e-12))


def _pairs_with(
    off_track: np.ndarray, present: _Present, pos: np.ndarray, cutoff_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(subject, source) flat entries of the ordered pairs of present pedestrians of one episode whose subject is
    off its track and closer to the source than `cutoff_m`, by subject then by the source's slot.

    Args:
        off_track: (M,) flat entries of the pedestrians off their tracks.
        pos: (S, 2) positions of the flat entries.
    """
    num, width = present.mask.shape
    points = _points(pos)
    # The positions in slots (B, N): each subject is compared with its episode's row.
    slot_points = np.zeros(num * width, np.complex128)
    slot_points[present.slot] = points
    episode = present.episode[off_track]
    difference = slot_points.reshape(num, width).take(episode, axis=0) - points.take(off_track)[:, None]
    dx, dy = difference.real, difference.imag
    near = dx**2 + dy**2 <= cutoff_m**2
    near &= present.mask.take(episode, axis=0)
    near[np.arange(len(off_track)), present.slot[off_track] - episode * width] = False  # not with itself
    pair, column = np.nonzero(near)
    index = np.full(num * width, -1)
    index[present.slot] = np.arange(len(present.slot))  # slot -> flat entry
    return off_track[pair], index[episode[pair] * width + column]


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
        # The samples in frame order: one frame's are contiguous, so reading them touches few cache lines.
        self._frame_pos = scene.positions[scene.frame_order]
        self._frame_vel = scene.velocities[scene.frame_order]
        self._frame_pedestrian = scene.sample_pedestrian[scene.frame_order]
        self._frame_step_vel = scene.step_velocities[scene.frame_order]
        self._last_present: tuple[np.ndarray, np.ndarray, _Present] | None = None
        """(frame, replaced pedestrian, who is present) of the last `_present`."""

    def reset(self, pedestrian: np.ndarray, frame: np.ndarray) -> CrowdArrays:
        num, width = len(pedestrian), self.scene.num_pedestrians
        return {
            "offset": np.zeros((num, width, 2)),
            "velocity_offset": np.zeros((num, width, 2)),
            "displacement_max": np.zeros((num, width)),
        }

    def pedestrians(self, state: CrowdState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        present = self._present(state.frame, state.pedestrian)
        pos = present.slot_pos + state.crowd["offset"].reshape(-1, 2).take(present.slot_entry, axis=0)
        vel = present.slot_vel + state.crowd["velocity_offset"].reshape(-1, 2).take(present.slot_entry, axis=0)
        return pos, vel, present.mask

    def step_velocities(self, state: CrowdState) -> np.ndarray:
        # Semi-implicit Euler moves the offset by dt * the new velocity offset: the recorded step plus that.
        present = self._present(state.frame, state.pedestrian)
        index, _ = _frame_slots(self.scene, state.frame)
        offset_vel = state.crowd["velocity_offset"].reshape(-1, 2).take(present.slot_entry, axis=0)
        return self._frame_step_vel.take(index, axis=0) + offset_vel

    def max_displacement(self, state: CrowdState) -> np.ndarray:
        return state.crowd["displacement_max"]

    def _present(self, frame: np.ndarray, exclude: np.ndarray) -> _Present:
        """Who is present at `frame` (B,) but `exclude` (B,), kept for the next call (its arrays read-only)."""
        last = self._last_present
        if last is not None and np.array_equal(last[0], frame) and np.array_equal(last[1], exclude):
            return last[2]
        index, mask = _frame_slots(self.scene, frame)  # as `present_rows`, in frame order
        who = self._frame_pedestrian.take(index)
        mask &= who != exclude[:, None]
        num, width = mask.shape
        slot_entry = np.arange(num)[:, None] * self.scene.num_pedestrians + who
        slot_pos, slot_vel = self._frame_pos.take(index, axis=0), self._frame_vel.take(index, axis=0)
        slot = np.flatnonzero(mask)
        present = _Present(
            mask=mask,
            slot_entry=slot_entry,
            slot_pos=slot_pos,
            slot_vel=slot_vel,
            slot=slot,
            episode=slot // max(width, 1),
            entry=slot_entry.reshape(-1)[slot],
            recorded_pos=slot_pos.reshape(-1, 2).take(slot, axis=0),
            recorded_vel=slot_vel.reshape(-1, 2).take(slot, axis=0),
        )
        for array in present:
            array.flags.writeable = False
        self._last_present = (frame.copy(), exclude.copy(), present)
        return present

    def step(self, state: CrowdState) -> CrowdArrays:
        """The state one frame on: the present pedestrians' rows are copied, moved and written back into copies
        of `state.crowd`'s arrays."""
        cfg = self.cfg
        present = self._present(state.frame, state.pedestrian)
        offset = state.crowd["offset"].reshape(-1, 2).take(present.entry, axis=0)
        velocity_offset = state.crowd["velocity_offset"].reshape(-1, 2).take(present.entry, axis=0)
        recorded_pos, recorded_vel = present.recorded_pos, present.recorded_vel
        pos = recorded_pos + offset

        acceleration = (-offset / cfg.lookahead_s - velocity_offset) / cfg.relaxation_time_s
        near, push = self._agent_push(state, present.episode, pos, recorded_pos, recorded_vel)
        _points(acceleration)[near] += _points(push)
        off_track = offset[:, 0] ** 2 + offset[:, 1] ** 2 > _OFF_TRACK_M**2
        if cfg.pedestrian_strength_m2_s2 > 0 and off_track.any():
            subject, change = self._mutual_change(off_track, present, pos, recorded_vel + velocity_offset)
            for axis in range(2):
                acceleration[:, axis] += np.bincount(subject, change[:, axis], len(offset))

        velocity_offset = velocity_offset + self.dt * acceleration
        offset = offset + self.dt * velocity_offset
        crowd = {name: array.copy() for name, array in state.crowd.items()}
        _points(crowd["offset"]).reshape(-1)[present.entry] = _points(offset)
        _points(crowd["velocity_offset"]).reshape(-1)[present.entry] = _points(velocity_offset)
        displacement = crowd["displacement_max"].reshape(-1)
        displacement[present.entry] = np.maximum(
            displacement.take(present.entry), np.sqrt(offset[:, 0] ** 2 + offset[:, 1] ** 2)
        )
        return crowd

    def _repulsion(
        self, subject: np.ndarray, source: np.ndarray, source_vel: np.ndarray, walking: np.ndarray, strength: float
    ) -> np.ndarray:
        """(K, 2) the anisotropic elliptical repulsion on subjects at `subject` from sources at `source`."""
        cfg = self.cfg
        force = elliptical_repulsion(
            subject - source, source_vel * cfg.step_time_s, strength, cfg.range_m, cfg.cutoff_m
        )
        return _scaled(force, anisotropy(walking, force, cfg.behind_weight))

    def _agent_push(
        self,
        state: CrowdState,
        episode: np.ndarray,
        pos: np.ndarray,
        recorded_pos: np.ndarray,
        recorded_vel: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(near, force): the flat entries within the agent's cutoff and the agent's push on each.

        The agent pushes a pedestrian only by as much as its push exceeds the replaced pedestrian's recorded one
        (while its track lasts): each tolerates the pressure it took in the recording, so an agent that walks
        the replaced pedestrian's path moves nobody, and one that keeps away leaves the recorded crowd as it was.

        Args:
            episode: (S,) each flat entry's episode.
        """
        scene, strength = self.scene, self.cfg.agent_strength_m2_s2
        # Per episode: the agent, and the replaced pedestrian where its recorded track has it.
        agent_vel = (state.pos - state.prev_pos) / self.dt
        track = scene.track_offsets[state.pedestrian] + state.frame - scene.start_frames[state.pedestrian]
        walking_then = track < scene.track_offsets[state.pedestrian + 1]
        track = np.minimum(track, scene.track_offsets[state.pedestrian + 1] - 1)
        # Beyond the cutoff the agent's push is zero, and so is its excess over anything.
        agent = state.pos.take(episode, axis=0)
        near = np.flatnonzero((pos[:, 0] - agent[:, 0]) ** 2 + (pos[:, 1] - agent[:, 1]) ** 2 <= self.cfg.cutoff_m**2)
        episode = episode[near]
        replaced = track[episode]
        # The push now and the replaced pedestrian's recorded one, in one batch.
        push, recorded_push = np.split(
            self._repulsion(
                np.concatenate([pos.take(near, axis=0), recorded_pos.take(near, axis=0)]),
                np.concatenate([agent.take(near, axis=0), scene.positions.take(replaced, axis=0)]),
                np.concatenate([agent_vel.take(episode, axis=0), scene.velocities.take(replaced, axis=0)]),
                np.tile(recorded_vel.take(near, axis=0), (2, 1)),
                strength,
            ),
            2,
        )
        return near, _excess(push, _scaled(recorded_push, walking_then[episode]))

    def _mutual_change(
        self, off_track: np.ndarray, present: _Present, pos: np.ndarray, vel: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(subject, change): the change of the mutual repulsions from the recorded ones, on each subject entry,
        in the pairs within the cutoff where someone is off its track.

        Args:
            off_track: (S,) bool, the flat entries off their tracks.
            pos: (S, 2) and vel: (S, 2) positions and velocities of the flat entries.
        """
        count = len(pos)
        subject, source = _pairs_with(np.flatnonzero(off_track), present, pos, self.cfg.cutoff_m)
        on_track_source = ~off_track[source]
        # Each pair once per direction: the force on the subject, and on an on-track source from it.
        subject, source = (
            np.concatenate([subject, source[on_track_source]]),
            np.concatenate([source, subject[on_track_source]]),
        )
        # The forces now (entries below `count`) and in the recording (entries from `count` on), in one batch.
        points = np.concatenate([pos, present.recorded_pos])
        velocities = np.concatenate([vel, present.recorded_vel])
        subject_both, source_both = np.concatenate([subject, subject + count]), np.concatenate([source, source + count])
        now, then = np.split(
            self._repulsion(
                points.take(subject_both, axis=0),
                points.take(source_both, axis=0),
                velocities.take(source_both, axis=0),
                np.tile(present.recorded_vel.take(subject, axis=0), (2, 1)),
                self.cfg.pedestrian_strength_m2_s2,
            ),
            2,
        )
        # Only the change in strength acts, along its present direction: the pair is pushed back toward its
        # recorded spacing. (The change of direction of a close pair's force would turn a pair that drifted a
        # millimetre around itself further around, an instability of any residual force.)
        return subject, _excess(now, then, floor=-np.inf)
