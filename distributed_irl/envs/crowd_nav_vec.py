"""`CrowdNavVectorEnv`: B episodes stepped together by the SAME batched core as `CrowdNavEnv`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields, replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv

from distributed_irl.config import DataConfig, EnvConfig, FeaturesConfig, social_force_slots
from distributed_irl.data.scenes import Scene
from distributed_irl.envs.crowd_nav import make_core, observation_space
from distributed_irl.envs.rollouts import select
from distributed_irl.envs.simulator import CrowdCore, CrowdState, Observation, state_arrays, state_from_arrays


def _take(state: CrowdState, index: np.ndarray, source: CrowdState) -> CrowdState:
    """`state` with the episodes at `index` replaced by those of `source` (same length as index)."""
    arrays = state_arrays(state)
    for name, rows in state_arrays(source).items():
        arrays[name] = arrays[name].copy()
        arrays[name][index] = rows
    return state_from_arrays(arrays)


def _stack_states(results: list[tuple[np.ndarray, CrowdState]]) -> tuple[CrowdState, np.ndarray]:
    """The states of groups of episodes, each with its positions in the batch, as one batch in position order;
    and that order (the permutation of the groups' concatenated rows)."""
    order = np.argsort(np.concatenate([rows for rows, _ in results]), kind="stable")
    arrays = [state_arrays(state) for _, state in results]
    return state_from_arrays({name: np.concatenate([a[name] for a in arrays])[order] for name in arrays[0]}), order


def _stack(results: list[tuple[np.ndarray, CrowdState, Observation]]) -> tuple[CrowdState, Observation]:
    """`_stack_states`, with the groups' observations; `distances`, as wide as the most pedestrians one group's
    frames hold, is padded with inf (nobody) to the widest."""
    state, order = _stack_states([(rows, state) for rows, state, _ in results])
    observations = [obs for _, _, obs in results]
    width = max(obs.distances.shape[1] for obs in observations)
    distances = [
        np.pad(obs.distances, ((0, 0), (0, width - obs.distances.shape[1])), constant_values=np.inf)
        for obs in observations
    ]
    stacked = {
        f.name: np.concatenate([getattr(obs, f.name) for obs in observations])[order]
        for f in fields(Observation)
        if f.name != "distances"
    }
    return state, Observation(**stacked, distances=np.concatenate(distances)[order])


def _crowd_shapes(core: CrowdCore) -> dict[str, tuple[int, ...]]:
    """The shape of one episode's row of each array of the core's crowd model (widths follow the scene)."""
    first = np.array([0])
    return {name: a.shape[1:] for name, a in core.crowd.reset(first, core.scene.start_frames[first]).items()}


class CrowdNavVectorEnv(VectorEnv):
    """`num_envs` crowd episodes in one numpy batch, with same-step autoreset.

    Episode i draws its pedestrians from its own generator seeded `seed + i`, exactly as the i-th
    `CrowdNavEnv` reset with `seed + i` would, so the vector env matches B single envs step for
    step. When an episode ends, `step` returns the first observation of the next episode and puts
    the last one in `info["final_obs"]` (rows where `info["_final_obs"]` is True), with the ended
    episodes' statistics in `info["final_info"]`.

    `scene` may be a list (a training's `env.scenes`): slot i then runs its episodes in scene i mod the list's
    length, for good.

    With `social_force_share` > 0 (a training's `env.social_force_share`), the last
    `social_force_slots(share, num_envs)` slots run every episode among the social-force crowd (`social_core`
    in the first scene) and the others among `env_cfg.crowd` (`core` in the first scene); with env_cfg.crowd
    "social_force" they all do already. A slot keeps its scene and crowd for good, so the shares are exact in env
    steps and follow from the slot's index alone. The slots of each scene and crowd are stepped as a batch by
    their own core. Every slot's state carries the arrays of every crowd model in use (those of other models as
    in a fresh episode, never read; a model's `step` that leaves out the others' arrays has them passed on),
    each as wide as the widest scene's (zeros beyond a slot's own scene, trimmed off before its core reads
    them), so the slots form one `CrowdState`, which `restore` rebuilds.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int,
        scene: str | Scene | Sequence[str | Scene] | None = None,
        env_cfg: EnvConfig | None = None,
        features_cfg: FeaturesConfig | None = None,
        data_cfg: DataConfig | None = None,
        end_on_collision: bool = False,
        social_force_share: float = 0.0,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        scenes = [scene] if scene is None or isinstance(scene, (str, Scene)) else list(scene)
        if not scenes:
            raise ValueError("a vector env needs at least one scene")
        self.core = make_core(scenes[0], env_cfg, features_cfg, data_cfg, end_on_collision)
        """The core of `env_cfg.crowd` in the first scene."""
        env_cfg, features_cfg = self.core.env_cfg, self.core.features_cfg
        self.num_envs = num_envs
        num_social = social_force_slots(social_force_share, num_envs)
        if env_cfg.crowd == "social_force":
            num_social = 0  # `core` moves every slot among it
        self.first_social_slot = num_envs - num_social
        """Slots from this one on are moved by the social-force crowd (`num_envs`: none)."""
        social_cfg = replace(env_cfg, crowd="social_force")
        self.scene_cores = [self.core] + [
            make_core(name, env_cfg, features_cfg, data_cfg, end_on_collision) for name in scenes[1:]
        ]
        """The core of `env_cfg.crowd` in each scene, `core` first."""
        self.cores: list[CrowdCore] = []
        """Every core that moves slots: for each scene, the core of `env_cfg.crowd`, then the social force's where
        slots run among it."""
        self.slot_core = np.zeros(num_envs, np.int64)
        """(num_envs,) each slot's core in `cores`."""
        slots = np.arange(num_envs)
        for index, core in enumerate(self.scene_cores):
            mine = slots % len(scenes) == index
            for crowd_core, member in ((core, slots < self.first_social_slot), (None, slots >= self.first_social_slot)):
                if not np.any(mine & member):
                    continue
                if crowd_core is None:
                    crowd_core = CrowdCore(core.scene, social_cfg, features_cfg, end_on_collision)
                self.slot_core[mine & member] = len(self.cores)
                self.cores.append(crowd_core)
        self.social_core: CrowdCore | None = next(
            (c for c in self.cores if c.scene is self.core.scene and c.env_cfg is social_cfg), None
        )
        """The core of the social-force crowd in the first scene, None where `core` moves them all."""
        shapes = [_crowd_shapes(core) for core in self.cores]
        self._core_shapes = shapes
        self._shapes = {
            name: tuple(max(s[name][axis] for s in shapes if name in s) for axis in range(len(shape)))
            for s in shapes
            for name, shape in s.items()
        }
        """Every crowd array's row shape in the batch: the widest scene's."""
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.single_observation_space = observation_space(self.core)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.rngs = [seeding.np_random(None)[0] for _ in range(num_envs)]
        self.state: CrowdState | None = None

    def _draw(self, indices: np.ndarray) -> np.ndarray:
        sizes = [self.cores[self.slot_core[i]].scene.num_pedestrians for i in indices]
        return np.array([int(self.rngs[i].integers(n)) for i, n in zip(indices, sizes, strict=True)], dtype=np.int64)

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every episode. `options={"pedestrians": (B,) ints}` picks who is replaced."""
        if seed is not None:
            seeds = list(seed) if isinstance(seed, (list, tuple)) else [seed + i for i in range(self.num_envs)]
            self.rngs = [seeding.np_random(s)[0] for s in seeds]
        options = options or {}
        if "pedestrians" in options:
            pedestrians = np.asarray(options["pedestrians"], dtype=np.int64)
            if pedestrians.shape != (self.num_envs,):
                raise ValueError(f"options['pedestrians'] needs shape ({self.num_envs},), got {pedestrians.shape}")
        else:
            pedestrians = self._draw(np.arange(self.num_envs))
        self.state, obs = self._reset_slots(np.arange(self.num_envs), pedestrians)
        return obs.features, self._info(obs, self.state)

    def _groups(self, slots: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """(core index, positions in `slots`) of the slots each core moves."""
        owner = self.slot_core[slots]
        return [(int(index), np.flatnonzero(owner == index)) for index in np.unique(owner)]

    def _padded(self, crowd: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Crowd arrays widened with zeros to the batch's shapes (`_shapes`)."""
        out = {}
        for name, array in crowd.items():
            target = self._shapes[name]
            if array.shape[1:] == target:  # one scene, or the widest: no copy
                out[name] = array
                continue
            out[name] = np.pad(array, [(0, 0)] + [(0, t - n) for t, n in zip(target, array.shape[1:], strict=True)])
        return out

    def _trimmed(self, state: CrowdState, index: int) -> CrowdState:
        """`state` with the arrays of core `index`'s crowd model cut to its scene's shapes."""
        shapes = self._core_shapes[index]
        crowd = {
            name: array[tuple([slice(None)] + [slice(0, n) for n in shapes[name]])] if name in shapes else array
            for name, array in state.crowd.items()
        }
        return replace(state, crowd=crowd)

    def _unread(self, index: int, state: CrowdState) -> dict[str, np.ndarray]:
        """The arrays of the other crowd models in use, as in a fresh episode, for the episodes of `state` (core
        `index`'s slots)."""
        arrays: dict[str, np.ndarray] = {}
        scene = self.cores[index].scene
        for other in self.cores:
            if other.scene is scene and other is not self.cores[index]:
                arrays.update(other.crowd.reset(state.pedestrian, state.frame))
        names = set(self._shapes) - set(arrays) - set(state.crowd)
        # Models that run in other scenes only: their arrays sized for this batch, all zeros.
        arrays.update({name: np.zeros((len(state.frame), *self._shapes[name])) for name in names})
        return arrays

    def _reset_slots(self, slots: np.ndarray, pedestrians: np.ndarray) -> tuple[CrowdState, Observation]:
        """Fresh episodes in `slots` (ascending), replacing `pedestrians`, each in its slot's scene and crowd."""
        if len(self.cores) == 1:
            return self.cores[0].reset(pedestrians)
        results = []
        for index, rows in self._groups(slots):
            state, obs = self.cores[index].reset(pedestrians[rows])
            crowd = self._padded({**self._unread(index, state), **state.crowd})
            results.append((rows, replace(state, crowd=crowd), obs))
        return _stack(results)

    def _step_slots(self, state: CrowdState, actions: np.ndarray) -> tuple[CrowdState, Observation]:
        """One step of every slot, each group by its own core."""
        actions = np.asarray(actions)
        if len(self.cores) == 1:  # one core moves every slot: the batch is its own
            return self.cores[0].step(state, actions)
        results = []
        for index, rows in self._groups(np.arange(self.num_envs)):
            before = select(state, rows)
            after, obs = self.cores[index].step(self._trimmed(before, index), actions[rows])
            results.append((rows, replace(after, crowd={**before.crowd, **self._padded(after.crowd)}), obs))
        return _stack(results)

    def restore(self, arrays: dict[str, np.ndarray]) -> CrowdState:
        """The state whose `state_arrays` a checkpoint holds (`CrowdCore.restore` of each slot's core), with the
        crowd arrays this env's slots carry (a checkpoint's arrays it lacks as in a fresh episode)."""
        state = state_from_arrays(arrays)
        results = []
        for index, rows in self._groups(np.arange(self.num_envs)):
            part = self._trimmed(select(state, rows), index)
            restored = self.cores[index].restore(state_arrays(part))
            crowd = self._padded({**self._unread(index, restored), **part.crowd, **restored.crowd})
            results.append((rows, replace(restored, crowd={name: crowd[name] for name in self._shapes})))
        return _stack_states(results)[0]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        state, obs = self._step_slots(self.state, actions)
        info = self._info(obs, state)
        features = obs.features
        done = obs.terminated | obs.truncated
        if np.any(done):
            ended = np.flatnonzero(done)
            info["final_obs"] = features.copy()
            info["_final_obs"] = done
            info["final_info"] = {k: v.copy() for k, v in info.items() if k not in ("final_obs", "_final_obs")}
            fresh_state, fresh_obs = self._reset_slots(ended, self._draw(ended))
            state = _take(state, ended, fresh_state)
            features = features.copy()
            features[ended] = fresh_obs.features
        self.state = state
        return features, obs.reward, obs.terminated, obs.truncated, info

    def ground_truth_action(self) -> np.ndarray:
        """(B, 2) actions that follow each replaced pedestrian's true path."""
        if self.state is None:
            raise RuntimeError("call reset() before ground_truth_action()")
        actions = np.zeros((self.num_envs, 2))
        for index, rows in self._groups(np.arange(self.num_envs)):
            actions[rows] = self.cores[index].ground_truth_action(select(self.state, rows))
        return actions.astype(np.float32)

    @staticmethod
    def _info(obs: Observation, state: CrowdState) -> dict[str, Any]:
        return {
            "pedestrian": state.pedestrian,
            "step": state.step,
            "agent_pos": state.pos,
            "ground_truth_pos": obs.ground_truth_pos,
            "goal_distance": obs.goal_distance,
            "nearest_distance": obs.nearest_distance,
            "num_intimate": obs.num_intimate,
            "num_personal": obs.num_personal,
            "collision": obs.collision,
            "collided": obs.collided,
            "num_collisions": state.num_collisions,
        }
