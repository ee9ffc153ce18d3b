#!/usr/bin/env bash
# The prepared GPU check (5 minutes or less on one current GPU): the GPU tests, then every
# benchmark with device=cuda, each printing its ratios against a baseline of the same run.
# Run from the repository root, in the project's venv, on a machine with CUDA:
#   bash benchmarks/gpu_check.sh [OUT_DIR]
# Each step has its own time limit, so one that hangs does not eat the others' time.
set -uo pipefail
cd "$(dirname "$0")/.."
out="${1:-${OUT:-gpu_check}}"
mkdir -p "$out"
python -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.__version__, torch.cuda.get_device_name())" | tee "$out/device.txt" || exit 1
step() {  # step NAME SECONDS COMMAND...
    local name=$1 limit=$2; shift 2
    echo "== $name (limit ${limit}s): $*"
    local start=$SECONDS
    timeout "$limit" "$@" > "$out/$name.txt" 2>&1
    local rc=$?
    tail -n 40 "$out/$name.txt"
    echo "== $name: rc=$rc in $((SECONDS - start)) s"
}
step gpu_tests 60 python -m pytest -q -m gpu -p no:cacheprovider
step replan 60 python benchmarks/replan.py --device cuda --data 5120 --steps 20 --updates 20
step replan_laplace 45 python benchmarks/replan.py --device cuda --model laplace --data 2560 --steps 10 --updates 5
step step_overhead 60 python benchmarks/step_overhead.py quickstart device=cuda --compile --steps 50
step models 30 python benchmarks/models.py --device cuda
step sac_update 90 python benchmarks/sac_update.py --device cuda --rounds 5
step pipeline 45 python benchmarks/pipeline.py quickstart device=cuda
