#!/usr/bin/env bash
# `distributed-irl bench faults` under every shipped config that trains, several runs in a row: each run
# kills each actor and the driver once, and a rollout worker periodically, at least twice as often as Ray's
# restarts allow (bench faults' `kills_wanted`). A benchmark, not part of `make test` (hours on 2 cores).
#
#   scripts/bench_faults.sh [--repeats N] [--iterations N] [--out DIR] [CONFIG ...]
#
# CONFIG defaults to configs/*.yaml. Each result goes to DIR/<config>-<k>.json (DIR defaults to
# bench_faults/); the summary lists, per run, whether the unfaulted, periodic and each-fault runs all
# completed at their exact budget. Exits 1 if any did not.
set -euo pipefail

repeats=3
iterations=""  # bench faults' default: 6000, or as many as pay for 6,000 SAC updates where fewer do
out=""
configs=()
usage="usage: $0 [--repeats N] [--iterations N] [--out DIR] [CONFIG ...]"
while [[ $# -gt 0 ]]; do
    case "$1" in
        --repeats) repeats="${2:?$usage}"; shift 2 ;;
        --iterations) iterations="${2:?$usage}"; shift 2 ;;
        --out) out="${2:?$usage}"; shift 2 ;;
        -h|--help) echo "$usage"; exit 0 ;;
        -*) echo "$0: error: unknown argument $1; $usage" >&2; exit 2 ;;
        *) configs+=("$1"); shift ;;
    esac
done
[[ "$repeats" =~ ^[1-9][0-9]*$ ]] || { echo "$0: error: --repeats must be a positive integer, got '$repeats'" >&2; exit 2; }
[[ -z "$iterations" || "$iterations" =~ ^[1-9][0-9]*$ ]] || { echo "$0: error: --iterations must be a positive integer, got '$iterations'" >&2; exit 2; }

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cli="${DISTRIBUTED_IRL:-$repo/.venv/bin/distributed-irl}"
[[ -x "$cli" ]] || cli="$(command -v distributed-irl)" || { echo "$0: error: distributed-irl not found; run make install" >&2; exit 2; }
cd "$repo"  # the configs name data/ucy and data/cache relative to the repository
[[ ${#configs[@]} -gt 0 ]] || configs=(configs/*.yaml)
for config in "${configs[@]}"; do
    [[ -f "$config" ]] || { echo "$0: error: no such config: $config" >&2; exit 2; }
done
out="${out:-$repo/bench_faults}"
mkdir -p "$out"

failed=0
for config in "${configs[@]}"; do
    name="$(basename "$config" .yaml)"
    for ((k = 1; k <= repeats; k++)); do
        result="$out/$name-$k.json"
        echo "bench faults: $config, run $k of $repeats"
        if ! "$cli" bench faults --config "$config" ${iterations:+--iterations "$iterations"} --json > "$result" 2> "$out/$name-$k.log"; then
            echo "  FAILED: see $out/$name-$k.log" >&2
            failed=1
            continue
        fi
        if ! python3 - "$result" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
p = r["worker_killed_periodically"]
periodic_ok = "skipped" in p or (p["completed"] and p["kills"] >= p["kills_wanted"])
ok = r["clean"]["completed"] and periodic_ok and all(f["survived"] for f in r["faults"])
recovery = ", ".join(f"{f['fault']} {f.get('recovery_s')} s" for f in r["faults"])
kills = "no periodic kills" if "skipped" in p else f"{p['kills']} periodic kills ({p['kills_wanted']} wanted, {p['replacements']} replaced)"
print(f"  completed {ok} at {r['iterations']} iterations: {kills}; {recovery}")
sys.exit(0 if ok else 1)
PY
        then
            failed=1
        fi
    done
done
exit "$failed"
