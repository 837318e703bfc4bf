"""Build time of the scenes' render structures (`render.build_accel`), one scene after another
and as a stack (a thread per core).

    python -m benchmarks.accel_bench                          # data/apex's scenes, 3 repeats

The dataset's scene stack is built both ways; the arrays must be equal. A cold `train.py` or
`eval.py` builds it once (`sim.env.scene_accel`) before a cache file serves later processes.
Writes runs/benchmarks/accel-<device>.json (or --out) and prints a table last.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

from apex_jax.core.config import doc_summary
from apex_jax.experiments.benchmarking import provenance, result_path, time_steps
from apex_jax.experiments.training import DEFAULT_DATASET
from apex_jax.sim.render import build_accel
from apex_jax.sim.tasks import load_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    labels = np.asarray(load_dataset(args.dataset).labels)
    ways = {
        "one scene after another": lambda _: np.stack([build_accel(scene) for scene in labels]),
        "stack (a thread per core)": lambda _: build_accel(labels),
    }
    rows, built = {}, {}
    for name, build in ways.items():
        timing, built[name] = time_steps(build, None, args.repeats)
        rows[name] = {
            "median_s": timing.median_s,
            "times": timing.times,
            "first_s": timing.compile_s,
        }
    first, second = built.values()
    if not np.array_equal(first, second):
        raise SystemExit("accel_bench: the two builds differ")
    result = provenance(
        scenes=list(labels.shape), cpu_count=os.cpu_count(), repeats=args.repeats, rows=rows
    )
    out = args.out or result_path("accel")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\n{result['device']}  {os.cpu_count()} cores  scenes {labels.shape}  -> {out}")
    for name, row in rows.items():
        print(f"{name:<28}{row['median_s']:7.2f} s")


if __name__ == "__main__":
    main()
