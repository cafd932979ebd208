"""`write_report`: the paper's figures (PNG), a video and report.md from evaluated run directories.

Runs are grouped by method (`train.algo`, and the observation where it is not the risk features:
`runs.method_name`); each run is one seed. Every number in the report is a
mean over seeds of the per-seed mean over episodes, with a 95% t-interval over seeds; the ground
truth is deterministic, so it has one value and no interval.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from distributed_irl.data.scenes import load_scene
from distributed_irl.envs.render import SceneRenderer, write_video
from distributed_irl.envs.simulator import CrowdCore
from distributed_irl.eval.evaluate import GROUND_TRUTH, REFERENCES, read_table
from distributed_irl.eval.metrics import (
    CONDUCT_COLUMNS,
    CROWD_COLUMNS,
    METRIC_COLUMNS,
    OUTCOME_COLUMNS,
    SCALAR_METRICS,
    STILL_SPEED_MPS,
    aggregate,
    curve_band,
    moving_average,
    seed_means,
)
from distributed_irl.nets.policy import episode_actor
from distributed_irl.plotting import plt, save_figure
from distributed_irl.runs import json_safe, load_policy, load_run_config, method_name, read_metrics, write_text_atomic

METHODS = ("replay_irl", "det_medirl", "sac_handcrafted", GROUND_TRUTH)
LABELS = {
    "replay_irl": "ReplayIRL",
    "det_medirl": "det-MEDIRL",
    "sac_handcrafted": "SAC (hand-crafted reward)",
    "bc": "BC (behaviour cloning)",
    "straight_walk": "straight walk (baseline)",
    "social_force_robot": "social-force robot (baseline)",
    GROUND_TRUTH: "ground truth",
}
COLOURS = {
    "replay_irl": "#1f77b4",
    "det_medirl": "#ff7f0e",
    "sac_handcrafted": "#2ca02c",
    "bc": "#9467bd",
    "straight_walk": "#bbbbbb",
    "social_force_robot": "#8c8c8c",
    GROUND_TRUTH: "#555555",
}
EXTRA_COLOURS = ("#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf")
"""Colours of other registered objectives, in the order their names sort."""


def method_order(names: Any) -> list[str]:
    """The paper's methods first, in the paper's order, then any other objective by name, then the references (the
    baselines and the ground truth, last)."""
    names = set(names)
    others = sorted(names - set(METHODS) - set(REFERENCES))
    return [m for m in METHODS[:-1] if m in names] + others + [m for m in REFERENCES if m in names]


def label(method: str) -> str:
    algo, _, observation = method.partition("+")
    return f"{LABELS.get(algo, algo)}, {observation}" if observation else LABELS.get(method, method)


def colour(method: str) -> str:
    if method in COLOURS:
        return COLOURS[method]
    return EXTRA_COLOURS[sum(map(ord, method)) % len(EXTRA_COLOURS)]


RMSE_WINDOW = 100
"""The feature RMSE curve is a moving average over this many logged points."""
CROWD_METRIC_COLUMNS = tuple(
    c for c in METRIC_COLUMNS if c[0] in ("success", "intimate_intrusions", "min_distance_m", "num_collisions")
) + tuple(c for c in CONDUCT_COLUMNS if c[0] in ("collisions_by_agent", "collisions_by_pedestrian"))
"""The columns of the replay-and-reactive table besides the crowd's own."""
VIDEO_EPISODES = 2
VIDEO_MAX_STEPS = 250
"""Each video episode shows at most its first 10 s."""


class _Run:
    def __init__(self, run_dir: Path) -> None:
        self.dir = run_dir
        self.cfg = load_run_config(run_dir)
        self.table = read_table(run_dir / "eval" / "episodes.parquet").to_pandas()
        self.metrics = read_metrics(run_dir)
        info = run_dir / "run.json"
        self.commit = json.loads(info.read_text()).get("git_commit", "unknown") if info.exists() else "unknown"

    @property
    def algo(self) -> str:
        """The method the run is grouped under (`method_name`)."""
        return method_name(self.cfg)


def _rows(run: _Run, method: str, scene: str, crowd: str = "replay") -> Any:
    """The run's evaluated episodes of `method` (its own, `run.algo`, or a reference) in `scene` and `crowd`."""
    table = run.table
    stored = run.cfg.train.algo if method == run.algo else method  # the evaluation names a run's own by train.algo
    return table[(table["method"] == stored) & (table["scene"] == scene) & (table["crowd"] == crowd)]


