"""`baselines tune`: the social-force robot's two constants chosen on a training scene, from a grid.

Every pedestrian of the scene is replaced by the robot for each (strength, range) of the grid, among the replayed
crowd; a cell's score is its success, and ties go to fewer intimate intrusions. In-process: a grid of twelve on
students001 is a minute or two on one core.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from distributed_irl.config import ExperimentConfig
from distributed_irl.envs.controllers import SOCIAL_FORCE_ROBOT
from distributed_irl.eval.evaluate import Evaluator
from distributed_irl.eval.metrics import seed_means


def tune_social_force_robot(
    cfg: ExperimentConfig,
    scene: str,
    strengths: Sequence[float],
    ranges: Sequence[float],
    on_cell: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Each grid cell's success, collision steps the robot caused and intimate intrusions on every pedestrian of
    `scene`, and the best cell (`on_cell` gets each row as it is measured)."""
    rows = []
    for strength in strengths:
        for range_m in ranges:
            robot = dataclasses.replace(cfg.baselines.social_force_robot, strength_mps=strength, range_m=range_m)
            baselines = dataclasses.replace(cfg.baselines, social_force_robot=robot)
            evaluator = Evaluator(cfg.env, cfg.features, cfg.data, [scene], cfg.train.torch_threads, baselines)
            pedestrians = np.arange(evaluator.num_pedestrians()[scene])
            means = seed_means(evaluator.evaluate(scene, pedestrians, SOCIAL_FORCE_ROBOT))
            row = {
                "strength_mps": strength,
                "range_m": range_m,
                "success": round(float(means["success"]), 4),
                "collisions_by_agent": round(float(means["collisions_by_agent"]), 4),
                "intimate_intrusions": round(float(means["intimate_intrusions"]), 2),
            }
            rows.append(row)
            if on_cell is not None:
                on_cell(row)
    best = max(rows, key=lambda r: (r["success"], -r["intimate_intrusions"]))
    return {"scene": scene, "crowd": cfg.env.crowd, "episodes": len(pedestrians), "grid": rows, "best": best}
