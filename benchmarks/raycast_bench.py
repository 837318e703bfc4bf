"""Throughput of `apex_jax.core.maps.update` (ray casting + the three map updates) per backend,
against the vectorised NumPy update a user would write instead.

For each batch size and depth size on the default 40 x 40 x 10 map: env-updates/s, rays/s and
voxel-steps/s of the jitted batched update (offline-attraction mode, as in training), compile
time separately, median of repeats, each update fed the maps of the previous one. In the same
run, `numpy_ray_sampling_update` (the ray-sampling scheme of the APEX authors' code,
re-implemented here) updates one frame of each depth size, the same frame as the batch-1 rows,
and the headline is maps.update's speed as a multiple of it. Also measures the device's copy
bandwidth, to compare with the bytes the update moves.

    python -m benchmarks.raycast_bench                      # CPU-sized defaults
    python -m benchmarks.raycast_bench --batches 1 64 1024 4096 --sizes 64 256   # on a GPU

Writes runs/benchmarks/raycast-<device>.json (or --out) and prints a table last.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core import geometry, maps
from apex_jax.core.config import doc_summary
from apex_jax.core.raycast import BACKENDS, max_traversal_steps, walk_voxels
from apex_jax.experiments.benchmarking import provenance, result_path, time_steps

# Measured earlier on this project's 2-core CPU and not rerun by this benchmark (the authors'
# code and OctoMap are not dependencies of this repo).
RECORDED = (
    "Recorded earlier on this project's 2-core CPU, not rerun here: the authors' own "
    "NumPy update 97 ms per 64x64 frame and 1.7 s per 256x256 frame; OctoMap (C++ "
    "insertPointCloud), 4096 rays of 5-50 m: 53 ms at 1 m voxels, 3.3 ms at 5 m voxels."
)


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
    timing, _ = time_steps(jax.jit(lambda a: a + 1.0), x, repeats)
    return 2 * x.nbytes / timing.median_s / 1e9


def listed_voxels(depth, pose, camera, grid, params) -> float:
    """Mean voxels listed per ray (the useful DDA steps) for the first frame of a batch."""
    rays = (
        geometry.pixel_rays(camera)
        @ geometry.body_to_world_rotation(jax.tree.map(lambda x: x[0], pose)).T
    )
    hit, no_return = geometry.valid_depth(depth[0], camera)
    reach = jnp.minimum(
        jnp.where(hit, depth[0], camera.max_depth),
        params.max_range / jnp.linalg.norm(rays, axis=-1),
    )
    ends = jnp.where(
        (hit | no_return)[..., None], pose.position[0] + reach[..., None] * rays, jnp.nan
    )
    steps = max_traversal_steps(grid, params.max_range)
    flat = walk_voxels(jnp.broadcast_to(pose.position[0], ends.shape), ends, grid, steps)
    return float(jnp.mean(jnp.sum(flat < grid.num_voxels, axis=0)))


def bench_update(batch, side, backend, repeats, grid, key):
    """One row: the jitted update of `batch` frames of side x side depth, maps threaded through."""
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
    timing, (new_state, info) = time_steps(
        lambda out: step(out[0], depth, pose, offline), (state, None), repeats
    )
    if batch == 1:
        depth, pose = depth[None], jax.tree.map(lambda x: x[None], pose)
    rays = batch * side * side
    steps = max_traversal_steps(grid, params.max_range)
    return {
        "backend": backend,
        "batch": batch,
        "depth": [side, side],
        "rays_per_update": rays,
        "step_bound": steps,
        "listed_voxels_per_ray": listed_voxels(depth, pose, camera, grid, params),
        "compile_s": timing.compile_s,
        "median_s": timing.median_s,
        "repeats": repeats,
        "env_updates_per_s": batch / timing.median_s,
        "rays_per_s": rays / timing.median_s,
        "voxel_steps_per_s": rays * steps / timing.median_s,
    }, (info.visible, new_state)


def numpy_ray_sampling_update(
    expl: np.ndarray,
    obst: np.ndarray,
    depth: np.ndarray,
    position: np.ndarray,
    rotation: np.ndarray,
    body_rays: np.ndarray,
    camera: geometry.Camera,
    grid: geometry.GridSpec,
    spacing: float = 2.5,
    max_range: float = 50.0,
    gain: float = 10.0,
    decay: float = 3.0 / 50.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Fold one depth frame into the exploration and obstacle maps by sampling points along the
    rays, vectorised over rays in NumPy: the ray-sampling scheme of the APEX authors' code,
    re-implemented here (not their code), as the baseline a NumPy user would pick.

    Points every `spacing` metres along each pixel ray, up to the surface (or `max_range` for a
    pixel with no return, NaN pixels cast nothing), are binned into voxels; every voxel sampled
    gains gain * exp(-decay * d) once, d being the distance of its nearest sample, and the voxel
    of every depth point becomes an obstacle. Unlike `maps.update` it can miss voxels a ray only
    clips between two samples, and it updates no attraction map. depth f32[H, W] is planar;
    body_rays f32[H, W, 3] is `geometry.pixel_rays(camera)`, rotation f32[3, 3] body -> world.
    Updates expl f32[X, Y, Z] and obst bool[X, Y, Z] in place and returns them.
    """
    rays = body_rays.reshape(-1, 3) @ rotation.T
    depth = depth.ravel()
    norm = np.linalg.norm(rays, axis=1)
    finite = np.isfinite(depth)
    hit = finite & (depth > 0) & (depth < camera.max_depth)
    no_return = finite & (depth >= camera.max_depth)
    reach = np.minimum(np.where(hit, depth * norm, np.where(no_return, max_range, 0.0)), max_range)
    distances = spacing * np.arange(1, int(max_range / spacing) + 1)
    samples = position + distances[:, None, None] * (rays / norm[:, None])  # [samples, rays, 3]
    flat, inside = _flat_voxels(samples, grid)
    taken = inside & (distances[:, None] <= reach)
    # Distance-major order: np.unique's first occurrence of a voxel is its nearest sample.
    voxels, first = np.unique(flat[taken], return_index=True)
    nearest = np.broadcast_to(distances[:, None], taken.shape)[taken][first]
    expl.reshape(-1)[voxels] += gain * np.exp(-decay * nearest)
    points, on_grid = _flat_voxels(position + depth[hit, None] * rays[hit], grid)
    obst.reshape(-1)[points[on_grid]] = True
    return expl, obst


