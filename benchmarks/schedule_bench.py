"""Wall clock of a whole training schedule from a cold and from a warm compilation cache.

    python -m benchmarks.schedule_bench                      # the CPU quick start's schedule
    python -m benchmarks.schedule_bench -- --num-envs 4096 --num-steps 16 --num-minibatches 16 \
        --total-steps 1000000                                # the paper's 1M steps on a GPU

Runs `train.py` (with the flags after `--`) twice in fresh processes, both with one new
compilation-cache directory (and scene-structure cache, `sim.env.keep_scene_accel`): the first
compiles, builds and fills them (cold), the second loads from them (warm). Each row is the
process's wall time (start-up, dataset and env build, compile, training, checkpoints; no
closing comparison) and the training time train.py reports (compile and updates). With
--profile each process runs under cProfile and its row keeps the largest cumulative times of
the project's own functions (and XLA's compile), which say where the time outside the updates
goes (start-up, dataset, env, checkpoints, plots). Writes runs/benchmarks/schedule-<device>.json
(or --out) and prints a table last.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from apex_jax.core.config import doc_summary
from apex_jax.experiments.benchmarking import REPO_ROOT, provenance, result_path

PROFILED = ("apex_jax", "train.py", "backend_compile", "checkpoint", "savefig")
"""Substrings of the profile entries a row keeps (file paths and function names)."""


def profile_rows(path: Path, count: int = 25) -> list[dict]:
    """The `count` largest cumulative times of a cProfile file among the PROFILED entries:
    [{"function": "file:line(name)", "calls": n, "cumulative_s": t}], largest first."""
    stats = pstats.Stats(str(path), stream=io.StringIO())
    rows = [
        {"function": f"{file}:{line}({name})", "calls": calls, "cumulative_s": cumulative}
        for (file, line, name), (_, calls, _, cumulative, _) in stats.stats.items()  # pyright: ignore[reportAttributeAccessIssue]
        if any(key in f"{file}{name}" for key in PROFILED)
    ]
    return sorted(rows, key=lambda row: -row["cumulative_s"])[:count]


def run_schedule(train_args: list[str], cache: Path, out: Path, profile: bool = False) -> dict:
    """One train.py process; returns its wall time and its metrics' timings (and, with
    profile, `profile_rows` of it)."""
    out.mkdir(parents=True, exist_ok=True)
    prof = out.parent / f"{out.name}.prof"
    command = [
        sys.executable,
        *(["-m", "cProfile", "-o", str(prof)] if profile else []),
        str(REPO_ROOT / "train.py"),
        *train_args,
        "--out",
        str(out),
        "--compile-cache",
        str(cache),
        "--compare-episodes",
        "0",
        "--no-progress",
    ]
    environment = {**os.environ, "APEX_JAX_ACCEL_CACHE": str(cache / "accel")}
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, check=False, env=environment)
    wall = time.perf_counter() - start
    if done.returncode:
        raise SystemExit(f"train.py failed ({done.returncode}):\n{done.stderr[-3000:]}")
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    timings = {} if not profile else {"profile": profile_rows(prof)}
    return {
        **timings,
        "process_wall_s": wall,
        "env_steps": rows[-1]["env_steps"],
        "training_s": rows[-1]["wall_s"],
        "first_update_s": rows[0]["wall_s"],
        "later_updates_s": rows[-1]["wall_s"] - rows[0]["wall_s"],
        "updates": len(rows),
        "final_return": rows[-1]["episode_return"],
        "final_success_rate": rows[-1].get("success_rate"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument(
        "--runs", type=Path, default=None, help="keep the two runs here (default: a temp dir)"
    )
    parser.add_argument(
        "--profile", action="store_true", help="run each train.py under cProfile (slower)"
    )
    parser.add_argument("train_args", nargs="*", help="train.py flags (after --)")
    args = parser.parse_args()
    scratch = args.runs or Path(tempfile.mkdtemp(prefix="schedule-bench-"))
    cache = Path(tempfile.mkdtemp(prefix="schedule-bench-cache-"))
    rows = {}
    for name in ("cold", "warm"):
        rows[name] = run_schedule(args.train_args, cache, scratch / name, args.profile)
        print(name, json.dumps({k: v for k, v in rows[name].items() if k != "profile"}))
    result = provenance(None, train_args=args.train_args, rows=rows)
    out = args.out or result_path("schedule")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    for name, r in rows.items():
        for entry in r.get("profile", [])[:12]:
            print(f"{name:6} {entry['cumulative_s']:8.2f} s  {entry['function']}")
    print(f"\n{result['device']}  jax {result['jax_version']}  -> {out}")
    print(f"{'cache':6} {'process s':>9} {'training s':>10} {'1st update s':>12} {'rest s':>7}")
    for name, r in rows.items():
        print(
            f"{name:6} {r['process_wall_s']:9.1f} {r['training_s']:10.1f} "
            f"{r['first_update_s']:12.1f} {r['later_updates_s']:7.1f}"
        )


if __name__ == "__main__":
    main()
