"""Run directories: resolved config and commit, metrics (JSONL + TensorBoard), atomic checkpoints.

Layout of `runs/<name>/`:
    config.yaml            the resolved config (`distributed-irl train --config` reads it back)
    run.json               git commit, start time, command line
    metrics.jsonl          one JSON object per logging step
    tb/                    TensorBoard event files
    checkpoints/latest     name of the newest complete checkpoint folder (replaced atomically)
    checkpoints/iter-N/    state.pt (weights, optimisers, counters, RNG states) + replay.arrow
A checkpoint folder is written in full under a temporary name, renamed, and only then named in
`latest`, so a crash at any point leaves the previous checkpoint intact.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from distributed_irl.config import ExperimentConfig, load_config, save_config
from distributed_irl.features.neighbours import observation_layout
from distributed_irl.nets.critic import TwinQ
from distributed_irl.nets.policy import TanhGaussianPolicy
from distributed_irl.nets.reward import RewardNet
from distributed_irl.replay import check_replay_file


def git_commit() -> str:
    """The commit of the working directory's repository, with '-dirty' if it has changes; 'unknown' outside git."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=5).stdout
        dirty = subprocess.run(["git", "status", "--porcelain"], capture_output=True, text=True, timeout=5).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return sha.strip() + ("-dirty" if dirty.strip() else "")


def write_text_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as handle:
        handle.write(text)
    os.chmod(tmp, 0o644)  # mkstemp makes it private
    os.replace(tmp, path)


def json_safe(value: Any) -> Any:
    """`value` with every non-finite float replaced by None, so the JSON is standard."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    return value


def run_dir_path(cfg: ExperimentConfig) -> Path:
    """Where `create_run_dir` will put the run: `train.runs_dir/train.name` (checked to be creatable)."""
    name = cfg.train.name or f"{cfg.train.algo}-s{cfg.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    runs_dir = Path(cfg.train.runs_dir)
    for parent in (runs_dir, *runs_dir.parents):
        if parent.exists():
            if not parent.is_dir():
                raise NotADirectoryError(f"train.runs_dir: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK):
                raise PermissionError(f"train.runs_dir: cannot write in {parent}")
            break
    if name != Path(name).name or name in ("", ".", ".."):
        raise ValueError(f"train.name: {name!r} must be a plain folder name")
    return runs_dir / name


def create_run_dir(cfg: ExperimentConfig) -> Path:
    """Make `runs/<name>/` with config.yaml and run.json; refuses to reuse a directory that holds a run."""
    run_dir = run_dir_path(cfg)
    if (run_dir / "config.yaml").exists():
        raise FileExistsError(
            f"{run_dir}: already holds a run; continue it with --resume {run_dir} or pick another train.name"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    save_config(cfg, run_dir / "config.yaml")
    info = {"git_commit": git_commit(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": sys.argv}
    write_text_atomic(run_dir / "run.json", json.dumps(info, indent=2) + "\n")
    return run_dir


def load_run_config(run_dir: str | Path) -> ExperimentConfig:
    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir}: not a run directory (no config.yaml)")
    return load_config(path)


class MetricsLogger:
    """Appends metric dicts to metrics.jsonl and to TensorBoard, keyed by iteration."""

    def __init__(
        self,
        run_dir: Path,
        resume_iteration: int | None = None,
        on_log: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        """`on_log`, if given, sees every metrics line after it is written (a sweep reports it to Tune)."""
        from torch.utils.tensorboard import SummaryWriter

        self.on_log = on_log
        self.path = run_dir / "metrics.jsonl"
        if resume_iteration is not None and self.path.exists():
            # Drop lines logged after the checkpoint: the resumed run logs them again.
            kept = [line for line in read_metrics(run_dir) if line["iteration"] <= resume_iteration]
            write_text_atomic(self.path, "".join(json.dumps(line) + "\n" for line in kept))
        self.writer = SummaryWriter(str(run_dir / "tb"), purge_step=resume_iteration)

    def log(self, metrics: dict[str, Any]) -> None:
        with self.path.open("a") as handle:
            handle.write(json.dumps(json_safe(metrics)) + "\n")
        step = int(metrics["iteration"])
        for key, value in metrics.items():
            if key != "iteration" and isinstance(value, (int, float)) and math.isfinite(value):
                self.writer.add_scalar(key, value, step)
        if self.on_log is not None:
            self.on_log(metrics)

    def close(self) -> None:
        self.writer.close()


def read_metrics(run_dir: str | Path) -> list[dict[str, Any]]:
    """The run's metrics lines; a line that is not a JSON mapping with an iteration is an error naming it."""
    path = Path(run_dir) / "metrics.jsonl"
    lines = []
    for number, text in enumerate(path.read_text().splitlines() if path.exists() else [], start=1):
        if not text:
            continue
        try:
            line = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{number}: not a JSON metrics line ({exc.msg}); remove it to resume") from None
        if not isinstance(line, dict) or not isinstance(line.get("iteration"), int):
            raise ValueError(f"{path}:{number}: a metrics line without an integer iteration; remove it to resume")
        lines.append(line)
    return lines


