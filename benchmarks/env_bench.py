"""Env steps/s of the full `AerialObjectNav.step` (move + collision + render + maps + reward +
auto-reset) for batches of environments, per kernel backend.

Steps run inside one jitted `lax.scan` of `--steps` steps with random actions (no host round
trips), median of repeats, compile time apart. The dataset is built in the run (APEX's splits,
12 scenes); offline attraction maps are random (the step costs the same).

    python -m benchmarks.env_bench                          # CPU-sized defaults
    python -m benchmarks.env_bench --batches 64 1024 4096   # on a GPU

Writes runs/benchmarks/env-<device>.json (or --out) and prints a table last.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core import maps
from apex_jax.core.config import doc_summary
from apex_jax.core.geometry import make_pose
from apex_jax.core.raycast import BACKENDS
from apex_jax.experiments.benchmarking import provenance, result_path, time_steps
from apex_jax.sim import observe
from apex_jax.sim.env import AerialObjectNav, EnvConfig
from apex_jax.sim.splits import load_split


def rollout_fn(num_steps: int):
    """jit(env, state, key) -> (state, next key, reward sum): num_steps random-action steps of
    all envs; the next key feeds the next call, so calls in a row draw fresh actions."""

    def rollout(env, state, key):
        def body(carry, step_key):
            state, total = carry
            actions = jax.random.randint(step_key, state.done.shape, 0, env.action_size)
            state = jax.vmap(env.step)(state, actions)
            return (state, total + jnp.sum(state.reward)), None

        keys = jax.random.split(key, num_steps + 1)
        state, total = jax.lax.scan(body, (state, jnp.zeros(())), keys[1:])[0]
        return state, keys[0], total

    return jax.jit(rollout)


def reset_envs(dataset, batch: int, backend: str, map_dtype: str = "float32"):
    """(env, State of `batch` envs after reset): the training env with `backend`'s kernels, its
    maps stored in `map_dtype`, and random offline attraction maps (the step costs the same)."""
    config = EnvConfig(backend=backend, map_dtype=map_dtype)
    tasks = dataset.train_tasks.num_tasks
    offline = np.random.default_rng(0).uniform(0, 1, (tasks, *config.grid.shape))
    env = AerialObjectNav(dataset, "train", config, offline_attr=offline.astype(np.float32))
    state = jax.jit(lambda e, k: jax.vmap(e.reset)(k))(
        env, jax.random.split(jax.random.PRNGKey(0), batch)
    )
    return env, state


def bench(dataset, batch, backend, num_steps, repeats, map_dtype="float32"):
    """One row: `repeats` rollouts of `batch` envs after a compiling one, env state threaded."""
    env, state = reset_envs(dataset, batch, backend, map_dtype)
    run = rollout_fn(num_steps)
    timing, (_, _, total) = time_steps(
        lambda out: run(env, *out[:2]), (state, jax.random.PRNGKey(1), None), repeats
    )
    return {
        "backend": backend,
        "map_dtype": map_dtype,
        "batch": batch,
        "steps_per_call": num_steps,
        "compile_plus_first_s": timing.compile_s,
        "median_s": timing.median_s,
        "repeats": repeats,
        "env_steps_per_s": batch * num_steps / timing.median_s,
        "mean_reward": float(total) / (batch * num_steps),
        "rays_per_step": batch * env.config.camera.width * env.config.camera.height,
    }


def copy_bandwidth(megabytes: int = 1024, repeats: int = 5) -> dict:
    """Measured device memory bandwidth: a jitted elementwise op over `megabytes` of f32 reads
    and writes each byte once (2 x megabytes moved per call)."""
    values = jnp.ones(megabytes * 2**20 // 4, jnp.float32)
    scale = jax.jit(lambda x: x * 1.0001)
    timing, _ = time_steps(scale, values, repeats)
    moved = 2 * values.size * 4
    return {
        "bytes_moved": moved,
        "median_s": timing.median_s,
        "gb_per_s": moved / timing.median_s / 1e9,
    }


def breakdown(dataset, batch: int, backend: str, repeats: int, map_dtype="float32") -> dict:
    """Milliseconds of each part of one vmapped step at `batch` envs, each jitted alone on the
    same reset state: the whole step, the swept collision check, the render, maps.update, the
    render and the map marks in one pass (`sim.observe.render_and_mark`, what the step runs), the
    render + marks + fold + merges (`_observe`), and one observation's crops."""
    env, state = reset_envs(dataset, batch, backend, map_dtype)
    nav = state.pipeline_state
    actions = jnp.zeros(batch, jnp.int32)
    refresh = jnp.ones(batch, bool)

    def render_depth(e, n):
        return e._render(n, e.config.camera, False)[0]

    depth = jax.jit(jax.vmap(render_depth, in_axes=(None, 0)))(env, nav)

    def update(e, n, d):
        pose = make_pose(n.position - n.origin, n.yaw)
        return maps.update(
            n.maps,
            d,
            pose,
            e.config.camera,
            e.config.grid,
            e.config.map_params,
            offline_attr=e.arrays.offline_attr[n.task],
        )

    def render_and_mark(e, n):
        cfg = e.config
        return observe.render_and_mark(
            e.arrays.labels,
            e.arrays.accel,
            None,
            e.arrays.tasks.scene[n.task],
            make_pose(n.position, n.yaw),
            n.origin,
            cfg.camera,
            e.scene_grid,
            cfg.grid,
            cfg.render_params,
            cfg.map_params,
        )

    parts = {
        "step": (lambda e, s: e.step(s, actions[0]), (env, state)),
        "collide": (lambda e, n: e._collides(n.task, n.position, n.position + 10.0), (env, nav)),
        "render": (render_depth, (env, nav)),
        "map_update": (update, (env, nav, depth)),
        "render_and_mark": (render_and_mark, (env, nav)),
        "observe": (lambda e, n: e._observe(n, refresh[0]), (env, nav)),
        "crops": (lambda e, n: e._obs(n), (env, nav)),
    }
    row = {"backend": backend, "map_dtype": map_dtype, "batch": batch}
    for name, (fn, args) in parts.items():
        run = jax.jit(jax.vmap(fn, in_axes=(None,) + (0,) * (len(args) - 1)))
        timing, _ = time_steps(lambda _, run=run, args=args: run(*args), None, repeats)
        row[f"{name}_ms"] = timing.median_s * 1e3
    row["map_state_bytes"] = sum(x.nbytes for x in jax.tree.leaves(nav.maps))
    return row


