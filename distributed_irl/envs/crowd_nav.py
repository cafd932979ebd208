"""`CrowdNavEnv`: the gymnasium env of one episode over the batched crowd core (B = 1)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from distributed_irl.config import DataConfig, EnvConfig, FeaturesConfig
from distributed_irl.data.scenes import Scene, load_scene
from distributed_irl.envs.simulator import CrowdCore, CrowdState, Observation


def make_core(
    scene: str | Scene | None,
    env_cfg: EnvConfig | None,
    features_cfg: FeaturesConfig | None,
    data_cfg: DataConfig | None,
    end_on_collision: bool = False,
) -> CrowdCore:
    """Build the crowd core from a scene (name or loaded) and the configs (defaults when None)."""
    env_cfg = env_cfg or EnvConfig()
    if not isinstance(scene, Scene):
        scene = load_scene(scene or env_cfg.scene, data_cfg or DataConfig())
    return CrowdCore(scene, env_cfg, features_cfg or FeaturesConfig(), end_on_collision)


def observation_space(core: CrowdCore) -> gym.spaces.Box:
    """The observation's space: the risk features in [0, 1], the neighbour block (metres, m/s) unbounded."""
    layout = core.layout
    low = np.zeros(layout.dim, np.float32)
    low[layout.risk_dim :] = -np.inf
    high = np.ones(layout.dim, np.float32)
    high[layout.risk_dim :] = np.inf
    return gym.spaces.Box(low, high, dtype=np.float32)


def episode_info(obs: Observation, state: CrowdState, index: int) -> dict[str, Any]:
    """The info dict of episode `index`: what evaluation needs, without recomputation."""
    present = np.isfinite(obs.distances[index])
    return {
        "pedestrian": int(state.pedestrian[index]),
        "step": int(state.step[index]),
        "frame": int(state.frame[index]),
        "agent_pos": state.pos[index].copy(),
        "ground_truth_pos": obs.ground_truth_pos[index].copy(),
        "goal": state.goal[index].copy(),
        "goal_distance": float(obs.goal_distance[index]),
        "distances": obs.distances[index][present].copy(),
        "nearest_distance": float(obs.nearest_distance[index]),
        "num_intimate": int(obs.num_intimate[index]),
        "num_personal": int(obs.num_personal[index]),
        "collision": bool(obs.collision[index]),
        "num_collisions": int(state.num_collisions[index]),
    }


class CrowdNavEnv(gym.Env[np.ndarray, np.ndarray]):
    """Navigate a replayed UCY crowd in place of one of its pedestrians.

    ## Description
    The scene's pedestrians (discs of 0.2 m diameter) are replayed from the data at 25 fps. At
    reset one pedestrian is removed for the episode and the agent takes its place: its first
    position and frame, heading along its initial direction of motion, with its last position as
    the goal. The other pedestrians appear and disappear as in the data and move as the crowd model
    `env_cfg.crowd` names (`envs.crowds`): in "replay" they do not react, in "social_force" they step
    aside for the agent.

    ## Action Space
    `Box(-1, 1, (2,), float32)`:

    | index | action | mapping |
    |---|---|---|
    | 0 | target forward speed | -1 -> 0 m/s, 1 -> `max_speed_mps` (1.5) |
    | 1 | heading rate | -1 -> -`max_heading_rate_rad_s`, 1 -> + (3 pi / 2 rad/s) |

    ## Observation Space
    `Box(0, 1, (80,), float32)`: the binary risk features of `distributed_irl.features.risk`
    (heading error 4, goal direction 9, heading change 5, risk 16 x 3, intimate 8, speed 6). With
    `env.observation: neighbours` the block of `distributed_irl.features.neighbours` follows them
    (5 + 6 k columns, unbounded): what the policy then reads, the reward reading the risk features.

    ## Rewards
    The paper's hand-crafted reward (Eq. 1-3): 0.1 x progress toward the goal, +1 within the goal
    radius, -1 in collision, -0.01 d_min within two diameters (literal form, see `RewardConfig`).
    Learned rewards are applied by the learners, not here.

    ## Starting State
    `reset(seed=..., options={"pedestrian": i})` replaces pedestrian i; without it the pedestrian
    is drawn uniformly from `self.np_random`.

    ## Episode End
    Terminated within `goal_radius_m` (0.1 m) of the goal. Truncated after `max_steps` (1000 steps,
    40 s) or when the scene's data ends. A collision (centre distance < 0.2 m) does not end the
    episode; it is counted in `info["num_collisions"]` and makes the episode unsuccessful.

    ## Arguments
    `scene` (name or `Scene`), `env_cfg`, `features_cfg`, `data_cfg`, `render_mode`
    (`"rgb_array"`). Registered as `distributed_irl/CrowdNav-v0`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        scene: str | Scene | None = None,
        env_cfg: EnvConfig | None = None,
        features_cfg: FeaturesConfig | None = None,
        data_cfg: DataConfig | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.core = make_core(scene, env_cfg, features_cfg, data_cfg)
        self.render_mode = render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = observation_space(self.core)
        self.state: CrowdState | None = None
        self._renderer: Any = None

    @property
    def num_pedestrians(self) -> int:
        return self.core.scene.num_pedestrians

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        if "pedestrian" in options:
            pedestrian = int(options["pedestrian"])
            if not 0 <= pedestrian < self.num_pedestrians:
                raise ValueError(f"options['pedestrian'] = {pedestrian} is not in [0, {self.num_pedestrians})")
        else:
            pedestrian = int(self.np_random.integers(self.num_pedestrians))
        self.state, obs = self.core.reset(np.array([pedestrian]))
        if self._renderer is not None:
            self._renderer.reset_trail()  # a new episode draws a new trail
        return obs.features[0], episode_info(obs, self.state, 0)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        self.state, obs = self.core.step(self.state, np.asarray(action, dtype=np.float64)[None])
        info = episode_info(obs, self.state, 0)
        return obs.features[0], float(obs.reward[0]), bool(obs.terminated[0]), bool(obs.truncated[0]), info

    def ground_truth_action(self) -> np.ndarray:
        """(2,) the action that follows the replaced pedestrian's true path from the current state."""
        if self.state is None:
            raise RuntimeError("call reset() before ground_truth_action()")
        return self.core.ground_truth_action(self.state)[0].astype(np.float32)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self.state is None:
            return None
        from distributed_irl.envs.render import SceneRenderer

        if self._renderer is None:
            self._renderer = SceneRenderer(self.core.scene)
        return self._renderer.draw(self.core, self.state)