def _flat_voxels(points: np.ndarray, grid: geometry.GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """Flat C-order voxel index of each point f64[..., 3] (garbage outside) and whether inside."""
    ijk = np.floor((points - np.asarray(grid.origin)) / grid.voxel_size).astype(np.int64)
    inside = np.all((ijk >= 0) & (ijk < np.asarray(grid.shape)), axis=-1)
    _, ny, nz = grid.shape
    return (ijk[..., 0] * ny + ijk[..., 1]) * nz + ijk[..., 2], inside


def bench_numpy(side: int, repeats: int, grid: geometry.GridSpec, key) -> dict:
    """Seconds per frame of `numpy_ray_sampling_update` on the batch-1 rows' side x side frame,
    the maps threaded from call to call as in flight."""
    camera = geometry.Camera(width=side, height=side)
    depth, pose = random_frames(key, 1, side, camera, grid)
    pose = jax.tree.map(lambda x: x[0], pose)
    frame = (
        np.asarray(depth[0], np.float64),
        np.asarray(pose.position, np.float64),
        np.asarray(geometry.body_to_world_rotation(pose), np.float64),
        np.asarray(geometry.pixel_rays(camera), np.float64),
    )
    empty = (np.zeros(grid.shape, np.float32), np.zeros(grid.shape, bool))
    timing, _ = time_steps(
        lambda m: numpy_ray_sampling_update(*m, *frame, camera, grid), empty, repeats
    )
    return {
        "depth": [side, side],
        "first_call_s": timing.compile_s,
        "median_s": timing.median_s,
        "repeats": repeats,
    }


def main() -> None:
    on_cpu = jax.devices()[0].platform == "cpu"
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument(
        "--batches", type=int, nargs="+", default=[1, 64] if on_cpu else [1, 64, 1024, 4096]
    )
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument(
        "--max-rays",
        type=int,
        default=2**20 if on_cpu else 2**28,
        help="skip configurations casting more rays than this per update",
    )
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    grid = geometry.GridSpec()
    key = jax.random.PRNGKey(0)
    out = args.out or result_path("raycast")
    out.parent.mkdir(parents=True, exist_ok=True)
    result = provenance(
        grid,
        grid=list(grid.shape),
        voxel_size=grid.voxel_size,
        mode="offline attraction (training)",
        copy_bandwidth_GBps=copy_bandwidth(64 if on_cpu else 2048, args.repeats),
    )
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
                    row = {
                        "backend": backend,
                        "batch": batch,
                        "depth": [side, side],
                        "error": f"{type(error).__name__}: {str(error)[:200]}",
                    }
                rows.append(row)
                print(json.dumps(row), flush=True)
                out.write_text(json.dumps(result, indent=2) + "\n")  # partial results survive
            if len(outputs) > 1:  # the fast backends must compute the same maps on this device
                rows[-1]["same_result_as_" + args.backends[0]] = all(
                    bool(jnp.array_equal(a, b))
                    for a, b in zip(
                        jax.tree.leaves(outputs[0]), jax.tree.leaves(outputs[-1]), strict=True
                    )
                )
            del outputs

    baseline = result["numpy_ray_sampling"] = [
        bench_numpy(side, args.repeats, grid, key) for side in args.sizes
    ]
    speedup = result["speedup_vs_numpy_ray_sampling"] = {
        f"{b['depth'][0]}x{b['depth'][1]}": {
            r["backend"]: b["median_s"] / r["median_s"]
            for r in rows
            if r["batch"] == 1 and r["depth"] == b["depth"] and "median_s" in r
        }
        for b in baseline
    }
    out.write_text(json.dumps(result, indent=2) + "\n")

    print(
        f"\n{result['device']}  jax {result['jax_version']}  "
        f"copy {result['copy_bandwidth_GBps']:.0f} GB/s  -> {out}"
    )
    print(
        f"{'backend':8} {'batch':>6} {'depth':>8} {'compile s':>9} {'ms/update':>10} "
        f"{'env-upd/s':>11} {'Grays/s':>8} {'Gvox-steps/s':>12}"
    )
    for r in rows:
        label = f"{r['backend']:8} {r['batch']:>6} {r['depth'][0]:>4}x{r['depth'][1]:<3}"
        if "error" in r:
            print(f"{label} {r['error'][:60]}")
            continue
        agree = {True: "  same maps", False: "  MAPS DIFFER"}.get(
            next((v for k, v in r.items() if k.startswith("same_result")), None), ""
        )
        print(
            f"{label} {r['compile_s']:9.2f} {r['median_s'] * 1e3:10.3f} "
            f"{r['env_updates_per_s']:11.0f} {r['rays_per_s'] / 1e9:8.3f} "
            f"{r['voxel_steps_per_s'] / 1e9:12.2f}{agree}"
        )
    print("\nmaps.update (1 frame) vs the vectorised NumPy ray-sampling update, same frame:")
    for b in baseline:
        size = f"{b['depth'][0]}x{b['depth'][1]}"
        print(
            f"  {size:>7}: NumPy {b['median_s'] * 1e3:.1f} ms; maps.update "
            + (
                ", ".join(f"{name} {ratio:.1f}x faster" for name, ratio in speedup[size].items())
                or "not run at batch 1"
            )
        )
    print(RECORDED)


if __name__ == "__main__":
    main()
