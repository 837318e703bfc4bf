"""The difficulty report of a dataset: how far, how hidden, how ambiguous, and what policies that
know nothing score (`python -m apex_jax.cli.tasks stats DIR`).

Per split: the start-to-goal Euclidean and geodesic distance distributions, the certified route
lengths (APEX actions, `sim.tasks`), the goal's pixels at the start rendered at the dataset's
evaluation camera (`TaskConfig.view_camera`; the start frame and the four headings of a full
turn: both must be 0), distractors per
task (other instances of the goal's category in the scene), the goal categories, and the SR of
the methods that know nothing of the goal (`agent.methods`, `Method.knows_nothing`: the paper's
random agent, a policy that never moves, straight flight, the obstacle-avoiding random walk)
and of the oracle that flies the certified route and grounds with the same detector (the suite
is solvable when it succeeds), flown by the evaluation runner with the evaluation cameras.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.agent import methods
from apex_jax.core.geometry import Camera, make_pose
from apex_jax.core.raycast import DEFAULT_BACKEND
from apex_jax.experiments import evaluation, metrics
from apex_jax.sim import render, visibility
from apex_jax.sim.env import AerialObjectNav, EnvConfig
from apex_jax.sim.perception.detector import DetectorParams, detect, suite_detector
from apex_jax.sim.scenes import CLASSES, grid
from apex_jax.sim.tasks import Dataset, is_clear

__all__ = [
    "confirming_range",
    "distractors_in_map",
    "flown_methods",
    "main",
    "render_text",
    "report",
    "start_pixels",
]


def flown_methods() -> tuple[str, ...]:
    """The methods the report flies: the registered rules that know nothing of the goal
    (`Method.knows_nothing`, in registration order), and the oracle."""
    blind = (name for name, method in methods.METHODS.items() if method.knows_nothing)
    return (*blind, "oracle")


CONFIRM_RINGS = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0, 70.0)
"""Horizontal distances (m) from the goal at which `confirming_range` looks for it."""
CONFIRM_AZIMUTHS = 8


def confirming_range(
    dataset: Dataset,
    split: str,
    camera: Camera,
    detector: DetectorParams,
    params: render.RenderParams,
) -> np.ndarray:
    """f32[T]: per task, the farthest of `CONFIRM_RINGS` (m, horizontal) at which the noise-free
    detector (`sim.perception.detector.detect` without keys, under the dataset's box rule:
    `sim.perception.detector.suite_detector`) accepts the goal instance in a `camera`
    frame taken from a clear pose at the start's height, facing the goal, from one of
    `CONFIRM_AZIMUTHS` directions; 0 where no ring does. What the goal's size and the
    detector's box and range terms allow, occlusion included: the grounding module cannot
    confirm the goal from farther."""
    tasks = dataset.tasks(split)
    accel = render.build_accel(dataset.labels)
    scene_grid = grid(dataset.spec)
    tables = dataset.colour_tables
    angles = np.arange(CONFIRM_AZIMUTHS) * 2 * math.pi / CONFIRM_AZIMUTHS
    rings = np.asarray(CONFIRM_RINGS)
    offsets = np.stack(
        [np.outer(rings, np.cos(angles)), np.outer(rings, np.sin(angles))], -1
    ).reshape(-1, 2)
    radius = dataset.config.drone_radius
    detector = suite_detector(detector, dataset.config.confirm_box)

    @jax.jit
    def accepted(labels, accel, instances, table, scene, positions, yaws, target, colour, value):
        depth, label, inst = render.render_batch(
            labels,
            accel,
            jnp.full(yaws.shape, scene, jnp.int32),
            make_pose(positions, yaws),
            camera,
            scene_grid,
            params,
            instances,
        )
        found = jax.vmap(
            lambda d, lab, i, p, y: detect(
                lab, i, d, table, target, colour, make_pose(p, y), camera, None, detector
            )
        )(depth, label, inst, positions, yaws)
        return found.found & (found.class_id == target) & (found.instance == value)

    stack = jnp.asarray(dataset.labels), jnp.asarray(accel), jnp.asarray(dataset.instances)
    out = np.zeros(tasks.num_tasks, np.float32)
    for t in range(tasks.num_tasks):
        scene = int(tasks.scene[t])
        goal = tasks.goal[t].astype(np.float64)
        positions = np.empty((len(offsets), 3))
        positions[:, :2] = goal[:2] + offsets
        positions[:, 2] = tasks.start[t, 2]
        clear = np.array(
            [is_clear(dataset.labels[scene], dataset.spec.voxel_size, p, radius) for p in positions]
        )
        yaws = np.arctan2(goal[1] - positions[:, 1], goal[0] - positions[:, 0])
        hit = np.asarray(
            accepted(
                *stack,
                jnp.asarray(tables[scene]),
                scene,
                jnp.asarray(positions, jnp.float32),
                jnp.asarray(yaws, jnp.float32),
                int(tasks.target[t]),
                int(tasks.colour[t]),
                int(tasks.instance[t]),
            )
        )
        ok = (hit & clear).reshape(len(rings), CONFIRM_AZIMUTHS).any(axis=1)
        out[t] = rings[ok].max() if ok.any() else 0.0
    return out


def _quantiles(x) -> dict[str, float]:
    x = np.asarray(x, np.float64)
    q = np.quantile(x, [0.0, 0.25, 0.5, 0.75, 1.0])
    return dict(zip(("min", "p25", "median", "p75", "max"), (float(v) for v in q), strict=True))


def start_pixels(dataset: Dataset, split: str, camera, params: render.RenderParams) -> np.ndarray:
    """i32[T, 4]: the goal's pixels in the four headings at each task's start (heading 0 = the
    start yaw), rendered with `camera`."""
    tasks = dataset.tasks(split)
    accel = render.build_accel(dataset.labels)
    out = np.zeros((tasks.num_tasks, 4), np.int32)
    for i in range(tasks.num_tasks):
        yaws = float(tasks.yaw[i]) + np.arange(4) * math.pi / 2
        out[i] = np.asarray(
            visibility.instance_pixels(
                dataset.labels,
                accel,
                dataset.instances,
                int(tasks.scene[i]),
                np.tile(tasks.start[i], (4, 1)),
                yaws,
                int(tasks.target[i]),
                int(tasks.instance[i]),
                camera,
                grid(dataset.spec),
                params,
            )
        )
    return out


def distractors_in_map(dataset: Dataset, split: str) -> np.ndarray:
    """i32[T]: per task, the other instances of the goal's category inside the episode's map
    region (the map grid's horizontal extent centred on the start)."""
    tasks = dataset.tasks(split)
    half = np.array(dataset.config.map_extent[:2]) / 2
    out = np.zeros(tasks.num_tasks, np.int32)
    for t in range(tasks.num_tasks):
        centres = dataset.objects[int(tasks.scene[t])][CLASSES[int(tasks.target[t])]][:, :2]
        inside = np.all(np.abs(centres - tasks.start[t, :2]) <= half, axis=1)
        out[t] = int(inside.sum()) - 1
    return out


def report(
    dataset: Dataset,
    config: evaluation.EvalConfig = evaluation.EvalConfig(),
    backend: str = DEFAULT_BACKEND,
    seeds: int = 1,
    batch: int = 40,
    splits: tuple[str, ...] = ("train", "eval"),
) -> dict:
    """The report as a JSON-ready dict: {split: {statistics..., "SR": {method: (mean, lo, hi)}}}
    (module docstring) for each of `splits`; SR over `seeds` evaluation seeds with 95 %
    bootstrap intervals."""
    out = {
        "eval_config": {
            "max_steps": config.max_steps,
            "camera": dataclasses.asdict(config.camera),
            "detector_camera": config.detector_camera
            and dataclasses.asdict(config.detector_camera),
        },
        "device": jax.devices()[0].device_kind,
        "jax_version": jax.__version__,
    }
    params = render.RenderParams(backend=backend)
    for split in splits:
        tasks = dataset.tasks(split)
        pixels = start_pixels(dataset, split, dataset.config.view_camera, params)
        names, counts = np.unique([CLASSES[t] for t in tasks.target], return_counts=True)
        detector_camera = config.detector_camera or config.camera
        confirm = confirming_range(dataset, split, detector_camera, config.detector, params)
        ratio = tasks.euclidean / np.maximum(confirm, 1e-6)
        stats = {
            "tasks": tasks.num_tasks,
            "seen": int(tasks.seen.sum()),
            "euclidean_m": _quantiles(tasks.euclidean),
            "geodesic_m": _quantiles(tasks.geodesic),
            "route_actions": _quantiles(tasks.route_length),
            "goal_pixels_in_start_frame": int(pixels[:, 0].sum()),
            "tasks_goal_in_start_frame": int((pixels[:, 0] > 0).sum()),
            "tasks_goal_in_any_start_heading": int((pixels > 0).any(axis=1).sum()),
            "distractors": _quantiles(tasks.distractors),
            "distractors_in_map_region": _quantiles(distractors_in_map(dataset, split)),
            "confirming_range_m": _quantiles(confirm),
            "tasks_never_confirmed": int((confirm == 0).sum()),
            "start_over_confirming_range": _quantiles(ratio[confirm > 0])
            if np.any(confirm > 0)
            else None,
            "categories": {str(n): int(c) for n, c in zip(names, counts, strict=True)},
        }
        env = AerialObjectNav(
            dataset, split, evaluation.eval_env_config(config, EnvConfig(backend=backend))
        )
        indices = np.arange(env.num_tasks)
        stats["SR"] = {}
        for name in flown_methods():
            act, grounding = methods.actor(name, env)
            run = dataclasses.replace(config, grounding=grounding)
            records = [
                evaluation.evaluate(env, act, indices, jax.random.PRNGKey(seed), run, batch)[0]
                for seed in range(seeds)
            ]
            summary = metrics.summarize_seeds(records, np.asarray(tasks.seen))["overall"]
            stats["SR"][name] = summary["SR"]
        out[split] = stats
    return out


def render_text(result: dict) -> str:
    """The report as text: one block per split."""
    cam = result["eval_config"]["camera"]
    det = result["eval_config"]["detector_camera"]
    lines = [
        f"cameras: {cam['width']} x {cam['height']} mapping, "
        + (f"{det['width']} x {det['height']} grounding" if det else "same for grounding")
        + f"; {result['eval_config']['max_steps']} decisions; {result['device']}, "
        f"jax {result['jax_version']}"
    ]
    for split in (name for name in ("train", "eval") if name in result):
        s = result[split]
        lines.append(f"\n[{split}] {s['tasks']} tasks ({s['seen']} in training scenes)")
        for key in (
            "euclidean_m",
            "geodesic_m",
            "route_actions",
            "distractors",
            "distractors_in_map_region",
            "confirming_range_m",
            "start_over_confirming_range",
        ):
            q = s.get(key)
            if q is None:
                continue
            lines.append(
                f"  {key:27s} min {q['min']:6.1f}  p25 {q['p25']:6.1f}  median "
                f"{q['median']:6.1f}  p75 {q['p75']:6.1f}  max {q['max']:6.1f}"
            )
        lines.append(
            f"  goal visible at the start: {s['tasks_goal_in_start_frame']} tasks in the "
            f"start frame, {s['tasks_goal_in_any_start_heading']} in any heading"
        )
        lines.append(f"  goal never confirmed from the rings: {s['tasks_never_confirmed']} tasks")
        lines.append(
            "  goal categories: " + ", ".join(f"{k} {v}" for k, v in s["categories"].items())
        )
        for name, (mean, low, high) in s["SR"].items():
            lines.append(f"  SR {name:7s} {mean:6.2f} %  [{low:.2f}, {high:.2f}]")
    return "\n".join(lines)


def main(
    dataset: Dataset,
    dataset_dir,
    out: str | None,
    backend: str = DEFAULT_BACKEND,
    config: evaluation.EvalConfig = evaluation.EvalConfig(),
    seeds: int = 1,
    splits: tuple[str, ...] = ("train", "eval"),
) -> str:
    """Compute the report of `dataset` (read from dataset_dir), write it to `out` as JSON (with
    the text beside it as .txt) when given, and return the text."""
    result = {
        "dataset": str(dataset_dir),
        **report(dataset, config, backend, seeds, splits=tuple(splits)),
    }
    text = render_text(result)
    if out:
        path = Path(out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n")
        path.with_suffix(".txt").write_text(text + "\n")
    return text
