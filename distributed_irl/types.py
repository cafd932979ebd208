"""Data passed between components: named tuples of arrays with a leading batch axis."""

from __future__ import annotations

from typing import Any, NamedTuple


class TransitionBatch(NamedTuple):
    """B transitions (s, a, r, s'). Fields are numpy arrays or, inside a learner, torch tensors.

    `terminated` and `truncated` stay apart all the way to the TD target: only `terminated`
    stops bootstrapping.
    """

    obs: Any
    """(B, F) float32 observation s_t."""
    action: Any
    """(B, A) float32 action a_t in [-1, 1]."""
    reward: Any
    """(B,) float32 reward r_t (the env's, or relabelled by a learned reward)."""
    next_obs: Any
    """(B, F) float32 observation s_{t+1}."""
    terminated: Any
    """(B,) bool: s_{t+1} is terminal (goal reached, or a collision with env.end_on_collision)."""
    truncated: Any
    """(B,) bool: the episode was cut after s_{t+1} (time or data ran out)."""
    step: Any
    """(B,) int64 index t of the transition within its episode."""
    episode_id: Any
    """(B,) int64 id of the episode the transition belongs to."""
    policy_version: Any
    """(B,) int64 version of the policy weights that chose the action."""
    behaviour_log_prob: Any
    """(B,) float32 log pi_b(a_t|s_t) under the policy that chose the action, recorded when it acted
    (the uniform density -A log 2 for warm-up actions)."""
    collided: Any
    """(B,) bool: s_{t+1} is terminal because of a collision (env.end_on_collision; `terminated` is set too)."""


class EpisodeBatch(NamedTuple):
    """E whole episodes flattened step after step (numpy arrays or torch tensors).

    Step k of the flat arrays belongs to episode `episode[k]` (0..E-1) at time `step[k]`.
    """

    obs: Any
    """(M, F) float32 states s_t at which an action was taken."""
    action: Any
    """(M, A) float32 actions a_t (zeros for experts, whose actions are not observed)."""
    step: Any
    """(M,) int64 time index t within the episode, from 0."""
    episode: Any
    """(M,) int64 which of the E episodes the step belongs to."""
    num_episodes: int
    """E."""
    behaviour_log_prob: Any
    """(M,) float32 log-density of each action under the policy that chose it (0 where none was
    recorded: experts and deterministic roll-outs)."""
    terminated: Any
    """(E,) bool: the episode ended at its goal or at a collision (its last state is followed by an absorbing state)."""
    collided: Any
    """(E,) bool: the episode ended at a collision (env.end_on_collision): the collision's absorbing state follows."""


class Weights(NamedTuple):
    """Network parameters as numpy arrays, tagged with the version (updates so far) that made them."""

    version: int
    arrays: dict[str, Any]


class EpisodeStats(NamedTuple):
    """How one finished training episode went."""

    success: bool
    """Goal reached without a collision."""
    goal_reached: bool
    num_collisions: int
    episode_return: float
    """Sum of the env's (hand-crafted) rewards."""
    length: int


class Chunk(NamedTuple):
    """What a rollout worker hands over after a `collect` call."""

    transitions: TransitionBatch
    episodes: list[EpisodeStats]
    """Episodes that ended inside the chunk."""