def save_checkpoint(
    run_dir: Path, iteration: int, state: dict[str, Any], write_replay: Callable[[Path], None] | None = None
) -> Path:
    """Write checkpoints/iter-N/ in full, then point checkpoints/latest at it and drop older ones.

    Args:
        write_replay: writes the replay snapshot to the path it is given (replay.arrow), if any.
    """
    root = run_dir / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"iter-{iteration:09d}"
    staging = Path(tempfile.mkdtemp(dir=root, prefix=".staging-"))
    try:
        torch.save(state, staging / "state.pt")
        if write_replay is not None:
            write_replay(staging / "replay.arrow")
        if final.exists():  # the same iteration again (after a rebuild): keep it until the new one is in place
            os.replace(final, root / f".old-{final.name}")
        os.replace(staging, final)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    write_text_atomic(root / "latest", final.name + "\n")
    for old in [*root.glob("iter-*"), *root.glob(".old-*")]:
        if old != final:
            shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    pointer = Path(run_dir) / "checkpoints" / "latest"
    if not pointer.exists():
        return None
    folder = pointer.parent / pointer.read_text().strip()
    return folder if (folder / "state.pt").exists() else None


def resume_checkpoint(run_dir: str | Path) -> Path | None:
    """The checkpoint `--resume` continues from: None only for a run that has logged nothing yet.

    A resume never starts over on top of a run's history: a run with metrics but no usable checkpoint
    (`checkpoints/` gone, `latest` naming a missing folder or one outside `checkpoints/`) is an error.
    """
    run_dir = Path(run_dir)
    pointer = run_dir / "checkpoints" / "latest"
    if pointer.exists():
        name = pointer.read_text().strip()
        folder = pointer.parent / name
        if not name or Path(name).name != name:
            raise ValueError(f"{pointer}: names {name!r}, not a checkpoint folder inside {pointer.parent}")
        if not (folder / "state.pt").exists():
            raise FileNotFoundError(f"{pointer}: names {name}, which holds no state.pt; nothing to resume from")
        return folder
    metrics = run_dir / "metrics.jsonl"
    if metrics.exists() and metrics.read_text().strip():
        raise FileNotFoundError(
            f"{run_dir}: has logged metrics but no checkpoints/latest; resuming would start it over"
        )
    return None


def _load_state(path: Path) -> dict[str, Any]:
    """A state.pt this project wrote (loaded with weights_only=True), or a one-line error naming the file."""
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    if not zipfile.is_zipfile(path):  # torch.save writes a zip archive; anything else is cut short or foreign
        raise ValueError(f"{path}: not a readable checkpoint (not a torch archive: empty, truncated or foreign)")
    try:
        # On the CPU whatever device wrote it (learners save CPU copies; older or foreign GPU tensors land here
        # too): each learner moves its part onto its own device as it loads it.
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "Unsupported global" in str(exc):  # weights_only=True refused an object that is not plain data
            raise ValueError(f"{path}: refused: not a plain weights file (loaded with weights_only=True)") from None
        raise ValueError(f"{path}: not a readable checkpoint (its contents do not unpickle)") from None
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds for a damaged archive
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{path}: not a readable checkpoint ({reason[:160]})") from None
    if not isinstance(state, dict) or "sac" not in state or "policy" not in state.get("sac", {}):
        raise ValueError(f"{path}: not a checkpoint of this project (no SAC policy in it)")
    return state


def load_checkpoint(folder: Path) -> tuple[dict[str, Any], Path | None]:
    """State (loaded with weights_only=True) of a checkpoint folder, and its replay snapshot's path if any
    (checked to be a whole Arrow file here, so a damaged one is named before any actor loads it)."""
    state = _load_state(folder / "state.pt")
    replay_path = folder / "replay.arrow"
    if not replay_path.exists():
        return state, None
    check_replay_file(replay_path)
    return state, replay_path


