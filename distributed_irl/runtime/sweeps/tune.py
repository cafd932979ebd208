"""`run_sweep`: a hyperparameter search on Ray Tune over the same training function as `train`.

Each trial trains with `train_serial` (one process, `trial.cpus` reserved) or `train_ray` (its own
actors, their CPUs reserved in the trial's placement group) and reports every metrics line to
Tune, so ASHA can stop weak trials early. Trials write ordinary run directories under
`<sweep>/runs/trial-<id>/`; a restarted trial continues its run directory from its checkpoint.

`<storage>/<name>/` holds: tune/ (Tune's experiment state, what --resume restores), runs/,
results.csv and results.parquet (one row per trial), best_config.yaml (the best trial's resolved
config, ready for `distributed-irl train --config`), and metric_vs_params.png.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import ray
from ray import tune
from ray.tune.schedulers import ASHAScheduler, FIFOScheduler
from ray.tune.search.basic_variant import BasicVariantGenerator

from distributed_irl.config import ExperimentConfig, save_config
from distributed_irl.data.scenes import write_parquet_atomic
from distributed_irl.eval.evaluate import Evaluator, PolicySpec
from distributed_irl.eval.metrics import seed_means
from distributed_irl.registry import install_plugins, plugins
from distributed_irl.runs import latest_checkpoint, load_run_config, write_text_atomic
from distributed_irl.runtime.driver import train_ray
from distributed_irl.runtime.placement import actor_bundles, connect, learner_gpus
from distributed_irl.runtime.serial import train_serial
from distributed_irl.runtime.sweeps.config import VALIDATION_METRICS, SweepConfig
from distributed_irl.types import Weights

TUNE_DIR = "tune"
_DRIVER_CPUS = 0.5
"""CPUs an actors trial reserves for its own driver loop, besides its actors."""


def sweep_dir(sweep: SweepConfig) -> Path:
    return Path(sweep.storage).resolve() / sweep.name


def param_space(sweep: SweepConfig) -> dict[str, Any]:
    """The search space as Tune sampling objects, keyed by config key."""
    space: dict[str, Any] = {}
    for dim in sweep.space:
        if dim.kind == "grid":
            space[dim.key] = tune.grid_search(list(dim.values))
        elif dim.kind == "choice":
            space[dim.key] = tune.choice(list(dim.values))
        elif dim.kind == "uniform":
            space[dim.key] = tune.uniform(*dim.values)
        else:
            space[dim.key] = tune.loguniform(*dim.values)
    return space


def trial_resources(sweep: SweepConfig) -> Any:
    """What one trial reserves: its CPUs (serial; with its learners' GPU share, up to one GPU, which both use) or
    a placement group with a bundle per actor."""
    if sweep.trial_mode == "serial":
        gpus = min(1.0, sum(learner_gpus(sweep.base_cfg).values()))
        return {"cpu": sweep.trial_cpus, **({"gpu": gpus} if gpus else {})}
    return tune.PlacementGroupFactory([{"CPU": _DRIVER_CPUS}, *actor_bundles(sweep.base_cfg)])


class _Validator:
    """The policy of the moment on a fixed set of pedestrians of the validation scene."""

    def __init__(self, cfg: ExperimentConfig, scene: str, num_pedestrians: int) -> None:
        self.cfg = cfg
        self.scene = scene
        self.evaluator = Evaluator(cfg.env, cfg.features, cfg.data, [scene], cfg.train.torch_threads)
        total = self.evaluator.num_pedestrians()[scene]
        rng = np.random.default_rng(0)  # the same pedestrians for every trial
        self.pedestrians = np.sort(rng.choice(total, size=min(num_pedestrians, total), replace=False))

    def __call__(self, weights: Weights) -> dict[str, float]:
        columns = self.evaluator.evaluate(self.scene, self.pedestrians, PolicySpec(self.cfg.sac, weights.arrays))
        means = seed_means(columns, VALIDATION_METRICS)
        return {f"validation_{key}": value for key, value in means.items()}


def _numbers(line: dict[str, Any]) -> dict[str, float]:
    return {
        key: float(value)
        for key, value in line.items()
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    }


def run_trial(params: dict[str, Any], sweep: SweepConfig, runs_dir: str, entries: dict[str, Any]) -> None:
    """One trial: the training function of `train`, reporting every metrics line to Tune. `entries` are the
    base config's registered entries that are not built-ins (`registry.plugins`), registered here first."""
    install_plugins(entries)
    name = f"trial-{tune.get_context().get_trial_id()}"
    run_dir = Path(runs_dir) / name
    if (run_dir / "config.yaml").exists() and latest_checkpoint(run_dir) is None:
        shutil.rmtree(run_dir)  # stopped before its first checkpoint: the restarted trial starts afresh
    resume = run_dir if (run_dir / "config.yaml").exists() else None  # a restarted trial continues
    cfg = load_run_config(run_dir) if resume is not None else sweep.trial_config(params, runs_dir, name)
    validator = (
        _Validator(cfg, sweep.validation_scene, sweep.validation_pedestrians) if sweep.validation_scene else None
    )

    def report(line: dict[str, Any], weights: Weights) -> None:
        metrics = _numbers(line)
        if validator is not None:
            metrics.update(validator(weights))
        if sweep.metric in metrics:  # not before the metric exists (the IRL metrics start after warm-up)
            tune.report(metrics)

    if sweep.trial_mode == "serial":
        train_serial(cfg, resume=resume, progress=False, on_log=report)
    else:
        train_ray(cfg, mode="cluster", resume=resume, progress=False, on_log=report)


def _tuner(sweep: SweepConfig, resume: bool, verbose: int) -> tune.Tuner:
    root = sweep_dir(sweep)
    base = sweep.base_cfg
    entries = plugins(base.train.algo, base.env.crowd)
    trainable = tune.with_resources(
        tune.with_parameters(run_trial, sweep=sweep, runs_dir=str(root / "runs"), entries=entries),
        trial_resources(sweep),
    )
    if resume:
        if not tune.Tuner.can_restore(str(root / TUNE_DIR)):
            raise FileNotFoundError(f"{root}: no sweep to resume (no Tune state in {TUNE_DIR}/)")
        return tune.Tuner.restore(str(root / TUNE_DIR), trainable, resume_unfinished=True, resume_errored=True)
    if (root / TUNE_DIR).exists():
        raise FileExistsError(f"{root}: already holds a sweep; continue it with --resume or pick another name")
    if sweep.scheduler == "asha":
        scheduler: Any = ASHAScheduler(
            time_attr="training_iteration",
            max_t=sweep.num_reports,
            grace_period=sweep.grace_period,
            reduction_factor=sweep.reduction_factor,
        )
    else:
        scheduler = FIFOScheduler()
    return tune.Tuner(
        trainable,
        param_space=param_space(sweep),
        tune_config=tune.TuneConfig(
            metric=sweep.metric,
            mode=sweep.mode,
            num_samples=sweep.num_samples,
            max_concurrent_trials=sweep.max_concurrent,
            scheduler=scheduler,
            search_alg=BasicVariantGenerator(random_state=sweep.seed, max_concurrent=sweep.max_concurrent),
        ),
        run_config=tune.RunConfig(
            name=TUNE_DIR,
            storage_path=str(root),
            verbose=verbose,
            failure_config=tune.FailureConfig(max_failures=1),
        ),
    )


def run_sweep(sweep: SweepConfig, mode: str = "local", resume: bool = False, progress: bool = True) -> dict[str, Any]:
    """Run (or, with `resume`, continue) the sweep; returns its summary (best trial, table paths).

    `progress` shows Tune's trial table as the sweep goes.
    """
    root = sweep_dir(sweep)
    root.mkdir(parents=True, exist_ok=True)
    started = connect(sweep.base_cfg, mode)
    try:
        results = _tuner(sweep, resume, verbose=1 if progress else 0).fit()
    finally:
        if started:
            ray.shutdown()
    # Trials neither terminated nor errored were cut off by an interruption (Ctrl-C): --resume continues them.
    interrupted = results.num_terminated + results.num_errors < len(results)
    rows = []
    for index in range(len(results)):
        result = results[index]
        metrics = result.metrics or {}
        # A trial that failed before its first report has no trial_id metric; its Tune folder names it.
        trial_id = str(metrics.get("trial_id") or Path(result.path or "unknown").name)
        reports = int(metrics.get("training_iteration", 0))
        run_dir = root / "runs" / f"trial-{trial_id}"
        budget = load_run_config(run_dir).train.iterations if (run_dir / "config.yaml").exists() else 0
        row: dict[str, Any] = {
            "trial_id": trial_id,
            "run_dir": str(run_dir),
            **{f"param.{key}": (result.config or {}).get(key) for key in (d.key for d in sweep.space)},
            "reports": reports,
            "stopped_early": result.error is None and not interrupted and metrics.get("iteration", 0) < budget,
            "error": None if result.error is None else str(result.error).splitlines()[0][:200],
            **{
                key: value
                for key, value in _numbers(metrics).items()
                if not key.startswith(("time_", "timestamp", "pid", "training_iteration"))
            },
        }
        rows.append(row)
    if not rows:
        raise RuntimeError(f"{root}: the sweep produced no trials")
    rows.sort(key=lambda r: r["trial_id"])
    table = pa.Table.from_pylist(rows)
    write_parquet_atomic(table, root / "results.parquet")
    write_text_atomic(root / "results.csv", table.to_pandas().to_csv(index=False))

    scored = [r for r in rows if r["error"] is None and r.get(sweep.metric) is not None]
    summary: dict[str, Any] = {
        "sweep_dir": str(root),
        "metric": sweep.metric,
        "mode": sweep.mode,
        "num_trials": len(rows),
        "stopped_early": sum(r["stopped_early"] for r in rows),
        "errors": sum(r["error"] is not None for r in rows),
        "interrupted": interrupted,
        "results": [str(root / "results.csv"), str(root / "results.parquet")],
        "best": None,
    }
    if scored:
        # The best among the trials that ran to the end (an early-stopped trial's last value is not its final one).
        complete = [r for r in scored if not r["stopped_early"]] or scored
        best = (min if sweep.mode == "min" else max)(complete, key=lambda r: r[sweep.metric])
        cfg = load_run_config(best["run_dir"])
        # A fresh run of the best config: auto-named, under the default runs/.
        fresh = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, name=None, runs_dir="runs"))
        save_config(fresh, root / "best_config.yaml")
        summary["best"] = {
            "trial_id": best["trial_id"],
            sweep.metric: best[sweep.metric],
            "params": {d.key: best[f"param.{d.key}"] for d in sweep.space},
            "config": str(root / "best_config.yaml"),
            "run_dir": best["run_dir"],
        }
        plot_metric_vs_params(sweep, scored, best, root / "metric_vs_params.png")
        summary["plot"] = str(root / "metric_vs_params.png")
    write_text_atomic(root / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def plot_metric_vs_params(sweep: SweepConfig, rows: list[dict[str, Any]], best: dict[str, Any], path: Path) -> None:
    from distributed_irl.plotting import plt, save_figure

    dims = list(sweep.space)
    fig, axes = plt.subplots(1, len(dims), figsize=(4.5 * len(dims), 3.8), squeeze=False)
    for ax, dim in zip(axes[0], dims, strict=True):
        values = [r[f"param.{dim.key}"] for r in rows]
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        labels = sorted({str(v) for v in values}) if not numeric else []
        xs = values if numeric else [labels.index(str(v)) for v in values]
        ys = [r[sweep.metric] for r in rows]
        early = [r["stopped_early"] for r in rows]
        ax.scatter(
            [x for x, e in zip(xs, early, strict=True) if not e],
            [y for y, e in zip(ys, early, strict=True) if not e],
            label="ran to the end",
        )
        if any(early):
            ax.scatter(
                [x for x, e in zip(xs, early, strict=True) if e],
                [y for y, e in zip(ys, early, strict=True) if e],
                marker="x",
                color="grey",
                label="stopped early (last value)",
            )
        bx = best[f"param.{dim.key}"] if numeric else labels.index(str(best[f"param.{dim.key}"]))
        ax.scatter([bx], [best[sweep.metric]], s=160, facecolors="none", edgecolors="red", label="best")
        if dim.kind == "loguniform":
            ax.set_xscale("log")
        if not numeric:
            ax.set_xticks(range(len(labels)), labels)
        ax.set_xlabel(dim.key)
        ax.set_ylabel(f"{sweep.metric} ({sweep.mode}imise)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"Sweep {sweep.name}: {sweep.metric} against each swept parameter", fontsize=10)
    save_figure(fig, path)