def _columns(frame: Any) -> dict[str, np.ndarray]:
    """The `SCALAR_METRICS` columns of episode rows; NaN for a metric the table predates."""
    numeric = [key for key in SCALAR_METRICS if not key.startswith("outcome_")]
    return {
        "outcome": frame["outcome"].to_numpy(),
        **{
            key: frame[key].to_numpy(dtype=np.float64) if key in frame else np.full(len(frame), np.nan)
            for key in numeric
        },
    }


def _drift_curve(frame: Any) -> np.ndarray:
    """Mean drift over the episodes still running at each step (NaN once all have ended)."""
    drift = np.stack(frame["drift_m"].to_numpy())
    running = (~np.isnan(drift)).sum(axis=0)
    return np.where(running > 0, np.nansum(drift, axis=0) / np.maximum(running, 1), np.nan)


def summarise(runs: list[_Run], crowd: str = "replay") -> dict[str, Any]:
    """Per scene and method: aggregated metrics, the mean drift curve with its band, and seed counts, of the
    episodes evaluated in `crowd`."""
    scenes = list(
        dict.fromkeys(s for run in runs for s in run.table.loc[run.table["crowd"] == crowd, "scene"].unique())
    )
    out: dict[str, Any] = {}
    for scene in scenes:
        per_method: dict[str, Any] = {}
        for method in method_order([run.algo for run in runs] + list(REFERENCES)):
            if method in REFERENCES:  # the same in every run: the first run evaluated in this crowd
                frames = [f for f in (_rows(run, method, scene, crowd) for run in runs) if len(f)][:1]
            else:
                frames = [_rows(run, method, scene, crowd) for run in runs if run.algo == method]
            frames = [f for f in frames if len(f)]
            if not frames:
                continue
            curves = np.stack([_drift_curve(f) for f in frames])
            mean, half = curve_band(curves)
            per_method[method] = {
                "metrics": aggregate([seed_means(_columns(f)) for f in frames]),
                "episodes_per_seed": len(frames[0]),
                "drift_curve_m": mean.tolist(),
                "drift_curve_ci95": half.tolist(),
            }
        out[str(scene)] = per_method
    return out


# ------------------------------------------------------------------ figures


def _bar_groups(ax: Any, summary: dict[str, Any], metric: str, ylabel: str) -> None:
    scenes = list(summary)
    methods = method_order(m for s in scenes for m in summary[s])
    width = 0.8 / len(methods)
    for k, method in enumerate(methods):
        x = np.arange(len(scenes)) + (k - (len(methods) - 1) / 2) * width
        stats = [summary[s].get(method, {}).get("metrics", {}).get(metric, {}) for s in scenes]
        mean = np.array([st.get("mean", np.nan) for st in stats], dtype=np.float64)
        half = np.array([st.get("ci95", np.nan) for st in stats], dtype=np.float64)
        ax.bar(
            x,
            mean,
            width,
            yerr=np.where(np.isnan(half), 0.0, half),
            capsize=3,
            color=colour(method),
            label=label(method),
        )
    ax.set_xticks(np.arange(len(scenes)), scenes)
    ax.set_xlabel("test scene")
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)


