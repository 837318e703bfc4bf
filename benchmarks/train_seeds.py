"""Train one policy per seed with train.py's pipeline, in one process (the two curriculum stages
compile once for all seeds), and draw their learning curves together.

    python -m benchmarks.train_seeds --seeds 0 1 2 --out runs/paper \\
        --num-envs 4096 --num-steps 16 --minibatches 16 --total-steps 1000000

Other flags are train.py's. Seed s trains into OUT/s{s}; a seed whose run is already complete
is not trained again, an interrupted one resumes from its checkpoint (a larger --total-steps
extends it; other changed flags are refused). Writes --results (default
runs/benchmarks/curves-<device>.json) with the command, device, config and every seed's
per-update rows, and a PNG beside it: success rate and episode return against env steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

from apex_jax.core.config import doc_summary
from apex_jax.experiments import training
from apex_jax.experiments.benchmarking import provenance, result_path
from apex_jax.experiments.flags import parse_train_args
from apex_jax.experiments.viz import plot_learning_curve


def main() -> None:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--results", type=Path, default=None)
    args, rest = parser.parse_known_args()
    config, train_args = parse_train_args(rest)
    runs, wall = {}, {}
    for seed in args.seeds:
        run = dataclasses.replace(config, seed=seed)
        out = train_args.out / f"s{seed}"
        ckpt = out / "checkpoint.npz"
        resume = ckpt.is_file()  # continues (or extends) it; another config is refused
        started = time.perf_counter()
        _, rows = training.train(
            run, out, train_args.dataset, resume=resume, progress=not train_args.no_progress
        )
        wall[seed] = time.perf_counter() - started
        runs[f"seed {seed}"] = rows
        last = rows[-1]
        print(
            f"seed {seed}: {last['env_steps']} env steps, return {last['episode_return']:.2f},"
            f" success {last['success_rate']:.3f}, {wall[seed]:.0f} s -> {out}",
            flush=True,
        )
    result = provenance(
        config, train_config=config.to_json(), wall_s_including_compile=wall, runs=runs
    )
    device = result["device"]
    results = args.results or result_path("curves")
    results.parent.mkdir(parents=True, exist_ok=True)
    plot_learning_curve(
        runs,
        results.with_suffix(".png"),
        title=f"{config.total_steps} env steps, {config.ppo.num_envs} envs, "
        f"seeds {args.seeds}, {device}",
    )
    results.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\n{device}  jax {result['jax_version']} -> {results}")


if __name__ == "__main__":
    main()
