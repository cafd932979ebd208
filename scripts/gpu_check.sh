#!/usr/bin/env bash
# The GPU checks in one go, in under 5 minutes on one GPU (docs/gpu.md): the tests marked gpu, then
# `bench learner --device cuda`. Needs a CUDA build of torch in the environment (docs/gpu.md, Installing);
# writes the test report, the figures and the card's name to gpu_check/ (or $GPU_CHECK_OUT).
#   scripts/gpu_check.sh [--seconds S]     (S: time per benchmark measurement, default 3)
set -euo pipefail
usage="usage: scripts/gpu_check.sh [--seconds S]"
seconds=3
while [[ $# -gt 0 ]]; do
  case $1 in
    --seconds) seconds=${2:?$usage}; shift 2 ;;
    -h|--help) echo "$usage"; exit 0 ;;
    *) echo "$usage" >&2; exit 2 ;;
  esac
done
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
python=${PYTHON:-$repo/.venv/bin/python}
out=${GPU_CHECK_OUT:-$repo/gpu_check}

# A clear line, and nothing run or written, where there is no GPU to check.
device=$("$python" - <<'PY'
import json, sys
import torch
if not torch.cuda.is_available():
    sys.exit(f"gpu_check: torch {torch.__version__} sees no CUDA device (CUDA {torch.version.cuda}); see docs/gpu.md")
print(json.dumps({"name": torch.cuda.get_device_name(0), "count": torch.cuda.device_count(),
                  "torch": torch.__version__, "cuda": torch.version.cuda}))
PY
)
mkdir -p "$out"
echo "$device" > "$out/device.json"
echo "gpu_check: $device"

start=$(date +%s)
"$python" -m pytest -m gpu -q tests/algos/test_devices.py tests/runtime/test_learner_devices.py \
  --junitxml="$out/gpu_tests.xml" -p no:cacheprovider
"$python" -m distributed_irl.cli bench learner --device cuda --seconds "$seconds" --json > "$out/bench_learner_cuda.json"
"$python" - "$out/bench_learner_cuda.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
print(f"{r['device_name']}: best SAC update {r['best']} at {r['sac_' + r['best'] + '_updates_per_s']} updates/s, "
      f"{r['speedup_over_cpu']}x this host's CPU core ({r['cpu_sac_fp32_updates_per_s']}); "
      f"paper budget's SAC updates {r['paper_budget_sac_minutes']} min (CPU: {r['paper_budget_sac_minutes_on_cpu']} min)")
PY
echo "gpu_check: done in $(( $(date +%s) - start )) s; figures in $out"
