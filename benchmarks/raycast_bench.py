"""Throughput of `apex_jax.core.maps.update` (ray casting + the three map updates) per backend.

For each batch size and depth size on the default 40 x 40 x 10 map: env-updates/s, rays/s and
voxel-steps/s of the jitted batched update (offline-attraction mode, as in training), compile
time separately, median of repeats. In the same run, the loop-by-loop NumPy reference
(`tests/reference.py`) updates one 64 x 64 frame, and the ratio is printed. Also measures the
device's copy bandwidth, to compare with the bytes the update moves.

    python benchmarks/raycast_bench.py                      # CPU-sized defaults
    python benchmarks/raycast_bench.py --batches 1 64 1024 4096 --sizes 64 256   # on a GPU

Writes benchmarks/results/raycast-<device>.json (or --out) and prints a table last.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apex_jax.core import geometry, maps  # noqa: E402
from apex_jax.core.raycast import max_traversal_steps, walk_voxels  # noqa: E402
from benchmarks.common import result_path, time_call  # noqa: E402
from tests import reference  # noqa: E402


def device_name() -> str:
    return jax.devices()[0].device_kind


def random_frames(key, batch: int, side: int, camera: geometry.Camera, grid: geometry.GridSpec):
    """Depth frames and poses typical of flight: surfaces 5-80 m away, 10 % of pixels with no
    return, 2 % invalid (NaN), cameras anywhere in the middle of the map, any heading."""
    k_depth, k_kind, k_pos, k_yaw = jax.random.split(key, 4)
    depth = jax.random.uniform(k_depth, (batch, side, side), minval=5.0, maxval=80.0)
    kind = jax.random.uniform(k_kind, (batch, side, side))
    depth = jnp.where(kind < 0.10, camera.max_depth + 1.0, depth)
    depth = jnp.where(kind > 0.98, jnp.nan, depth)
    half = 0.3 * jnp.asarray(grid.extent)
    position = jax.random.uniform(k_pos, (batch, 3), minval=-half, maxval=half)
    yaw = jax.random.uniform(k_yaw, (batch,), minval=-np.pi, maxval=np.pi)
    return depth, geometry.make_pose(position, yaw, jnp.zeros(batch))


def copy_bandwidth(megabytes: int, repeats: int) -> float:
    """Measured device bandwidth in GB/s: bytes read + written by a large array copy."""
    x = jnp.ones((megabytes * 2**20 // 4,), jnp.float32)
    copy = jax.jit(lambda a: a + 1.0)
    _, seconds = time_call(copy, (x,), repeats)
    return 2 * x.nbytes / seconds / 1e9


def listed_voxels(depth, pose, camera, grid, params) -> float:
    """Mean voxels listed per ray (the useful DDA steps) for the first frame of a batch."""
    rays = geometry.pixel_rays(camera) @ geometry.body_to_world_rotation(
        jax.tree.map(lambda x: x[0], pose)).T
    hit, no_return = geometry.valid_depth(depth[0], camera)
    reach = jnp.minimum(jnp.where(hit, depth[0], camera.max_depth),
                        params.max_range / jnp.linalg.norm(rays, axis=-1))
    ends = jnp.where((hit | no_return)[..., None], pose.position[0] + reach[..., None] * rays,
                     jnp.nan)
    steps = max_traversal_steps(grid, params.max_range)
    flat = walk_voxels(jnp.broadcast_to(pose.position[0], ends.shape), ends, grid, steps)
    return float(jnp.mean(jnp.sum(flat < grid.num_voxels, axis=0)))


def bench_update(batch, side, backend, repeats, grid, key):
    camera = geometry.Camera(width=side, height=side)
    params = maps.MapParams(backend=backend)
    depth, pose = random_frames(key, batch, side, camera, grid)
    state = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), maps.init(grid))
    offline = jax.random.uniform(key, (batch, *grid.shape))
    if batch == 1:  # one frame through the unbatched entry point
        state, depth, pose, offline = jax.tree.map(lambda x: x[0], (state, depth, pose, offline))
        update = maps.update
    else:
        update = maps.update_batch
    step = jax.jit(lambda s, d, p, o: update(s, d, p, camera, grid, params, offline_attr=o))
    compile_s, median_s = time_call(step, (state, depth, pose, offline), repeats)
    new_state, info = step(state, depth, pose, offline)
    if batch == 1:
        depth, pose = depth[None], jax.tree.map(lambda x: x[None], pose)
    rays = batch * side * side
    steps = max_traversal_steps(grid, params.max_range)
    return {
        "backend": backend, "batch": batch, "depth": [side, side], "rays_per_update": rays,
        "step_bound": steps, "listed_voxels_per_ray": listed_voxels(depth, pose, camera, grid,
                                                                     params),
        "compile_s": compile_s, "median_s": median_s, "repeats": repeats,
        "env_updates_per_s": batch / median_s, "rays_per_s": rays / median_s,
        "voxel_steps_per_s": rays * steps / median_s,
    }, (info.visible, new_state)


def bench_reference(grid, key) -> float:
    """Seconds for the loop-by-loop NumPy reference to update one 64 x 64 frame."""
    camera = geometry.Camera()
    depth, pose = random_frames(key, 1, 64, camera, grid)
    empty = {name: np.asarray(x) for name, x in maps.init(grid)._asdict().items()}
    start = time.perf_counter()
    reference.map_update(empty, np.asarray(depth[0]), np.asarray(pose.position[0]),
                         float(pose.yaw[0]), 0.0, camera, grid, maps.MapParams(),
                         offline_attr=np.ones(grid.shape))
    return time.perf_counter() - start


def main() -> None:
    on_cpu = jax.devices()[0].platform == "cpu"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64] if on_cpu
                        else [1, 64, 1024, 4096])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 256] if not on_cpu else [64])
    parser.add_argument("--backends", nargs="+", default=["jax", "warp"])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--max-rays", type=int, default=2**28,
                        help="skip configurations casting more rays than this per update")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    grid = geometry.GridSpec()
    key = jax.random.PRNGKey(0)
    out = args.out or result_path("raycast")
    out.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "device": device_name(), "platform": jax.devices()[0].platform,
        "jax_version": jax.__version__, "python": platform.python_version(),
        "command": " ".join(["python", *sys.argv]), "grid": list(grid.shape),
        "voxel_size": grid.voxel_size, "mode": "offline attraction (training)",
        "copy_bandwidth_GBps": copy_bandwidth(64 if on_cpu else 2048, args.repeats),
    }
    rows = result["rows"] = []
    for side in args.sizes:
        for batch in args.batches:
            if batch * side * side > args.max_rays:
                continue
            outputs = []
            for backend in args.backends:
                try:
                    row, output = bench_update(batch, side, backend, args.repeats, grid, key)
                    outputs.append(output)
                except Exception as error:  # noqa: BLE001 - an OOM or missing backend is a result
                    row = {"backend": backend, "batch": batch, "depth": [side, side],
                           "error": f"{type(error).__name__}: {str(error)[:200]}"}
                rows.append(row)
                print(json.dumps(row), flush=True)
                out.write_text(json.dumps(result, indent=2) + "\n")  # partial results survive
            if len(outputs) > 1:  # the fast backends must compute the same maps on this device
                rows[-1]["same_result_as_" + args.backends[0]] = all(
                    bool(jnp.array_equal(a, b))
                    for a, b in zip(jax.tree.leaves(outputs[0]), jax.tree.leaves(outputs[-1]),
                                    strict=True))
            del outputs

    reference_s = bench_reference(grid, key)
    single = [r for r in rows if r.get("batch") == 1 and r["depth"] == [64, 64] and "median_s" in r]
    result["reference_numpy_s_per_64x64_frame"] = reference_s
    result["speedup_vs_reference"] = {r["backend"]: reference_s / r["median_s"] for r in single}
    out.write_text(json.dumps(result, indent=2) + "\n")

    print(f"\n{result['device']}  jax {result['jax_version']}  "
          f"copy {result['copy_bandwidth_GBps']:.0f} GB/s  -> {out}")
    print(f"NumPy loop reference: {reference_s * 1e3:.0f} ms per 64x64 frame; speedup "
          + ", ".join(f"{b} {s:.0f}x" for b, s in result["speedup_vs_reference"].items()))
    print(f"{'backend':8} {'batch':>6} {'depth':>8} {'compile s':>9} {'ms/update':>10} "
          f"{'env-upd/s':>11} {'Grays/s':>8} {'Gvox-steps/s':>12}")
    for r in rows:
        label = f"{r['backend']:8} {r['batch']:>6} {r['depth'][0]:>4}x{r['depth'][1]:<3}"
        if "error" in r:
            print(f"{label} {r['error'][:60]}")
            continue
        agree = {True: "  same maps", False: "  MAPS DIFFER"}.get(
            next((v for k, v in r.items() if k.startswith("same_result")), None), "")
        print(f"{label} {r['compile_s']:9.2f} {r['median_s'] * 1e3:10.3f} "
              f"{r['env_updates_per_s']:11.0f} {r['rays_per_s'] / 1e9:8.3f} "
              f"{r['voxel_steps_per_s'] / 1e9:12.2f}{agree}")


if __name__ == "__main__":
    main()
