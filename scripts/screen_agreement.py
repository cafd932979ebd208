"""Does the screen budget (configs/screen.yaml) rank options as the quickstart budget does?

Reads the screen's ablation (`distributed-irl ablation --runs <screen runs> --out docs/results/screen`)
and the committed quickstart ablations of the same options, and writes agreement.md and
agreement.json beside the screen's ablation. Each option counts as its effect against the default
measured beside it: the screen's against the screen's default, the quickstart's against the default
in its own ablation (they come from several commits and hosts).

    python scripts/screen_agreement.py docs/results/screen [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from distributed_irl.eval.agreement import Effect, effect, rank_agreement
from distributed_irl.runs import json_safe, write_text_atomic

RESULTS = Path(__file__).resolve().parent.parent / "docs" / "results"

OPTIONS = {
    # option: (its screen variant, the quickstart ablation, its variant there, the default beside it)
    "goal_distance": ("scr-goal", "ablations/goal_distance", "gd", "base"),
    "replay_airl": ("scr-airl", "ablations/replay_airl", "airl", "base"),
    "social_force_share": ("scr-sfshare", "ablations/social_force_share", "sfs", "base"),
    "grad_penalty": ("scr-gp", "ablations/grad_penalty", "gp", "base"),
    "spectral_norm": ("scr-sn", "ablations/spectral_norm", "sn", "base"),
    "contact": ("scr-contact", "ablations/contact_average", "contact", "ema9998"),
    "last_iterate": ("scr-last", "ablations/policy_average", "last", "ema9998"),
    "end_on_collision": ("scr-eoc", "ablations/end_on_collision", "eoc", "ablations/policy_average:ema9998"),
    "neighbours": ("scr-nb", "observation/students003", "nb", "risk"),
    "risk_and_neighbours": ("scr-both", "observation/students003", "both", "risk"),
    "exact_collision_sac": ("scr-sacx", "observation/students003", "sacx-risk", "risk"),
    "exact_collision_sac_neighbours": ("scr-sacxnb", "observation/students003", "sacx-nb", "risk"),
}
SCREEN_DEFAULT = "scr-base"

METRICS = ("success", "num_collisions")


def _variants(folder: str) -> dict:
    path = RESULTS / folder / "ablation.json"
    return json.loads(path.read_text())["variants"]


def _quickstart_effect(option: str, metric: str) -> Effect:
    _, folder, variant, default = OPTIONS[option]
    default_folder, _, default_variant = default.rpartition(":")
    option_metrics = _variants(folder)[variant]["metrics"]
    default_metrics = _variants(default_folder or folder)[default_variant]["metrics"]
    return effect(option_metrics[metric], default_metrics[metric])


def agreement(screen_dir: Path) -> dict:
    screen = json.loads((screen_dir / "ablation.json").read_text())["variants"]
    if SCREEN_DEFAULT not in screen:
        raise SystemExit(f"{screen_dir / 'ablation.json'}: no variant {SCREEN_DEFAULT!r} (the screen's default)")
    out: dict = {"metrics": {}}
    for metric in METRICS:
        if metric not in screen[SCREEN_DEFAULT]["metrics"]:
            continue
        cheap = {
            option: effect(screen[name]["metrics"][metric], screen[SCREEN_DEFAULT]["metrics"][metric])
            for option, (name, *_) in OPTIONS.items()
            if name in screen
        }
        full = {option: _quickstart_effect(option, metric) for option in cheap}
        summary = rank_agreement(cheap, full)
        summary["effects"] = {
            o: {"screen": vars(cheap[o]), "quickstart": vars(full[o]), "seeds": screen[OPTIONS[o][0]]["seeds"]}
            for o in summary["options"]
        }
        out["metrics"][metric] = summary
    return out


def _markdown(result: dict) -> str:
    lines = ["# The screen budget against the quickstart budget (students003, effects against the default)", ""]
    for metric, s in result["metrics"].items():
        lines += [
            f"## {metric}",
            "",
            f"Spearman's rho {s['spearman']:.2f}, Kendall's tau-b {s['kendall_tau_b']:.2f} "
            f"over {len(s['options'])} options; "
            f"the quickstart tells {len(s['separated_by_full'])} apart from the default, the screen puts "
            f"{len(s['same_side'])} of them on the same side and tells {len(s['also_separated'])} apart; "
            f"false alarms: {', '.join(s['false_alarms']) or 'none'}; best: {s['best_full']} (quickstart), "
            f"{s['best_cheap']} (screen).",
            "",
            "| option | screen seeds | screen effect (± se) | quickstart effect (± se) |",
            "|---|---|---|---|",
        ]
        for o, e in s["effects"].items():
            lines.append(
                f"| {o} | {e['seeds']} | {e['screen']['mean']:+.3f} ± {e['screen']['se']:.3f} "
                f"| {e['quickstart']['mean']:+.3f} ± {e['quickstart']['se']:.3f} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("screen_dir", type=Path, help="the folder of the screen's ablation.json")
    parser.add_argument("--json", action="store_true", help="print the agreement as JSON")
    args = parser.parse_args(argv)
    result = agreement(args.screen_dir)
    text = _markdown(result)
    write_text_atomic(args.screen_dir / "agreement.json", json.dumps(json_safe(result), indent=2) + "\n")
    write_text_atomic(args.screen_dir / "agreement.md", text + "\n")
    print(json.dumps(json_safe(result), indent=2) if args.json else text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