def plot_intrusions(summary: dict[str, Any], path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    _bar_groups(
        axes[0], summary, "intimate_intrusions", "intimate intrusions per episode\n(pedestrian-steps in [0, 0.5] m)"
    )
    _bar_groups(
        axes[1], summary, "personal_intrusions", "personal intrusions per episode\n(pedestrian-steps in (0.5, 1.2] m)"
    )
    axes[0].set_title("Intimate-space intrusions")
    axes[1].set_title("Personal-space intrusions")
    axes[1].legend(fontsize=8)
    fig.suptitle("Intrusions (mean over seeds, 95% CI; ground truth is one deterministic replay)", fontsize=10)
    save_figure(fig, path)


def plot_success(summary: dict[str, Any], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    _bar_groups(ax, summary, "success", "success rate (goal reached, no collision)")
    ax.set_ylim(0, 1.05)
    ax.set_title("Goal-reaching success (mean over seeds, 95% CI)")
    ax.legend(fontsize=8)
    save_figure(fig, path)


def plot_crowds(replay: dict[str, Any], reactive: dict[str, Any], path: Path) -> None:
    """Success among the replayed and among the reacting crowd, and how far the agent pushed the latter."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    _bar_groups(axes[0], {s: replay[s] for s in reactive if s in replay}, "success", "success rate")
    _bar_groups(axes[1], reactive, "success", "success rate")
    _bar_groups(axes[2], reactive, "crowd_displacement_max_m", "largest displacement of a pedestrian (m)")
    axes[0].set_title("Success, replayed crowd")
    axes[1].set_title("Success, social-force crowd")
    axes[2].set_title("How far the agent pushed someone off its path")
    for ax in axes[:2]:
        ax.set_ylim(0, 1.05)
    axes[2].legend(fontsize=8)
    fig.suptitle("Replay and reactive crowd (mean over seeds, 95% CI)", fontsize=10)
    save_figure(fig, path)


def plot_drift(summary: dict[str, Any], dt: float, path: Path) -> None:
    scenes = list(summary)
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.5 * len(scenes), 4), squeeze=False)
    for ax, scene in zip(axes[0], scenes, strict=True):
        for method in method_order(summary[scene]):
            mean = np.array(summary[scene][method]["drift_curve_m"], dtype=np.float64)
            half = np.array(summary[scene][method]["drift_curve_ci95"], dtype=np.float64)
            t = dt * np.arange(1, len(mean) + 1)
            ax.plot(t, mean, color=colour(method), label=label(method))
            if not np.all(np.isnan(half)):
                ax.fill_between(t, mean - half, mean + half, color=colour(method), alpha=0.2)
        ax.set_title(f"Drift from the ground truth, {scene}")
        ax.set_xlabel("time since the episode start (s)")
        ax.set_ylabel("distance to the true position (m)")
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=8)
    save_figure(fig, path)


def _aligned(runs: list[_Run], x_key: str, y_key: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(x, y) rows of the logged metrics where both exist, truncated to the shortest run: (seeds, T) each."""
    series = []
    for run in runs:
        rows = [(m[x_key], m[y_key]) for m in run.metrics if m.get(x_key) is not None and m.get(y_key) is not None]
        if rows:
            series.append(np.array(rows, dtype=np.float64))
    if not series:
        return None
    length = min(len(s) for s in series)
    stacked = np.stack([s[:length] for s in series])
    return stacked[:, :, 0], stacked[:, :, 1]


def levelling_off(steps: np.ndarray, rmse: np.ndarray, fraction: float = 0.9) -> float:
    """Env steps at which the smoothed RMSE has made `fraction` of its improvement from its start to its minimum.

    NaN if it never improved by 5 % of its start (nothing levels off).
    """
    valid = ~np.isnan(rmse)
    if not valid.any():
        return float("nan")
    steps, rmse = steps[valid], rmse[valid]
    if rmse[0] - rmse.min() < 0.05 * rmse[0]:
        return float("nan")
    target = rmse[0] - fraction * (rmse[0] - rmse.min())
    return float(steps[np.argmax(rmse <= target)])


def plot_feature_rmse(runs: list[_Run], path: Path) -> dict[str, Any]:
    """Feature RMSE against env interactions per IRL method; returns the final smoothed RMSE per method."""
    fig, ax = plt.subplots(figsize=(7, 4))
    finals: dict[str, Any] = {}
    for method in method_order(r.algo for r in runs):  # the methods that learn a reward log feature_rmse
        curves = _aligned([r for r in runs if r.algo == method], "env_steps", "feature_rmse")
        if curves is None:
            continue
        x, y = curves
        smooth = np.stack([moving_average(row, RMSE_WINDOW) for row in y])
        mean, half = curve_band(smooth)
        steps = x.mean(axis=0)
        ax.plot(steps, mean, color=colour(method), label=label(method))
        if not np.all(np.isnan(half)):
            ax.fill_between(steps, mean - half, mean + half, color=colour(method), alpha=0.2)
        finals[method] = {
            "env_steps": float(steps[-1]),
            "feature_rmse": float(mean[-1]),
            "levels_off_env_steps": levelling_off(steps, mean),
        }
    ax.set_xscale("log")
    ax.set_xlabel("environment interactions (steps, log scale)")
    ax.set_ylabel(f"feature-matching RMSE\n({RMSE_WINDOW}-point moving average)")
    ax.set_title("Feature matching during training (mean over seeds, 95% CI)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    save_figure(fig, path)
    return finals


def plot_interactions(runs: list[_Run], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    for method in method_order(r.algo for r in runs if r.metrics and r.metrics[-1].get("reward_updates")):
        curves = _aligned([r for r in runs if r.algo == method], "reward_updates", "env_steps")
        if curves is None:
            continue
        x, y = curves
        keep = x[0] > 0
        ax.plot(x[0][keep], y.mean(axis=0)[keep], marker=".", color=colour(method), label=label(method))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("IRL iterations (reward updates, log scale)")
    ax.set_ylabel("environment interactions (steps, log scale)")
    ax.set_title("Environment interactions per IRL iteration")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    save_figure(fig, path)


def write_episode_video(runs: list[_Run], scene: str, path: Path) -> list[int]:
    """Side-by-side panels (ground truth, then the first seed of each method) of a few evaluated episodes."""
    first: dict[str, _Run] = {}
    for run in runs:
        first.setdefault(run.algo, run)
    methods = method_order(first)
    cfg = runs[0].cfg
    scene_data = load_scene(scene, cfg.data)
    gt = _rows(runs[0], GROUND_TRUTH, scene).sort_values(["success", "episode_steps"], ascending=False)
    pedestrians = [int(p) for p in gt["pedestrian"][:VIDEO_EPISODES]]  # long episodes the ground truth completes
    panels = []
    for method in [GROUND_TRUTH, *methods]:
        run = runs[0] if method == GROUND_TRUTH else first[method]
        core = CrowdCore(scene_data, dataclasses.replace(run.cfg.env, scene=scene, crowd="replay"), run.cfg.features)
        panels.append((core, episode_actor(core, None if method == GROUND_TRUTH else load_policy(run.dir)[1])))
    renderer = SceneRenderer(scene_data)
    frames = []
    for pedestrian in pedestrians:
        tracks = []
        for core, act in panels:
            state, obs = core.reset(np.array([pedestrian]))
            shots = []
            renderer.reset_trail()
            for _ in range(VIDEO_MAX_STEPS):
                shots.append(renderer.draw(core, state))
                state, obs = core.step(state, act(obs.features, state))
                if obs.terminated[0] or obs.truncated[0]:
                    break
            shots.append(renderer.draw(core, state))
            tracks.append(shots)
        length = max(len(t) for t in tracks)
        for step in range(0, length, 2):  # every other frame: half the file, same motion
            row = []
            for method, shots in zip([GROUND_TRUTH, *methods], tracks, strict=True):
                frame = shots[min(step, len(shots) - 1)]
                frame = cv2.resize(frame, (frame.shape[1] // 2, frame.shape[0] // 2), interpolation=cv2.INTER_AREA)
                _caption(frame, label(method))
                row.append(frame)
            frames.append(np.concatenate(row, axis=1))
    write_video(frames, path, fps=scene_data.fps / 2)
    return pedestrians


def _caption(frame: np.ndarray, text: str) -> None:
    cv2.putText(frame, text, (6, frame.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (10, 10, 10), 1, cv2.LINE_AA)


# ------------------------------------------------------------------ report.md


def _cell(stat: dict[str, Any], fmt: str) -> str:
    mean, half = stat.get("mean"), stat.get("ci95")
    if mean is None or not np.isfinite(mean):
        return "n/a"
    text = fmt.format(mean)
    return text if half is None or not np.isfinite(half) else f"{text} ± {fmt.format(half)}"


def _claims(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """The paper's orderings, checked on the means of each scene."""

    def mean(scene: str, method: str, metric: str) -> float:
        value = summary[scene].get(method, {}).get("metrics", {}).get(metric, {}).get("mean")
        return float("nan") if value is None else float(value)

    claims = []
    orderings = (
        ("success", ("replay_irl", "det_medirl", "sac_handcrafted"), ">"),
        ("intimate_intrusions", ("replay_irl", "det_medirl", GROUND_TRUTH, "sac_handcrafted"), "<"),
        ("personal_intrusions", ("replay_irl", "det_medirl", GROUND_TRUTH, "sac_handcrafted"), "<"),
        ("drift_mean_m", ("replay_irl", "det_medirl", "sac_handcrafted"), "<"),
    )
    for scene in summary:
        for metric, order, sign in orderings:
            values = [mean(scene, m, metric) for m in order]
            if any(np.isnan(values)):
                holds: bool | None = None
            else:
                pairs = zip(values[:-1], values[1:])
                holds = all(a > b for a, b in pairs) if sign == ">" else all(a < b for a, b in pairs)
            claims.append(
                {
                    "scene": scene,
                    "metric": metric,
                    "claim": f" {sign} ".join(label(m) for m in order),
                    "values": dict(zip(order, values, strict=True)),
                    "holds": holds,
                }
            )
    return claims


def _markdown(report: dict[str, Any], figures: dict[str, str]) -> str:
    """report.md from the report dict; `figures` maps each figure's file to its title."""
    lines = _header_lines(report)
    for scene, methods in report["summary"].items():
        lines += _scene_lines(scene, methods)
    if report.get("reactive_crowd"):
        lines += _reactive_crowd_lines(report["summary"], report["reactive_crowd"])
    lines += _claim_lines(report["claims"])
    if report["feature_rmse"]:
        lines += _feature_rmse_lines(report["feature_rmse"])
    lines += ["", "## Figures", ""]
    for name, title in figures.items():
        lines += [f"### {title}", "", f"![{title}]({name})", ""]
    if report.get("video"):
        video = report["video"]
        lines += [
            "## Episodes",
            "",
            f"[{video['file']}]({video['file']}): {video['scene']} pedestrians {video['pedestrians']}, "
            "ground truth first, then each method's first seed (white circle: the true position).",
            "",
        ]
    return "\n".join(lines)


def _header_lines(report: dict[str, Any]) -> list[str]:
    """Title, when and where, the command and commits, the table of methods and how to read the numbers."""
    lines = [
        "# ReplayIRL vs det-MEDIRL vs SAC: evaluation report",
        "",
        f"Written {report['written']} on {report['machine']}.",
        "",
    ]
    if report.get("command"):
        lines += [f"Command: `{report['command']}`", ""]
    lines += [f"Commits of the runs: {', '.join(f'`{c}`' for c in report['commits'])}", ""]
    lines += ["| method | seeds | runs | env steps per run | training wall time per run (s) |", "|---|---|---|---|---|"]
    for method, info in report["methods"].items():
        lines.append(
            f"| {label(method)} | {info['seeds']} | {', '.join(info['runs'])} | "
            f"{info['env_steps']:,.0f} | {info['wall_time_s']:.0f} |"
        )
    lines += [
        "",
        "Every pedestrian of each test scene is replaced by the agent in turn. Numbers are the mean over "
        "seeds of each seed's mean over episodes, ± the half-width of the 95% t-interval over seeds. "
        "Intrusions are pedestrian-steps inside the zone per episode; time to goal averages the episodes "
        "that reached it.",
        "",
    ]
    return lines


def _scene_lines(scene: str, methods: dict[str, Any]) -> list[str]:
    """A scene's section: the metrics table, the outcomes table and the conduct table, one row per method."""
    lines = [f"## {scene}", ""]
    outcomes = "How the episodes ended (fractions of the episodes), and the closest approach to the goal:"
    conduct = (
        "Who caused the collision steps (per episode), and the path: straight-line distance over path length, "
        f"unneeded turning per metre, and the seconds spent slower than {STILL_SPEED_MPS} m/s:"
    )
    for caption, columns in ((None, METRIC_COLUMNS), (outcomes, OUTCOME_COLUMNS), (conduct, CONDUCT_COLUMNS)):
        if caption is not None:
            lines += [caption, ""]
        lines.append("| method | episodes | " + " | ".join(name for _, name, _ in columns) + " |")
        lines.append("|---" * (len(columns) + 2) + "|")
        for method, info in methods.items():
            cells = [_cell(info["metrics"][key], fmt) for key, _, fmt in columns]
            lines.append(f"| {label(method)} | {info['episodes_per_seed']} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _reactive_crowd_lines(summary: dict[str, Any], reactive: dict[str, Any]) -> list[str]:
    """Per scene, each method among the replay crowd (`summary`) and among the social-force one (`reactive`)."""
    lines = [
        "## Replay and reactive crowd side by side",
        "",
        "The same policies among the recorded crowd (replay, the paper's protocol) and among a crowd that "
        "follows its recorded tracks and steps aside for the agent (`evaluate --crowd social_force`). "
        "Collision steps are split by who caused them (a contact goes in whole to whoever closed in faster at "
        "its first step, ties to the agent; a party that did not close in caused nothing). "
        "Crowd displacement: how far the agent pushed the other pedestrians off their recorded paths "
        "(per episode, the mean over the pedestrians present of each one's largest displacement, and the "
        "largest), and how many it pushed more than 0.1 m.",
        "",
    ]
    crowd_columns = (*CROWD_METRIC_COLUMNS, *CROWD_COLUMNS)
    for scene, methods in reactive.items():
        lines += [f"### {scene}", ""]
        lines.append("| method | crowd | " + " | ".join(name for _, name, _ in crowd_columns) + " |")
        lines.append("|---" * (len(crowd_columns) + 2) + "|")
        for method, info in methods.items():
            for crowd, stats in (("replay", summary.get(scene, {}).get(method)), ("social force", info)):
                if stats is None:
                    continue
                cells = [_cell(stats["metrics"][key], fmt) for key, _, fmt in crowd_columns]
                lines.append(f"| {label(method)} | {crowd} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _claim_lines(claims: list[dict[str, Any]]) -> list[str]:
    """The table of the paper's claims (see `_claims`) and whether each holds."""
    lines = ["## The paper's claims on these runs", "", "| scene | claim | values | holds |", "|---|---|---|---|"]
    for claim in claims:
        values = ", ".join(f"{v:.3g}" for v in claim["values"].values())
        verdict = {True: "yes", False: "no", None: "n/a"}[claim["holds"]]
        lines.append(f"| {claim['scene']} | {claim['metric']}: {claim['claim']} | {values} | {verdict} |")
    return lines


def _feature_rmse_lines(finals: dict[str, Any]) -> list[str]:
    """Each IRL method's final smoothed feature RMSE and when it levelled off (see `plot_feature_rmse`)."""
    lines = ["", "Final smoothed feature RMSE:"]
    for method, final in finals.items():
        level = final["levels_off_env_steps"]
        lines.append(
            f"- {label(method)}: {final['feature_rmse']:.4f} after {final['env_steps']:,.0f} env steps; "
            + (
                f"90 % of its improvement made by {level:,.0f} env steps"
                if level is not None and np.isfinite(level)
                else "it did not improve"
            )
        )
    return lines


def write_report(run_dirs: list[Path], out_dir: Path, command: str | None = None, video: bool = True) -> dict[str, Any]:
    """Figures, video, report.md and report.json in `out_dir` from evaluated runs; returns the report dict."""
    if not run_dirs:
        raise ValueError("report: no runs given")
    runs = [_Run(Path(d)) for d in run_dirs]
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarise(runs)
    dt = 1.0 / runs[0].cfg.data.fps
    figures = {  # file: title
        "intrusions.png": "Intimate and personal intrusions",
        "success.png": "Goal-reaching success",
        "drift.png": "Drift from the ground truth over the first 10 s",
        "feature_rmse.png": "Feature-matching RMSE against environment interactions",
        "interactions.png": "Environment interactions against IRL iterations",
    }
    plot_intrusions(summary, out_dir / "intrusions.png")
    plot_success(summary, out_dir / "success.png")
    plot_drift(summary, dt, out_dir / "drift.png")
    finals = plot_feature_rmse(runs, out_dir / "feature_rmse.png")
    plot_interactions(runs, out_dir / "interactions.png")
    reactive = summarise(runs, "social_force")
    if reactive:
        figures["crowds.png"] = "Replay and reactive crowd"
        plot_crowds(summary, reactive, out_dir / "crowds.png")
    methods: dict[str, Any] = {}
    for method in method_order(r.algo for r in runs):
        group = [r for r in runs if r.algo == method]
        if group:
            last = [r.metrics[-1] if r.metrics else {} for r in group]
            methods[method] = {
                "seeds": sorted(r.cfg.seed for r in group),
                "runs": [r.dir.name for r in group],
                "env_steps": float(np.mean([m.get("env_steps", 0) for m in last])),
                "wall_time_s": float(np.mean([m.get("wall_time_s", 0.0) for m in last])),
            }
    report: dict[str, Any] = {
        "written": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": f"{platform.node()} ({platform.system()} {platform.machine()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()})",
        "command": command,
        "commits": sorted({r.commit for r in runs}),
        "methods": methods,
        "summary": summary,
        "reactive_crowd": reactive,
        "claims": _claims(summary),
        "feature_rmse": finals,
        "figures": list(figures),
        "video": None,
    }
    if video:
        scene = next(iter(summary))
        pedestrians = write_episode_video(runs, scene, out_dir / "episodes.mp4")
        report["video"] = {"file": "episodes.mp4", "scene": scene, "pedestrians": pedestrians}
    write_text_atomic(out_dir / "report.json", json.dumps(json_safe(report), indent=2) + "\n")
    write_text_atomic(out_dir / "report.md", _markdown(report, figures) + "\n")
    return report
