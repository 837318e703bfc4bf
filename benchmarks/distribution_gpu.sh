#!/usr/bin/env bash
# The large training distribution's GPU rows (docs/benchmark.md, "The training distribution"),
# one step per device call on one warm machine: the distribution and the runs stay under /tmp
# there, what a step measured goes to $OUT as one archive (the device brings back 8 files).
#   bash benchmarks/distribution_gpu.sh build                 # apex-v2-large (no offline maps)
#   bash benchmarks/distribution_gpu.sh report                # what it holds; leaks
#   bash benchmarks/distribution_gpu.sh train SEED OBS STEPS  # OBS maps | images; then eval.py
# (BUILD_ARGS, TRAIN_ARGS and EVAL_ARGS add flags to the build, train.py and eval.py: a check of
# the script at a small size on a CPU.)
# train flies the offline maps on first use (in the training process, which keeps the render
# structure for its env) and evaluates the policy on the committed suite data/apex-v2 (all 120
# tasks, the paper's 256 / 512 cameras, evaluation seed = training seed).
set -euo pipefail
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.92}
OUT=${OUT:-runs/out}
DATA=${DATA:-/tmp/data/apex-v2-large}
RUNS=${RUNS:-/tmp/runs}
step=$1
res=$(mktemp -d)
mkdir -p "$OUT" "$RUNS"
pack() { tar -C "$res" -czf "$OUT/$1.tgz" . ; ls -l "$OUT"; }
trap 'pack "${name:-$step}"' EXIT
(nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true) | tee "$res/gpu.txt"

case $step in
  build)
    name=build
    python -m apex_jax.cli.tasks build "$DATA" --tier apex-v2-large ${BUILD_ARGS:-} \
      --workers "$(nproc)" > "$res/build.log" 2>&1
    tail -4 "$res/build.log"
    ;;
  report)  # on the CPU: it may run beside a training run, which has the card
    JAX_PLATFORMS=cpu python -m benchmarks.distribution_report "$DATA" \
      --reference data/apex-v2 --out "$res/distribution.json" | tail -6
    ;;
  train)
    seed=$2 obs=$3 steps=$4
    name=$obs-s$seed-$steps
    method=apex
    [ "$obs" = images ] && method=no-map
    start=$(date +%s)
    python - "$DATA" "$RUNS/$name" "$seed" "$obs" "$steps" > "$res/train.log" 2>&1 <<'EOF'
import json, os, sys
import jax
from apex_jax.cli.train import main
data, out, seed, obs, steps = sys.argv[1:]
main(["--dataset", data, "--num-envs", "4096", "--num-steps", "16", "--num-minibatches", "16",
      "--total-steps", steps, "--seed", seed, "--observation", obs, "--compare-episodes", "0",
      "--no-progress", "--out", out, *os.environ.get("TRAIN_ARGS", "").split()])
stats = jax.devices()[0].memory_stats() or {}
print("device memory:", json.dumps({k: v for k, v in stats.items() if "bytes" in k}))
EOF
    echo "train: $(( $(date +%s) - start )) s of process time" >> "$res/train.log"
    tail -4 "$res/train.log"
    cp "$RUNS/$name"/metrics.jsonl "$RUNS/$name"/config.json "$res/"
    python eval.py --checkpoint "$RUNS/$name" --methods "$method" --batch 120 --seed "$seed" \
      --plots 0 --no-progress --out "$RUNS/$name-eval" ${EVAL_ARGS:-} 2>&1 | tail -12 | tee "$res/eval.txt"
    cp "$RUNS/$name-eval"/summary.json "$RUNS/$name-eval"/episodes.jsonl "$res/"
    ;;
  *)
    echo "unknown step $step" >&2
    exit 2
    ;;
esac
