"""Sweep files: a base training config, a search space written in YAML, the metric and the scheduler.

Pure Python (no ray): `runtime/sweeps/tune.py` turns a validated `SweepConfig` into a Ray Tune run.

    base: ../quickstart.yaml           # training config, relative to this file
    overrides: {train.iterations: 3000}
    space:                             # config keys -> one distribution each
      irl.lr: {loguniform: [1.0e-5, 1.0e-3]}
      irl.sigma_t: {uniform: [0.05, 0.2]}
      train.reward_every: {choice: [1, 3, 5]}
      sac.batch_size: {grid: [256, 512]}
    metric: feature_rmse               # a key of the training metrics line, or validation_<metric>
    mode: min                          # min | max
    num_samples: 4                     # samples of the random dimensions (each grid point that often)
    max_concurrent: 2
    scheduler: {type: asha, grace_period: 2, reduction_factor: 2}   # or {type: fifo}
    trial: {mode: serial, cpus: 1}     # serial: one process per trial; actors: its own Ray actors
    validation: {scene: zara, num_pedestrians: 64}   # optional: validation_* metrics at every log
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from distributed_irl.config import (
    ConfigError,
    ExperimentConfig,
    builtin_config,
    config_path,
    load_config,
    read_utf8,
    yaml_load,
)
from distributed_irl.objectives import make_objective

DISTRIBUTIONS = ("grid", "choice", "uniform", "loguniform")
SCHEDULERS = ("fifo", "asha")
TRIAL_MODES = ("serial", "actors")
TRAINING_METRICS = (
    "feature_rmse",
    "reward_loss",
    "env_steps_per_reward_update",
    "success_rate",
    "goal_reached_rate",
    "collided_rate",
    "episode_return",
    "episode_length",
    "rollout_success_rate",
    "critic_loss",
    "actor_loss",
    "iterations_per_s",
)
"""Keys of the training metrics line a sweep can optimise (feature_rmse, reward_loss and
env_steps_per_reward_update need an IRL algorithm, rollout_success_rate det-MEDIRL)."""
VALIDATION_METRICS = ("success", "intimate_intrusions", "personal_intrusions", "drift_mean_m", "num_collisions")
"""Episode metrics a validation scene adds to every metrics line, as validation_<name> (per-episode means)."""


@dataclass(frozen=True)
class Dimension:
    """One swept config key and its distribution."""

    key: str
    kind: str
    values: tuple[Any, ...]
    """grid/choice: the values; uniform/loguniform: (low, high)."""


@dataclass(frozen=True)
class SweepConfig:
    path: str
    """The sweep file (for messages)."""
    base: str
    """The base training config file, resolved."""
    overrides: tuple[str, ...]
    """`key=value` overrides of the base config, shared by every trial."""
    space: tuple[Dimension, ...]
    metric: str
    mode: str
    name: str
    num_samples: int = 1
    max_concurrent: int = 1
    scheduler: str = "fifo"
    grace_period: int = 1
    """ASHA: logging steps a trial runs before it can be stopped."""
    reduction_factor: int = 2
    trial_mode: str = "serial"
    trial_cpus: float = 1.0
    """CPUs reserved for a serial trial (actors trials reserve what their actors ask for)."""
    validation_scene: str | None = None
    validation_pedestrians: int = 64
    storage: str = "sweeps"
    """Folder under which the sweep directory <storage>/<name> is made (relative to the working directory)."""
    seed: int = 0
    """Seeds the random search; every trial trains with the base config's seed."""
    base_cfg: ExperimentConfig = field(default_factory=ExperimentConfig, compare=False, repr=False)

    def trial_config(self, params: dict[str, Any], runs_dir: str, name: str) -> ExperimentConfig:
        """The training config of one trial: base, shared overrides, the trial's values, its run directory."""
        extra = [f"{key}={_yaml_value(value)}" for key, value in params.items()]
        cfg = load_config(self.base, [*self.overrides, *extra])
        return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, runs_dir=runs_dir, name=name))

    @property
    def num_reports(self) -> int:
        """Logging steps of a full trial: the scheduler's horizon."""
        train = self.base_cfg.train
        return -(-train.iterations // train.log_every)


def _yaml_value(value: Any) -> str:
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def _fail(path: Path, key: str, message: str) -> ConfigError:
    return ConfigError(f"{path}: {key}: {message}")


def _dimension(path: Path, key: str, spec: Any, base: str, overrides: list[str]) -> Dimension:
    where = f"space.{key}"
    if not isinstance(spec, dict) or len(spec) != 1:
        raise _fail(path, where, f"expected one of {{{', '.join(DISTRIBUTIONS)}: ...}}, got {spec!r}")
    ((kind, values),) = spec.items()
    if kind not in DISTRIBUTIONS:
        raise _fail(path, where, f"unknown distribution {kind!r}; expected one of {', '.join(DISTRIBUTIONS)}")
    if not isinstance(values, list):
        raise _fail(path, where, f"{kind} takes a list, got {values!r}")
    if kind in ("grid", "choice"):
        if not values:
            raise _fail(path, where, f"{kind} is empty")
    else:
        if len(values) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            raise _fail(path, where, f"{kind} takes [low, high] numbers, got {values!r}")
        low, high = float(values[0]), float(values[1])
        if low > high:
            raise _fail(path, where, f"low {low:g} > high {high:g}")
        if kind == "loguniform" and low <= 0:
            raise _fail(path, where, f"loguniform needs low > 0, got {low:g}")
        values = [low, high]
    for value in values:  # every value (or both ends) must make a valid training config
        try:
            load_config(base, [*overrides, f"{key}={_yaml_value(value)}"])
        except ConfigError as exc:
            reason = str(exc)
            if reason.startswith("override "):  # "override 'k=v': k: what" -> "what"
                reason = reason.split("': ", 1)[-1]
            raise _fail(path, where, reason.removeprefix(f"{key}: ")) from None
    return Dimension(key, kind, tuple(values))


_KEYS = {
    "base",
    "overrides",
    "space",
    "metric",
    "mode",
    "name",
    "num_samples",
    "max_concurrent",
    "scheduler",
    "trial",
    "validation",
    "storage",
    "seed",
}


def _positive_int(path: Path, raw: dict[str, Any], key: str, default: int, section: str = "") -> int:
    """raw[key] (or the default) as an integer >= 1; `section` prefixes the key in the message."""
    value = raw.get(key, default)
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise _fail(path, f"{section}{key}", f"must be an integer >= 1, got {value!r}")
    return value


def load_sweep_config(path: str | Path) -> SweepConfig:
    """Read and validate a sweep file (or a built-in sweep's name, `config.config_path`); every error names the
    file and the key."""
    path = config_path(path, "configs/sweeps")
    raw = _read_sweep_file(path)
    base, overrides, base_cfg = _base_config(path, raw)
    space = _space(path, raw["space"], str(base), overrides)
    mode = raw["mode"]
    if mode not in ("min", "max"):
        raise _fail(path, "mode", f"must be min or max, got {mode!r}")
    validation, scene = _validation(path, raw, base_cfg)
    metric = _metric(path, raw["metric"], base_cfg, scene)
    scheduler, grace, factor = _scheduler(path, raw)
    trial_mode, cpus = _trial(path, raw)
    seed = raw.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise _fail(path, "seed", f"must be an integer, got {seed!r}")
    return SweepConfig(
        path=str(path),
        base=str(base),
        overrides=tuple(overrides),
        space=space,
        metric=metric,
        mode=mode,
        name=str(raw.get("name") or path.stem),
        num_samples=_positive_int(path, raw, "num_samples", 1),
        max_concurrent=_positive_int(path, raw, "max_concurrent", 1),
        scheduler=scheduler,
        grace_period=grace,
        reduction_factor=factor,
        trial_mode=trial_mode,
        trial_cpus=float(cpus),
        validation_scene=scene,
        validation_pedestrians=_positive_int(path, validation, "num_pedestrians", 64, "validation."),
        storage=str(raw.get("storage", "sweeps")),
        seed=seed,
        base_cfg=base_cfg,
    )


def _read_sweep_file(path: Path) -> dict[str, Any]:
    """The sweep file's mapping, with known keys only and the required ones present."""
    try:
        text = read_utf8(path)
    except OSError as exc:
        raise FileNotFoundError(f"{path}: cannot read sweep file ({exc.strerror})") from None
    raw = yaml_load(text, str(path))
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping of sweep settings")
    unknown = sorted(set(raw) - _KEYS)
    if unknown:
        raise _fail(path, unknown[0], f"unknown key; expected one of {', '.join(sorted(_KEYS))}")
    for key in ("base", "space", "metric", "mode"):
        if key not in raw:
            raise _fail(path, key, "missing")
    return raw


def _base_config(path: Path, raw: dict[str, Any]) -> tuple[Path, list[str], ExperimentConfig]:
    """The base training config file (resolved against the sweep file's folder), the shared overrides as
    `key=value` strings, and the config they make."""
    base = (path.parent / str(raw["base"])).resolve()
    if not base.exists():  # a built-in config by its name (`base: quickstart`) where the folder has no such file
        base = builtin_config(str(raw["base"])) or base
    if not base.exists():
        raise _fail(path, "base", f"no such training config {base}")
    overrides_raw = raw.get("overrides") or {}
    if not isinstance(overrides_raw, dict):
        raise _fail(path, "overrides", "expected a mapping of config keys to values")
    overrides = [f"{key}={_yaml_value(value)}" for key, value in overrides_raw.items()]
    try:
        base_cfg = load_config(base, overrides)
    except ConfigError as exc:
        raise _fail(path, "overrides", str(exc)) from None
    return base, overrides, base_cfg


def _space(path: Path, space_raw: Any, base: str, overrides: list[str]) -> tuple[Dimension, ...]:
    """The search space, one `Dimension` per config key, in file order."""
    if not isinstance(space_raw, dict) or not space_raw:
        raise _fail(path, "space", "expected a non-empty mapping of config keys to distributions")
    return tuple(_dimension(path, str(key), spec, base, overrides) for key, spec in space_raw.items())


def _validation(path: Path, raw: dict[str, Any], base_cfg: ExperimentConfig) -> tuple[dict[str, Any], str | None]:
    """The validation section (empty when absent) and its scene (None: no validation)."""
    validation = raw.get("validation") or {}
    if not isinstance(validation, dict) or set(validation) - {"scene", "num_pedestrians"}:
        raise _fail(path, "validation", "expected {scene: <name>, num_pedestrians: <n>}")
    scene = validation.get("scene")
    if scene is not None and scene not in base_cfg.data.scenes:
        raise _fail(path, "validation.scene", f"unknown scene {scene!r}; configured: {', '.join(base_cfg.data.scenes)}")
    return validation, scene


def _metric(path: Path, metric: Any, base_cfg: ExperimentConfig, scene: str | None) -> str:
    """The metric to optimise: one the base config's algorithm logs, or a validation one with a scene."""
    if not isinstance(metric, str) or not metric:
        raise _fail(path, "metric", f"expected a metric name, got {metric!r}")
    irl_only = ("feature_rmse", "reward_loss", "env_steps_per_reward_update", "rollout_success_rate")
    if not metric.startswith("validation_") and metric not in TRAINING_METRICS:
        raise _fail(
            path,
            "metric",
            f"unknown metric {metric!r}; expected one of {', '.join(TRAINING_METRICS)} "
            f"or validation_<{'|'.join(VALIDATION_METRICS)}>",
        )
    if metric in irl_only and not make_objective(base_cfg).learns_reward:
        raise _fail(path, "metric", f"{metric} is not logged by train.algo {base_cfg.train.algo}: it learns no reward")
    if metric.startswith("validation_"):
        if scene is None:
            raise _fail(path, "metric", f"{metric} needs a validation scene (validation.scene)")
        if metric.removeprefix("validation_") not in VALIDATION_METRICS:
            raise _fail(
                path, "metric", f"unknown validation metric; expected validation_<{'|'.join(VALIDATION_METRICS)}>"
            )
    return metric


def _scheduler(path: Path, raw: dict[str, Any]) -> tuple[str, int, int]:
    """The scheduler section (a mapping or just its type): type, grace period and reduction factor."""
    scheduler_raw = raw.get("scheduler", {"type": "fifo"})
    if isinstance(scheduler_raw, str):
        scheduler_raw = {"type": scheduler_raw}
    if not isinstance(scheduler_raw, dict) or set(scheduler_raw) - {"type", "grace_period", "reduction_factor"}:
        raise _fail(path, "scheduler", "expected {type: fifo|asha, grace_period: n, reduction_factor: n}")
    scheduler = scheduler_raw.get("type", "fifo")
    if scheduler not in SCHEDULERS:
        raise _fail(path, "scheduler.type", f"must be one of {', '.join(SCHEDULERS)}, got {scheduler!r}")
    grace = _positive_int(path, scheduler_raw, "grace_period", 1, "scheduler.")
    factor = _positive_int(path, scheduler_raw, "reduction_factor", 2, "scheduler.")
    if factor < 2:
        raise _fail(path, "scheduler.reduction_factor", "must be >= 2")
    return scheduler, grace, factor


def _trial(path: Path, raw: dict[str, Any]) -> tuple[str, Any]:
    """The trial section: how each trial runs and the CPUs a serial trial reserves."""
    trial = raw.get("trial") or {}
    if not isinstance(trial, dict) or set(trial) - {"mode", "cpus"}:
        raise _fail(path, "trial", "expected {mode: serial|actors, cpus: n}")
    trial_mode = trial.get("mode", "serial")
    if trial_mode not in TRIAL_MODES:
        raise _fail(path, "trial.mode", f"must be one of {', '.join(TRIAL_MODES)}, got {trial_mode!r}")
    cpus = trial.get("cpus", 1.0)
    if not isinstance(cpus, (int, float)) or isinstance(cpus, bool) or cpus <= 0:
        raise _fail(path, "trial.cpus", f"must be > 0, got {cpus!r}")
    return trial_mode, cpus
