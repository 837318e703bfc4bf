#!/usr/bin/env bash
# The speed measurements on one card (benchmarks/results/README.md, "Speed to the limit"), one
# step per device call; each writes its JSON under $OUT as soon as it has it.
#   bash benchmarks/speed_gpu.sh imports      # process start: import times of train.py
#   bash benchmarks/speed_gpu.sh env          # env steps/s at 4096 and 16,384 envs, parts
#   bash benchmarks/speed_gpu.sh learner      # train_bench at 4096 envs, 16 minibatches:
#                                             # XLA's convolutions against im2col, f32 / bf16
#   bash benchmarks/speed_gpu.sh schedule [FLAGS]   # the 1M-step schedule, cold and warm
#   bash benchmarks/speed_gpu.sh ten-million [FLAGS] # the 10M-step schedule, end to end
#   bash benchmarks/speed_gpu.sh learning [FLAGS]   # the 1M-step learning check
# FLAGS: extra train.py flags (e.g. --conv-impl im2col), the same for the three schedule steps.
set -euo pipefail
export PYTHONUNBUFFERED=1
OUT=${OUT:-runs/out}
mkdir -p "$OUT" runs
step=$1
shift
DATA=(--dataset data/apex)
PAPER=(--num-envs 4096 --num-steps 16 --num-minibatches 16)

case $step in
  imports)
    python -X importtime train.py --help 2> "$OUT/importtime.txt" > /dev/null
    sort -t'|' -k2 -n "$OUT/importtime.txt" | tail -15
    for i in 1 2; do /usr/bin/time -f "train.py --help: %e s" python train.py --help > /dev/null; done
    ;;
  env)
    python -m benchmarks.env_bench "${DATA[@]}" --batches 4096 16384 --backends warp --steps 20 \
      --repeats 3 --breakdown --out "$OUT/env.json"
    ;;
  learner)
    for impl in xla im2col; do
      for dtype in float32 bfloat16; do
        python -m benchmarks.train_bench "${DATA[@]}" --batches 4096 --minibatch 4096 \
          --conv-impl "$impl" --compute-dtype "$dtype" --out "$OUT/train-$impl-$dtype.json" | tail -3
      done
    done
    ;;
  schedule)
    python -m benchmarks.schedule_bench --out "$OUT/schedule.json" -- "${PAPER[@]}" \
      --total-steps 1000000 "${DATA[@]}" "$@"
    ;;
  ten-million)
    start=$(date +%s.%N)
    python train.py "${PAPER[@]}" --total-steps 10000000 "${DATA[@]}" --out runs/ten-million \
      --overwrite --compare-episodes 0 --no-progress "$@" | tail -5
    end=$(date +%s.%N)
    python - "$start" "$end" "$OUT/ten-million.json" "$*" <<'PY'
import json, sys
from pathlib import Path
from apex_jax.experiments.benchmarking import provenance
start, end, out, flags = sys.argv[1:]
rows = [json.loads(x) for x in Path("runs/ten-million/metrics.jsonl").read_text().splitlines()]
result = provenance(None, flags=flags, process_wall_s=float(end) - float(start),
                    training_s=rows[-1]["wall_s"], env_steps=rows[-1]["env_steps"],
                    final_return=rows[-1]["episode_return"])
Path(out).write_text(json.dumps(result, indent=2) + "\n")
print(json.dumps({k: v for k, v in result.items() if k.endswith("_s") or k == "env_steps"}))
PY
    ;;
  learning)
    python -m benchmarks.learning_result "${PAPER[@]}" --total-steps 1000000 "${DATA[@]}" \
      --out runs/learning --results "$OUT/learning.json" --no-progress "$@" | tail -12
    ;;
  *)
    echo "unknown step $step" >&2
    exit 2
    ;;
esac
