"""`CrowdNavVectorEnv`: B episodes stepped together by the SAME batched core as `CrowdNavEnv`."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv

from distributed_irl.config import DataConfig, EnvConfig, FeaturesConfig
from distributed_irl.data.scenes import Scene
from distributed_irl.envs.crowd_nav import make_core
from distributed_irl.envs.simulator import CrowdState, Observation, state_arrays, state_from_arrays


def _take(state: CrowdState, index: np.ndarray, source: CrowdState) -> CrowdState:
    """`state` with the episodes at `index` replaced by those of `source` (same length as index)."""
    arrays = state_arrays(state)
    for name, rows in state_arrays(source).items():
        arrays[name] = arrays[name].copy()
        arrays[name][index] = rows
    return state_from_arrays(arrays)


class CrowdNavVectorEnv(VectorEnv):
    """`num_envs` crowd episodes in one numpy batch, with same-step autoreset.

    Episode i draws its pedestrians from its own generator seeded `seed + i`, exactly as the i-th
    `CrowdNavEnv` reset with `seed + i` would, so the vector env matches B single envs step for
    step. When an episode ends, `step` returns the first observation of the next episode and puts
    the last one in `info["final_obs"]` (rows where `info["_final_obs"]` is True), with the ended
    episodes' statistics in `info["final_info"]`.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int,
        scene: str | Scene | None = None,
        env_cfg: EnvConfig | None = None,
        features_cfg: FeaturesConfig | None = None,
        data_cfg: DataConfig | None = None,
        end_on_collision: bool = False,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.core = make_core(scene, env_cfg, features_cfg, data_cfg, end_on_collision)
        self.num_envs = num_envs
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.single_observation_space = gym.spaces.Box(0.0, 1.0, (self.core.num_features,), np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.rngs = [seeding.np_random(None)[0] for _ in range(num_envs)]
        self.state: CrowdState | None = None

    def _draw(self, indices: np.ndarray) -> np.ndarray:
        num = self.core.scene.num_pedestrians
        return np.array([int(self.rngs[i].integers(num)) for i in indices], dtype=np.int64)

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
        self.state, obs = self.core.reset(pedestrians)
        return obs.features, self._info(obs, self.state)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        state, obs = self.core.step(self.state, actions)
        info = self._info(obs, state)
        features = obs.features
        done = obs.terminated | obs.truncated
        if np.any(done):
            ended = np.flatnonzero(done)
            info["final_obs"] = features.copy()
            info["_final_obs"] = done
            info["final_info"] = {k: v.copy() for k, v in info.items() if k not in ("final_obs", "_final_obs")}
            fresh_state, fresh_obs = self.core.reset(self._draw(ended))
            state = _take(state, ended, fresh_state)
            features = features.copy()
            features[ended] = fresh_obs.features
        self.state = state
        return features, obs.reward, obs.terminated, obs.truncated, info

    def ground_truth_action(self) -> np.ndarray:
        """(B, 2) actions that follow each replaced pedestrian's true path."""
        if self.state is None:
            raise RuntimeError("call reset() before ground_truth_action()")
        return self.core.ground_truth_action(self.state).astype(np.float32)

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
