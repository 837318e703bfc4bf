#!/usr/bin/env bash
# The apex-v2 suite's GPU steps (benchmarks/results/suite-v2/README.md), one step per device call,
# each resumable: what a step finishes stays under runs/ on the warm machine and is copied to
# $OUT (the difficulty reports, the paper cells' JSON and logs; no policy files).
#   bash benchmarks/suite_gpu.sh small-data   # data/apex-v2 (15 scenes, 33 + 120 tasks)
#   bash benchmarks/suite_gpu.sh difficulty [DIRS]  # rules that know nothing + oracle
#                                                   # (default: data/apex-v2 data/apex)
#   bash benchmarks/suite_gpu.sh large        # the training split of thousands of tasks
#   bash benchmarks/suite_gpu.sh paper MIN    # Tables 1 and 4 on the large split, 3 seeds
#   bash benchmarks/suite_gpu.sh budget MIN   # 1M and 10M steps on the large split
#   bash benchmarks/suite_gpu.sh small MIN    # 1M and 10M steps on the small training split
#   bash benchmarks/suite_gpu.sh small-tables MIN  # Tables 1 and 4 on the small training split
set -euo pipefail
export PYTHONUNBUFFERED=1 NCCL_NVLS_ENABLE=0
OUT=${OUT:-runs/out}
mkdir -p "$OUT" runs
step=$1
minutes=${2:-8}
LARGE=(--num-train-scenes 120 --tasks-per-train-scene 20)

copy_cells() {  # the finished cells' results, not the policies or checkpoints
  (cd runs && find "$1" \( -name '*.json' -o -name '*.jsonl' -o -name '*.md' -o -name '*.png' \) \
    -not -name 'checkpoint*' -print0 | tar --null -cf - -T - ) | tar -C "$OUT" -xf -
}

case $step in
  small-data)  # the default tier's dataset (CPU: about 25 minutes; committed as data/apex-v2)
    [ -f data/apex-v2/meta.json ] || XLA_PYTHON_CLIENT_PREALLOCATE=false python -m \
      apex_jax.cli.tasks build data/apex-v2 --tier apex-v2 --workers 15 | tee "$OUT/v2-build.txt"
    cp -r data/apex-v2 "$OUT/"
    ;;
  difficulty)
    shift
    dirs=("$@")
    [ ${#dirs[@]} -gt 0 ] || dirs=(data/apex-v2 data/apex)
    for dir in "${dirs[@]}"; do
      python -m apex_jax.cli.tasks stats "$dir" --camera 256 --detector-camera 512 \
        --seeds 3 --splits eval --out "$OUT/difficulty-$(basename "$dir").json" | tail -25
    done
    ;;
  large)
    # Workers render on the GPU: no process may take most of its memory.
    XLA_PYTHON_CLIENT_PREALLOCATE=false python -m apex_jax.cli.tasks build data/apex-v2-large \
      --tier apex-v2 "${LARGE[@]}" --workers 14 | tee "$OUT/large-build.txt"
    python -m apex_jax.cli.tasks info data/apex-v2-large | tee -a "$OUT/large-build.txt"
    ;;
  paper)
    python -m apex_jax.cli.paper run --tables 1 4 --seeds 0 1 2 \
      --dataset data/apex-v2-large --out runs/paper-v2-large --max-minutes "$minutes"
    copy_cells paper-v2-large
    ;;
  budget)
    python -m apex_jax.cli.paper run --tables 5 --budgets 1000000 10000000 \
      --seeds 0 1 2 --dataset data/apex-v2-large --out runs/paper-v2-large --max-minutes "$minutes"
    copy_cells paper-v2-large
    ;;
  small-tables)
    python -m apex_jax.cli.paper run --tables 1 4 --seeds 0 1 2 \
      --dataset data/apex-v2 --out runs/paper-v2-small --max-minutes "$minutes"
    copy_cells paper-v2-small
    ;;
  small)
    python -m apex_jax.cli.paper run --tables 5 --budgets 1000000 10000000 \
      --seeds 0 1 2 --dataset data/apex-v2 --out runs/paper-v2-small --max-minutes "$minutes"
    copy_cells paper-v2-small
    ;;
  *)
    echo "unknown step $step" >&2
    exit 2
    ;;
esac
