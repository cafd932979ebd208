"""`Evaluator`: replaces pedestrians of the test scenes by a policy (or by the ground truth) and measures.

A plain class: `runtime/evaluation.py` runs copies of it as Ray actors and writes the tables.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from distributed_irl.config import BaselinesConfig, DataConfig, EnvConfig, FeaturesConfig, SACConfig
from distributed_irl.data.scenes import load_scene, write_parquet_atomic
from distributed_irl.envs.controllers import BASELINES, baseline_actor
from distributed_irl.envs.rollouts import run_episodes
from distributed_irl.envs.simulator import CrowdCore
from distributed_irl.eval.metrics import rollout_metrics
from distributed_irl.nets.mlp import load_numpy_state_dict
from distributed_irl.nets.policy import TanhGaussianPolicy, episode_actor

GROUND_TRUTH = "ground_truth"
"""The method name of the human reference rows (the replaced pedestrian's own path)."""
REFERENCES = (*BASELINES, GROUND_TRUTH)
"""What every run is evaluated beside: the baselines that learn nothing and the ground truth."""


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """What an evaluator needs to rebuild a trained policy: its architecture and numpy weights."""

    sac: SACConfig
    arrays: dict[str, np.ndarray]


class Evaluator:
    """Crowd cores of the test scenes under one env and feature config; evaluates chunks of pedestrians."""

    def __init__(
        self,
        env_cfg: EnvConfig,
        features_cfg: FeaturesConfig,
        data_cfg: DataConfig,
        scenes: list[str],
        torch_threads: int = 1,
        baselines: BaselinesConfig | None = None,
    ) -> None:
        torch.set_num_threads(torch_threads)
        self.features_cfg = features_cfg
        self.baselines = baselines or BaselinesConfig()
        self.cores = {
            name: CrowdCore(load_scene(name, data_cfg), dataclasses.replace(env_cfg, scene=name), features_cfg)
            for name in scenes
        }

    def num_pedestrians(self) -> dict[str, int]:
        return {name: core.scene.num_pedestrians for name, core in self.cores.items()}

    def evaluate(self, scene: str, pedestrians: np.ndarray, policy: PolicySpec | str) -> dict[str, np.ndarray]:
        """Metric columns (see `episode_metrics`) of one episode per pedestrian, run to its end.

        `policy` a reference's name: the ground truth through the env's tracker, or a baseline
        (`envs.controllers`); a `PolicySpec`: the trained policy, acting deterministically (its mean action).
        """
        core = self.cores[scene]
        pedestrians = np.asarray(pedestrians, dtype=np.int64)
        if isinstance(policy, str) and policy != GROUND_TRUTH:
            return rollout_metrics(core, run_episodes(core, pedestrians, baseline_actor(core, policy, self.baselines)))
        net = None
        if isinstance(policy, PolicySpec):
            net = TanhGaussianPolicy.from_config(core.layout, policy.sac)
            load_numpy_state_dict(net, policy.arrays)
            net.eval()
        act = episode_actor(core, net)
        rollouts = run_episodes(core, pedestrians, act)
        return rollout_metrics(core, rollouts)


def metrics_table(columns: dict[str, np.ndarray], **constants: Any) -> pa.Table:
    """An Arrow table of `episode_metrics` columns, with `constants` (run, method, scene, ...) on every row."""
    num = len(columns["pedestrian"])
    arrays: dict[str, pa.Array] = {key: pa.array([value] * num) for key, value in constants.items()}
    for key, value in columns.items():
        if value.ndim == 2:
            arrays[key] = pa.FixedSizeListArray.from_arrays(pa.array(value.reshape(-1)), value.shape[1])
        else:
            arrays[key] = pa.array(value)
    return pa.table(arrays)


def write_table(tables: list[pa.Table], path: Path) -> None:
    write_parquet_atomic(pa.concat_tables(tables, promote_options="default"), path)  # older tables lack columns


def read_table(path: str | Path) -> pa.Table:
    """An evaluation table; one written before the reactive crowd gets its `crowd` column (replay)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no evaluation table; run `distributed-irl evaluate --run {path.parents[1]}`")
    table = pq.read_table(path)
    if "crowd" not in table.column_names:
        table = table.append_column("crowd", pa.array(["replay"] * table.num_rows))
    return table


def read_evaluation(eval_dir: Path) -> tuple[pa.Table | None, dict[str, Any]]:
    """The episodes table (None before any evaluation) and the summaries by crowd of a run's `eval/` folder."""
    if not (eval_dir / "episodes.parquet").exists():
        return None, {}
    table = read_table(eval_dir / "episodes.parquet")
    path = eval_dir / "summary.json"
    summaries = json.loads(path.read_text()) if path.exists() else {}
    if "scenes" in summaries:  # written before the reactive crowd: one replay summary
        summaries = {"replay": summaries}
    return table, summaries