def _shape(tensor: Any) -> str:
    return "x".join(map(str, tensor.shape)) if hasattr(tensor, "shape") else "missing"


def check_shapes(expected: dict[str, torch.Tensor], saved: Any, where: str, key: str, what: str) -> None:
    """Refuse saved weights that differ from what the config builds (say a size edited since training),
    naming the config key and both shapes instead of torch's list of every mismatched tensor."""
    for name, tensor in expected.items():
        got = saved.get(name) if isinstance(saved, dict) else None
        if got is None or _shape(got) != _shape(tensor):
            raise ValueError(
                f"{where}: {key}: the checkpoint's {what} {name} is {_shape(got)}, the run's config builds "
                f"{_shape(tensor)} (was {key} edited after training?)"
            )


def method_name(cfg: ExperimentConfig) -> str:
    """The name a run's method goes by in reports: `train.algo`, followed by `+<env.observation>` where the policy
    does not observe the risk features alone (`replay_irl+neighbours`), so the observations of one objective
    stay apart."""
    algo = cfg.train.algo
    return algo if cfg.env.observation == "risk" else f"{algo}+{cfg.env.observation}"


def _net_keys(cfg: ExperimentConfig) -> str:
    """The config keys that shape the policy and the critics, as a shape error names them."""
    return "sac.hidden_sizes" if cfg.env.observation == "risk" else "sac.hidden_sizes or sac.encoder_sizes"


def check_checkpoint_fits(
    cfg: ExperimentConfig,
    state: dict[str, Any],
    where: str,
    build_reward_net: Callable[[int], torch.nn.Module] | None = None,
) -> None:
    """Every net of a checkpoint has the shapes the run's config builds: the policy and critics
    (`sac.hidden_sizes`) and the reward net (`irl.hidden_sizes`), made by `build_reward_net(obs_dim)` (the
    objective's `reward_net`; default `RewardNet.from_config`)."""
    layout = observation_layout(cfg.env, cfg.features)
    sac = cfg.sac
    policy = TanhGaussianPolicy.from_config(layout, sac)
    check_shapes(policy.state_dict(), state["sac"].get("policy"), where, _net_keys(cfg), "policy")
    critic = TwinQ(layout, 2, sac.hidden_sizes, sac.encoder_sizes)
    check_shapes(critic.state_dict(), state["sac"].get("q"), where, _net_keys(cfg), "critic")
    if state.get("reward") is not None:
        dim = layout.risk_dim
        net = build_reward_net(dim) if build_reward_net is not None else RewardNet.from_config(dim, cfg.irl)
        check_shapes(net.state_dict(), state["reward"].get("net"), where, "irl.hidden_sizes", "reward net")


def checkpoint_folder(run_dir: Path, checkpoint: str | None) -> Path:
    """The checkpoint folder a command names: None for the latest, an iteration (`20000`), a folder
    name under checkpoints/ (`iter-000020000`) or a path."""
    if checkpoint is None:
        folder = latest_checkpoint(run_dir)
        if folder is None:
            raise FileNotFoundError(f"{run_dir}: no checkpoint yet (no checkpoints/latest): train it first")
        return folder
    folder = Path(checkpoint)
    if not folder.is_dir():
        name = f"iter-{int(checkpoint):09d}" if checkpoint.isdigit() else checkpoint
        folder = run_dir / "checkpoints" / name
    if not (folder / "state.pt").exists():
        raise FileNotFoundError(f"{folder}: not a checkpoint folder (no state.pt)")
    return folder


def load_policy(
    run_dir: str | Path, checkpoint: str | Path | None = None
) -> tuple[ExperimentConfig, TanhGaussianPolicy]:
    """The run's config and its trained policy (a TanhGaussianPolicy) from a checkpoint (default: the latest)."""
    cfg = load_run_config(run_dir)
    folder = Path(checkpoint) if checkpoint is not None else latest_checkpoint(run_dir)
    if folder is None or not (folder / "state.pt").exists():
        raise FileNotFoundError(f"{run_dir}: no checkpoint to load a policy from")
    state = _load_state(folder / "state.pt")
    sac = cfg.sac
    policy = TanhGaussianPolicy.from_config(observation_layout(cfg.env, cfg.features), sac)
    weights = state["sac"].get("policy_average" if sac.policy_average > 0 else "policy")
    check_shapes(policy.state_dict(), weights, str(folder / "state.pt"), _net_keys(cfg), "policy")
    policy.load_state_dict(weights)
    policy.eval()
    return cfg, policy
