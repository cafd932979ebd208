"""The `distributed-irl` command: thin subcommands over the package."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from typing import Any

from distributed_irl.config import ConfigError, ExperimentConfig, load_config
from distributed_irl.data.vsp import VspFormatError


class CommandError(RuntimeError):
    """A command cannot do what was asked; the message is printed as one line."""


def _add_config_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="YAML config file (default: the built-in defaults)")
    parser.add_argument(
        "overrides", nargs="*", metavar="KEY=VALUE", help="config overrides such as data.cleaning.min_duration_s=5"
    )


def _config(args: argparse.Namespace) -> ExperimentConfig:
    return load_config(args.config, args.overrides)


def _print(payload: Any, as_json: bool, text: Callable[[Any], str]) -> None:
    print(json.dumps(payload, indent=2) if as_json else text(payload))


# --------------------------------------------------------------------------- data


def _scene_table(stats: list[dict[str, Any]]) -> str:
    from distributed_irl.data.tracks import CLEANING_RULES

    header = [
        "scene",
        "raw",
        *[f"-{r}" for r in CLEANING_RULES],
        "kept",
        "frames",
        "duration_s",
        "mean_speed",
        "walking_speed",
    ]
    rows = [
        [
            s["scene"],
            s["raw_pedestrians"],
            *[s["removed"][r] for r in CLEANING_RULES],
            s["kept_pedestrians"],
            s["num_frames"],
            s["duration_s"],
            s["mean_speed_mps"],
            s["mean_walking_speed_mps"],
        ]
        for s in stats
    ]
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    lines = ["  ".join(str(x).rjust(w) for x, w in zip(row, widths)) for row in [header, *rows]]
    return "\n".join(lines) + "\n(speeds in m/s; walking speed averages the frames above 0.5 m/s)"


def _scene_names(cfg: ExperimentConfig, names: Sequence[str] | None) -> list[str]:
    chosen = list(names) if names else list(cfg.data.scenes)
    unknown = [n for n in chosen if n not in cfg.data.scenes]
    if unknown:
        raise CommandError(f"unknown scene {unknown[0]!r}; configured scenes: {', '.join(cfg.data.scenes)}")
    return chosen


def cmd_data_prepare(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from distributed_irl.data.scenes import load_scene

    cfg = _config(args)
    stats = []
    for name in tqdm(_scene_names(cfg, args.scenes), desc="scenes", unit="scene", disable=args.json):
        stats.append(load_scene(name, cfg.data).stats)
    _print(stats, args.json, _scene_table)


def cmd_data_info(args: argparse.Namespace) -> None:
    from distributed_irl.data.scenes import load_scene

    cfg = _config(args)
    stats = [load_scene(name, cfg.data).stats for name in _scene_names(cfg, args.scenes)]
    _print(stats, args.json, _scene_table)


# --------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="distributed-irl", description="ReplayIRL social navigation on Ray.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    data = commands.add_parser("data", help="prepare and inspect the UCY scenes").add_subparsers(
        dest="data_command", required=True, metavar="SUBCOMMAND"
    )
    prepare = data.add_parser("prepare", help="parse, densify, convert and clean every scene; cache it as Parquet")
    info = data.add_parser("info", help="per-scene counts, removals per cleaning rule, duration and speeds")
    for sub, func in ((prepare, cmd_data_prepare), (info, cmd_data_info)):
        sub.add_argument("--scenes", nargs="+", default=None, help="scenes to process (default: all configured)")
        sub.add_argument("--json", action="store_true", help="print JSON instead of a table")
        _add_config_args(sub)
        sub.set_defaults(func=func)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except (CommandError, ConfigError, VspFormatError, FileNotFoundError, KeyError, ValueError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"distributed-irl: error: {message}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
