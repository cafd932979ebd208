"""distributed_irl: ReplayIRL social navigation learned from UCY pedestrian data."""

__version__ = "0.1.0"

import gymnasium as _gymnasium

# Registered with a string entry point: importing the package stays cheap.
if "distributed_irl/CrowdNav-v0" not in _gymnasium.registry:
    _gymnasium.register(id="distributed_irl/CrowdNav-v0", entry_point="distributed_irl.envs.crowd_nav:CrowdNavEnv")
