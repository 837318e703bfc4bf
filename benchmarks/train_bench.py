"""End-to-end training throughput: env steps/s of whole PPO updates (rollout with the policy,
GAE, 10 epochs of minibatch Adam steps) at several numbers of environments.

    python -m benchmarks.train_bench                           # CPU-sized default (64 envs)
    python -m benchmarks.train_bench --batches 64 1024 4096    # on a GPU

Each update is the jitted `training.compile_stage` step that `train.py` runs (stage-2 reward),
timed with `block_until_ready`: compile (first call) apart, median of `--repeats` calls after
it. Writes runs/benchmarks/train-<device>.json (or --out) and prints a table last.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from apex_jax.agent.policy import COMPUTE_DTYPES, PolicyConfig
from apex_jax.core import maps
from apex_jax.core.config import doc_summary
from apex_jax.core.raycast import BACKENDS, DEFAULT_BACKEND
from apex_jax.experiments import curriculum, training
from apex_jax.experiments.benchmarking import provenance, result_path, time_steps
from apex_jax.ppo.nn import CONV_IMPLS
from apex_jax.ppo.ppo import PPOConfig
from apex_jax.sim.env import AerialObjectNav, EnvConfig
from apex_jax.sim.splits import open_env


def bench(
    full: AerialObjectNav,
    num_envs: int,
    num_steps: int,
    minibatch: int,
    epochs: int,
    network: dict,
    repeats: int,
) -> dict:
    """One row: `repeats` PPO updates of `num_envs` envs after a compiling one, the training
    state threaded from update to update."""
    ppo = PPOConfig(
        num_envs=num_envs,
        num_steps=num_steps,
        num_epochs=epochs,
        num_minibatches=max(num_envs * num_steps // minibatch, 1),
    )
    env = curriculum.stage_env(full, 2)
    update, init = training.compile_stage(ppo, training.policy_config(env, **network))
    state = jax.block_until_ready(init(env, jax.random.PRNGKey(0)))
    timing, (_, metrics) = time_steps(lambda out: update(env, out[0]), (state, None), repeats)
    median = timing.median_s
    steps = num_envs * num_steps
    return {
        "num_envs": num_envs,
        "num_steps": num_steps,
        "backend": full.config.backend,
        "minibatch": steps // ppo.num_minibatches,
        "epochs": ppo.num_epochs,
        "map_strides": list(network["map_strides"]),
        "compute_dtype": network["compute_dtype"],
        "fuse_maps": network["fuse_maps"],
        "conv_impl": network["conv_impl"],
        "compile_plus_first_s": timing.compile_s,
        "median_update_s": median,
        "repeats": repeats,
        "env_steps_per_s": steps / median,
        "seconds_per_million_steps": 1e6 / (steps / median),
        "finite_loss": bool(np.isfinite(float(np.asarray(metrics["value_loss"])[-1]))),
    }


def main() -> None:
    on_cpu = jax.devices()[0].platform == "cpu"
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument(
        "--batches", type=int, nargs="+", default=[64] if on_cpu else [64, 1024, 4096]
    )
    parser.add_argument("--num-steps", type=int, default=16)
    parser.add_argument(
        "--minibatch",
        type=int,
        default=4096,
        help="samples per minibatch (num_minibatches follows)",
    )
    parser.add_argument("--num-epochs", type=int, default=PPOConfig().num_epochs)
    parser.add_argument(
        "--map-strides",
        type=int,
        nargs="+",
        default=training.TrainConfig().map_strides,
        help="conv strides of the attraction / exploration encoders",
    )
    parser.add_argument(
        "--compute-dtype", default=PolicyConfig().compute_dtype, choices=COMPUTE_DTYPES
    )
    parser.add_argument("--fuse-maps", action="store_true", help="PolicyConfig.fuse_maps")
    parser.add_argument(
        "--conv-impl",
        default=PolicyConfig().conv_impl,
        choices=CONV_IMPLS,
        help="PolicyConfig.conv_impl",
    )
    parser.add_argument("--backend", default=DEFAULT_BACKEND, choices=BACKENDS)
    parser.add_argument(
        "--map-dtype", default="float32", choices=maps.STORAGE_DTYPES, help="EnvConfig.map_dtype"
    )
    parser.add_argument("--repeats", type=int, default=2 if on_cpu else 5)
    parser.add_argument("--dataset", type=Path, default=training.DEFAULT_DATASET)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    network = {
        "map_strides": tuple(args.map_strides),
        "compute_dtype": args.compute_dtype,
        "fuse_maps": args.fuse_maps,
        "conv_impl": args.conv_impl,
    }
    env_config = EnvConfig(backend=args.backend, map_dtype=args.map_dtype)
    full = open_env(args.dataset, "train", env_config, build=True, log=print)
    rows = []
    for num_envs in args.batches:
        try:
            rows.append(
                bench(
                    full,
                    num_envs,
                    args.num_steps,
                    args.minibatch,
                    args.num_epochs,
                    network,
                    args.repeats,
                )
            )
        except Exception as error:  # noqa: BLE001 - an OOM is a result too
            rows.append(
                {"num_envs": num_envs, "error": f"{type(error).__name__}: {str(error)[:200]}"}
            )
        print(json.dumps(rows[-1]), flush=True)
    policy = training.policy_config(full, **network)
    result = provenance(policy, policy=policy, map_dtype=args.map_dtype, rows=rows)
    out = args.out or result_path("train")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\n{result['device']}  jax {result['jax_version']}  -> {out}")
    print(
        f"{'envs':>6} {'steps/update':>12} {'epochs':>6} {'strides':>9} {'compile s':>9} "
        f"{'update s':>9} {'SPS':>9} {'s per 1M':>9}"
    )
    for r in rows:
        if "error" in r:
            print(f"{r['num_envs']:>6} {r['error'][:70]}")
            continue
        print(
            f"{r['num_envs']:>6} {r['num_envs'] * r['num_steps']:>12} {r['epochs']:>6} "
            f"{','.join(map(str, r['map_strides'])):>9} {r['compile_plus_first_s']:9.1f} "
            f"{r['median_update_s']:9.3f} "
            f"{r['env_steps_per_s']:9.0f} {r['seconds_per_million_steps']:9.1f}"
        )


if __name__ == "__main__":
    main()
