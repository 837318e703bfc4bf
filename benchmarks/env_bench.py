"""Env steps/s of the full `AerialObjectNav.step` (move + collision + render + maps + reward +
auto-reset) for batches of environments, per kernel backend.

Steps run inside one jitted `lax.scan` of `--steps` steps with random actions (no host round
trips), median of repeats, compile time apart. The dataset is built in the run (APEX's splits,
12 scenes); offline attraction maps are random (the step costs the same).

    python benchmarks/env_bench.py                          # CPU-sized defaults
    python benchmarks/env_bench.py --batches 64 1024 4096   # on a GPU

Writes benchmarks/results/env-<device>.json (or --out) and prints a table last.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apex_jax.sim.env import AerialObjectNav, EnvConfig  # noqa: E402
from apex_jax.sim.tasks import build_dataset, load_dataset  # noqa: E402
from benchmarks.common import result_path  # noqa: E402


def rollout_fn(num_steps: int):
    """jit(env, state, key) -> (state, reward sum): num_steps random-action steps of all envs."""

    def rollout(env, state, key):
        def body(carry, step_key):
            state, total = carry
            actions = jax.random.randint(step_key, state.done.shape, 0, env.action_size)
            state = jax.vmap(env.step)(state, actions)
            return (state, total + jnp.sum(state.reward)), None

        keys = jax.random.split(key, num_steps)
        return jax.lax.scan(body, (state, jnp.zeros(())), keys)[0]

    return jax.jit(rollout)


def bench(dataset, batch, backend, num_steps, repeats):
    config = EnvConfig().with_backend(backend)
    tasks = dataset.train_tasks.num_tasks
    offline = np.random.default_rng(0).uniform(0, 1, (tasks, *config.grid.shape))
    env = AerialObjectNav(dataset, "train", config, offline_attr=offline.astype(np.float32))
    state = jax.jit(lambda e, k: jax.vmap(e.reset)(k))(env, jax.random.split(
        jax.random.PRNGKey(0), batch))
    run = rollout_fn(num_steps)
    start = time.perf_counter()
    state, _ = jax.block_until_ready(run(env, state, jax.random.PRNGKey(1)))
    compile_s = time.perf_counter() - start
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        state, total = jax.block_until_ready(run(env, state, jax.random.PRNGKey(2 + i)))
        times.append(time.perf_counter() - start)
    median = float(np.median(times))
    return {"backend": backend, "batch": batch, "steps_per_call": num_steps,
            "compile_plus_first_s": compile_s, "median_s": median, "repeats": repeats,
            "env_steps_per_s": batch * num_steps / median,
            "mean_reward": float(total) / (batch * num_steps),
            "rays_per_step": batch * config.camera.width * config.camera.height}


def main() -> None:
    on_cpu = jax.devices()[0].platform == "cpu"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[64] if on_cpu
                        else [64, 1024, 4096])
    parser.add_argument("--backends", nargs="+", default=["jax", "warp"])
    parser.add_argument("--steps", type=int, default=10 if on_cpu else 50)
    parser.add_argument("--repeats", type=int, default=3 if on_cpu else 5)
    parser.add_argument("--dataset", type=Path, default=None, help="default: build one")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    if args.dataset is None:
        args.dataset = Path(tempfile.mkdtemp()) / "dataset"
        build_dataset(args.dataset)
    dataset = load_dataset(args.dataset)
    rows = []
    for batch in args.batches:
        for backend in args.backends:
            try:
                rows.append(bench(dataset, batch, backend, args.steps, args.repeats))
            except Exception as error:  # noqa: BLE001 - an OOM is a result too
                rows.append({"backend": backend, "batch": batch,
                             "error": f"{type(error).__name__}: {str(error)[:200]}"})
            print(json.dumps(rows[-1]), flush=True)
    device = jax.devices()[0].device_kind
    result = {"device": device, "platform": jax.devices()[0].platform,
              "jax_version": jax.__version__, "python": platform.python_version(),
              "command": " ".join(["python", *sys.argv]), "camera": [64, 64],
              "map": [40, 40, 10], "scene": list(dataset.labels.shape[1:]), "rows": rows}
    out = args.out or result_path("env")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\n{device}  jax {jax.__version__}  -> {out}")
    print(f"{'backend':8} {'batch':>6} {'compile s':>9} {'ms/step':>9} {'env-steps/s':>12}")
    for r in rows:
        if "error" in r:
            print(f"{r['backend']:8} {r['batch']:>6} {r['error'][:70]}")
            continue
        print(f"{r['backend']:8} {r['batch']:>6} {r['compile_plus_first_s']:9.1f} "
              f"{r['median_s'] / r['steps_per_call'] * 1e3:9.2f} {r['env_steps_per_s']:12.0f}")


if __name__ == "__main__":
    main()
