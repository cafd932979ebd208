"""The social-force model's pieces (Helbing & Molnar 1995), batched over any leading axes (pure numpy).

The force law of the reactive crowd of `env.crowd: social_force`, which `envs.crowds.SocialForceCrowd` moves.
"""

from __future__ import annotations

import numpy as np

_TINY = 1e-9


def _norm(vectors: np.ndarray) -> np.ndarray:
    # sqrt(x^2 + y^2), several times faster than np.hypot: metres and metres per second are far from overflow.
    x, y = vectors[..., 0], vectors[..., 1]
    return np.sqrt(x * x + y * y)


def elliptical_repulsion(
    offset: np.ndarray, source_step: np.ndarray, strength: float, range_m: float, cutoff_m: float
) -> np.ndarray:
    """(..., 2) the force -grad V on a subject at `offset` from a source that moves `source_step`.

    V = strength * exp(-b / range_m), where b is the semi-minor axis of the ellipse through the subject
    whose foci are the source and the source one step ahead: 2b = sqrt((|r| + |r - s|)^2 - |s|^2). A
    moving source is thus avoided more ahead of it than behind. Zero beyond `cutoff_m`.

    Args:
        offset: (..., 2) subject minus source position, metres.
        source_step: (..., 2) the source's velocity times the potential's step time, metres.
    """
    # Component by component: numpy broadcasts over rows of two slowly. Norms as in `_norm`.
    x, y = offset[..., 0], offset[..., 1]
    step_x, step_y = source_step[..., 0], source_step[..., 1]
    distance = np.sqrt(x * x + y * y)
    ahead_x, ahead_y = x - step_x, y - step_y
    ahead_distance = np.sqrt(ahead_x * ahead_x + ahead_y * ahead_y)
    total = distance + ahead_distance
    b = 0.5 * np.sqrt(np.maximum(total**2 - (step_x**2 + step_y**2), _TINY))
    # grad b = total (r / |r| + (r - s) / |r - s|) / (4 b), the force along it.
    magnitude = (strength / range_m) * np.exp(-b / range_m) * total / (4.0 * b)
    magnitude = np.where(distance <= cutoff_m, magnitude, 0.0)
    distance = np.maximum(distance, _TINY)
    ahead_distance = np.maximum(ahead_distance, _TINY)
    force = np.empty(offset.shape)
    force[..., 0] = magnitude * (x / distance + ahead_x / ahead_distance)
    force[..., 1] = magnitude * (y / distance + ahead_y / ahead_distance)
    return force


def anisotropy(walking: np.ndarray, force: np.ndarray, least: float) -> np.ndarray:
    """(...,) the weight of a force by where its source lies: least + (1 - least) (1 + cos psi) / 2.

    psi is the angle between the walking direction and the direction to the source (against the force):
    1 straight ahead, `least` straight behind, continuous in between (Helbing & Johansson 2009). A
    subject that stands still weighs every direction alike, at the mean.
    """
    facing = -(walking[..., 0] * force[..., 0] + walking[..., 1] * force[..., 1])
    cos_psi = facing / np.maximum(_norm(walking) * _norm(force), _TINY)
    return least + (1.0 - least) * 0.5 * (1.0 + cos_psi)