def main() -> None:
    on_cpu = jax.devices()[0].platform == "cpu"
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument(
        "--batches", type=int, nargs="+", default=[64] if on_cpu else [64, 1024, 4096]
    )
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    parser.add_argument(
        "--map-dtypes",
        nargs="+",
        default=["float32"],
        choices=maps.STORAGE_DTYPES,
        help="storage of the maps (EnvConfig.map_dtype), one row each",
    )
    parser.add_argument("--steps", type=int, default=10 if on_cpu else 50)
    parser.add_argument("--repeats", type=int, default=3 if on_cpu else 5)
    parser.add_argument("--dataset", type=Path, default=None, help="default: build one")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument(
        "--breakdown", action="store_true", help="also time the step's parts and the bandwidth"
    )
    args = parser.parse_args()

    if args.dataset is None:
        args.dataset = Path(tempfile.mkdtemp()) / "dataset"
    # Scenes and tasks only: the benchmark feeds random offline maps of its own.
    dataset = load_split(
        args.dataset, "train", EnvConfig(attraction="online"), build=True, log=print
    ).dataset
    rows = []
    cases = [(b, k, d) for b in args.batches for k in args.backends for d in args.map_dtypes]
    for batch, backend, map_dtype in cases:
        try:
            rows.append(bench(dataset, batch, backend, args.steps, args.repeats, map_dtype))
        except Exception as error:  # noqa: BLE001 - an OOM is a result too
            rows.append(
                {
                    "backend": backend,
                    "map_dtype": map_dtype,
                    "batch": batch,
                    "error": f"{type(error).__name__}: {str(error)[:200]}",
                }
            )
        print(json.dumps(rows[-1]), flush=True)
    parts = []
    if args.breakdown:
        for batch, backend, map_dtype in cases:
            parts.append(breakdown(dataset, batch, backend, args.repeats, map_dtype))
            print(json.dumps(parts[-1]), flush=True)
    config = EnvConfig()
    result = provenance(
        config,
        camera=[config.camera.width, config.camera.height],
        map=list(config.grid.shape),
        scene=list(dataset.labels.shape[1:]),
        rows=rows,
        **({"breakdown": parts, "copy_bandwidth": copy_bandwidth()} if args.breakdown else {}),
    )
    out = args.out or result_path("env")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\n{result['device']}  jax {result['jax_version']}  -> {out}")
    print(
        f"{'backend':8} {'maps':9} {'batch':>6} {'compile s':>9} {'ms/step':>9} {'env-steps/s':>12}"
    )
    for r in rows:
        if "error" in r:
            print(f"{r['backend']:8} {r['map_dtype']:9} {r['batch']:>6} {r['error'][:70]}")
            continue
        print(
            f"{r['backend']:8} {r['map_dtype']:9} {r['batch']:>6} {r['compile_plus_first_s']:9.1f} "
            f"{r['median_s'] / r['steps_per_call'] * 1e3:9.2f} {r['env_steps_per_s']:12.0f}"
        )
    for part in parts:
        print(
            "  ".join(
                f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in part.items()
            )
        )
    if args.breakdown:
        print(f"copy bandwidth {result['copy_bandwidth']['gb_per_s']:.0f} GB/s")


if __name__ == "__main__":
    main()
