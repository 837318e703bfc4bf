"""APEX's train / eval splits and the dataset directory (`build_dataset`, `save_dataset`,
`load_dataset`)."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import multiprocessing
import os
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from apex_jax.core.config import from_dict
from apex_jax.sim import motion, render
from apex_jax.sim.geodesic import GeodesicOracle
from apex_jax.sim.scenes import (
    CLASSES,
    COLOURS,
    STYLES,
    TARGETS,
    Scene,
    SceneSpec,
    build_scene,
    colour_table,
)
from apex_jax.sim.tasks.episodes import (
    _TARGET_IDS,
    DEFAULT_SPEC,
    FORMAT_VERSION,
    Task,
    TaskBatch,
    TaskConfig,
    stack_tasks,
    unstack_tasks,
)
from apex_jax.sim.tasks.sampling import geodesic_ceiling, sample_tasks, scene_stack

__all__ = [
    "build_dataset",
    "Dataset",
    "grid_digest",
    "leaks",
    "load_dataset",
    "make_dataset",
    "save_dataset",
    "scene_dataset",
    "scene_seed",
    "SplitSizes",
]


@dataclasses.dataclass(frozen=True)
class SplitSizes:
    """How many scenes and tasks each split has; the defaults are APEX's (paper sec. 4): 9
    training scenes, an evaluation suite of 10 tasks in each of 9 seen and 3 unseen scenes.

    num_train_scenes: scenes of the training split. tasks_per_train_scene: training tasks in
    each. num_unseen_scenes: held-out scenes, evaluation only. tasks_per_eval_scene: evaluation
    tasks in each evaluation scene. num_seen_eval_scenes: training scenes the evaluation suite
    covers too (None: all of them, at most 9).
    """

    num_train_scenes: int = 9
    tasks_per_train_scene: int = 4
    num_unseen_scenes: int = 3
    tasks_per_eval_scene: int = 10
    num_seen_eval_scenes: int | None = None


_MAX_SEEN_EVAL_SCENES = SplitSizes.num_train_scenes
"""APEX's seen evaluation scenes: its training scenes (`SplitSizes.num_seen_eval_scenes`)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Dataset:
    """Scenes and tasks of one dataset.

    labels, instances: uint8[S, X, Y, Z] label and instance grids (scene frame,
    `scenes.grid(spec)`). train_tasks, eval_tasks: `TaskBatch`es (indices into labels in
    `.scene`); *_descriptions: their texts. scene_styles, scene_seeds: per scene. train_scenes:
    scene indices used for training; eval_scenes: scene indices of the eval suite (seen ones
    first); objects: per scene, class name -> f32[N, 3] object centres (metres); colours: per
    scene, class name -> u8[N] colour ids. config: the task rules; seed: the dataset seed.
    """

    labels: np.ndarray
    instances: np.ndarray
    spec: SceneSpec
    train_tasks: TaskBatch
    eval_tasks: TaskBatch
    train_descriptions: tuple[str, ...]
    eval_descriptions: tuple[str, ...]
    scene_styles: tuple[str, ...]
    scene_seeds: tuple[int, ...]
    train_scenes: tuple[int, ...]
    eval_scenes: tuple[int, ...]
    objects: tuple[dict[str, np.ndarray], ...]
    colours: tuple[dict[str, np.ndarray], ...]
    config: TaskConfig
    seed: int

    @property
    def num_scenes(self) -> int:
        """S, the number of scenes."""
        return int(self.labels.shape[0])

    @property
    def unseen_scenes(self) -> tuple[int, ...]:
        """Eval scenes never used in training."""
        return tuple(i for i in self.eval_scenes if i not in self.train_scenes)

    @property
    def colour_tables(self) -> np.ndarray:
        """u8[S, C, 256]: per scene, [class id, instance value] -> colour id
        (`scenes.colour_table`)."""
        return np.stack([colour_table(c) for c in self.colours])

    def tasks(self, split: str) -> TaskBatch:
        """The `TaskBatch` of split "train" or "eval"."""
        return {"train": self.train_tasks, "eval": self.eval_tasks}[_split(split)]

    def descriptions(self, split: str) -> tuple[str, ...]:
        """The task texts of split "train" or "eval"."""
        return {"train": self.train_descriptions, "eval": self.eval_descriptions}[_split(split)]


def _split(split: str) -> str:
    if split not in ("train", "eval"):
        raise ValueError(f"split must be 'train' or 'eval', got {split!r}")
    return split


def scene_seed(seed: int, index: int) -> int:
    """Seed of scene `index` of the dataset with seed `seed`."""
    return int(np.random.SeedSequence([int(seed), 0, int(index)]).generate_state(1)[0])


UNSEEN_SEED_BASE = 1 << 20
"""With `fixed_eval`, held-out scene j has the seed of scene index UNSEEN_SEED_BASE + j: the
held-out scenes do not move when the training split grows."""


TRAIN_TRIES_PER_TASK = 400
"""With `fixed_eval`, candidate starts tried per training task asked for: a scene whose
evaluation tasks (drawn first, which the training tasks must differ from) leave few starts gives
fewer training tasks."""
EVAL_TRIES_PER_TASK = 600
"""With `fixed_eval`, candidate starts tried per evaluation task before the scene is redrawn."""
SCENE_REDRAWS = 8
REDRAW_STRIDE = 1 << 24
"""With `fixed_eval`, a scene that cannot give its evaluation tasks (or, seen, one training task
within TRAIN_TRIES_PER_TASK tries) is redrawn from the seed of index + REDRAW_STRIDE (up to
SCENE_REDRAWS draws): the outcome depends on the scene, not on the training split's size."""


class _SceneJob(NamedTuple):
    """What one scene of `make_dataset` builds: scene `index` of the dataset from `seed_index`
    (its `scene_seed` index), with `n_train` training tasks and, when `evaluated`, `n_eval`
    evaluation tasks drawn from `eval_stream`."""

    index: int
    seed_index: int
    style: str
    n_train: int
    n_eval: int
    evaluated: bool
    eval_stream: int


def _caches(scene: Scene, config: TaskConfig, params: render.RenderParams) -> dict:
    """`sample_tasks`' keyword arguments that hold a scene's search and render caches."""
    spec = scene.spec
    return {
        "geodesic": GeodesicOracle(
            scene.labels,
            spec.voxel_size,
            config.cell_size,
            geodesic_ceiling(spec, config),
            config.success_radius,
        ),
        "stack": scene_stack(scene),
        "config": config,
        "params": params,
    }


def _scene_and_caches(seed, seed_index, style, spec, config, params):
    scene = build_scene(scene_seed(seed, seed_index), style, spec)
    return scene, _caches(scene, config, params)


def _build_scene_tasks(job: _SceneJob, seed, spec, config, params, fixed_eval, train_count):
    """(scene, train tasks, eval tasks) of one `_SceneJob` (a process-pool job)."""
    seen = job.index < train_count
    if not fixed_eval:
        scene, caches = _scene_and_caches(seed, job.seed_index, job.style, spec, config, params)
        common = {"scene_index": job.index, "split": "train", "seen": seen, **caches}
        train = evals = []
        if job.n_train:
            train = sample_tasks(scene, job.n_train, [seed, 1, job.seed_index], **common)
        if job.evaluated:
            common |= {"split": "eval", "avoid": train}
            evals = sample_tasks(scene, job.n_eval, [seed, 2, job.seed_index], **common)
        return scene, train, evals
    for redraw in range(SCENE_REDRAWS):
        seed_index = job.seed_index + redraw * REDRAW_STRIDE
        scene, caches = _scene_and_caches(seed, seed_index, job.style, spec, config, params)
        common = {"scene_index": job.index, "seen": seen, **caches}
        try:
            # The evaluation suite first, so that it does not depend on the training split.
            evals = []
            if job.evaluated:
                evals = sample_tasks(
                    scene,
                    job.n_eval,
                    [seed, job.eval_stream, seed_index],
                    split="eval",
                    max_tries=EVAL_TRIES_PER_TASK * job.n_eval,
                    **common,
                )
            train_seed = [seed, 1, seed_index]
            if job.evaluated and job.n_train:  # a seen scene must host a training task
                sample_tasks(
                    scene,
                    1,
                    train_seed,
                    split="train",
                    avoid=evals,
                    max_tries=TRAIN_TRIES_PER_TASK,
                    **common,
                )
            train = []
            if job.n_train:
                # Tasks are drawn in order: the first is the one found above. Where the
                # evaluation tasks leave few starts, the scene trains on fewer than asked for;
                # a training scene with no describable goal at all is redrawn.
                train = sample_tasks(
                    scene,
                    job.n_train,
                    train_seed,
                    split="train",
                    avoid=evals,
                    max_tries=TRAIN_TRIES_PER_TASK * job.n_train,
                    at_least=0,
                    **common,
                )
        except RuntimeError:
            continue
        return scene, train, evals
    raise RuntimeError(
        f"scene {job.index} ({job.style}): no draw of {SCENE_REDRAWS} gave its tasks"
    )


def _cpu_worker() -> None:
    """A builder process computes on the CPU: on a GPU machine the card stays the parent's
    (16 processes that each took a share of it would leave none for the offline flights)."""
    os.environ["CUDA_VISIBLE_DEVICES"] = ""
    jax.config.update("jax_platforms", "cpu")


def make_dataset(
    seed: int = 0,
    num_train_scenes: int = SplitSizes.num_train_scenes,
    tasks_per_train_scene: int = SplitSizes.tasks_per_train_scene,
    num_unseen_scenes: int = SplitSizes.num_unseen_scenes,
    tasks_per_eval_scene: int = SplitSizes.tasks_per_eval_scene,
    num_seen_eval_scenes: int | None = SplitSizes.num_seen_eval_scenes,
    spec: SceneSpec = DEFAULT_SPEC,
    config: TaskConfig = TaskConfig(),
    styles: Sequence[str] = STYLES,
    verbose: bool = False,
    params: render.RenderParams = render.RenderParams(),
    fixed_eval: bool = False,
    workers: int = 1,
) -> Dataset:
    """Generate scenes and tasks in memory (the split sizes are `SplitSizes`' fields, APEX's
    by default; module docstring).

    Scenes 0..num_train_scenes-1 are training scenes, the next num_unseen_scenes are held out.
    The eval suite covers the first num_seen_eval_scenes (None: all, at most 9) training
    scenes and the held-out ones. Scene i has style styles[i % len(styles)]. params:
    the renderer of the visibility checks (its backend; the output does not depend on it).
    fixed_eval: the evaluation suite does not depend on the training split's size: seen
    evaluation tasks are drawn before the training tasks of their scene (which then differ from
    them; a scene gives up to tasks_per_train_scene of them, `TRAIN_TRIES_PER_TASK`; a scene
    that cannot host its tasks is redrawn, `SCENE_REDRAWS`), and held-out scene j has its own
    seed (`UNSEEN_SEED_BASE`) and style styles[j % len(styles)]; False is APEX-v1's order
    (training tasks first, held-out scenes numbered after the training scenes). workers: scenes
    built in parallel processes (spawned; the result does not depend on it).
    """
    if num_train_scenes < 1 or num_unseen_scenes < 0:
        raise ValueError("need num_train_scenes >= 1 and num_unseen_scenes >= 0")
    if fixed_eval and max(num_train_scenes, num_unseen_scenes) > UNSEEN_SEED_BASE:
        raise ValueError(
            f"with fixed_eval, at most {UNSEEN_SEED_BASE} training and held-out scenes each "
            "(more would share the held-out scenes' seeds)"
        )
    if tasks_per_train_scene < 0 or tasks_per_eval_scene < 0:
        raise ValueError("need tasks_per_train_scene >= 0 and tasks_per_eval_scene >= 0")
    seen_eval = num_seen_eval_scenes
    if seen_eval is None:
        seen_eval = min(_MAX_SEEN_EVAL_SCENES, num_train_scenes)
    if not 0 <= seen_eval <= num_train_scenes:
        raise ValueError(f"num_seen_eval_scenes must be in [0, {num_train_scenes}]")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    styles = tuple(styles)
    n_scenes = num_train_scenes + num_unseen_scenes
    jobs = []
    for i in range(n_scenes):
        unseen = i - num_train_scenes
        held_out = unseen >= 0
        jobs.append(
            _SceneJob(
                index=i,
                seed_index=UNSEEN_SEED_BASE + unseen if held_out and fixed_eval else i,
                style=styles[(unseen if held_out and fixed_eval else i) % len(styles)],
                n_train=0 if held_out else tasks_per_train_scene,
                n_eval=tasks_per_eval_scene,
                evaluated=held_out or i < seen_eval,
                eval_stream=3 if held_out and fixed_eval else 2,
            )
        )
    build = functools.partial(
        _build_scene_tasks,
        seed=seed,
        spec=spec,
        config=config,
        params=params,
        fixed_eval=fixed_eval,
        train_count=num_train_scenes,
    )
    t0 = time.perf_counter()
    if workers == 1:
        results = map(build, jobs)
    else:
        pool = ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context("spawn"), initializer=_cpu_worker
        )
        results = pool.map(build, jobs)
    labels = np.empty((n_scenes, *spec.shape), np.uint8)
    instances = np.empty((n_scenes, *spec.shape), np.uint8)
    seeds, scene_styles, objects, colours = [], [], [], []
    train, evals = [], []
    try:
        for job, (scene, mine, theirs) in zip(jobs, results, strict=True):
            labels[job.index], instances[job.index] = scene.labels, scene.instance_ids
            seeds.append(scene.seed)
            scene_styles.append(job.style)
            objects.append(scene.objects)
            colours.append(scene.colours)
            train += mine
            evals += theirs
            if verbose:
                print(
                    f"scene {job.index:3d} {job.style:12s} {time.perf_counter() - t0:7.1f} s",
                    flush=True,
                )
    finally:
        if workers > 1:
            pool.shutdown(cancel_futures=True)
    eval_scenes = tuple(range(seen_eval)) + tuple(range(num_train_scenes, n_scenes))
    dataset = _dataset(
        train,
        evals,
        labels=labels,
        instances=instances,
        spec=spec,
        scene_styles=tuple(scene_styles),
        scene_seeds=tuple(seeds),
        train_scenes=tuple(range(num_train_scenes)),
        eval_scenes=eval_scenes,
        objects=tuple(objects),
        colours=tuple(colours),
        config=config,
        seed=int(seed),
    )
    found = leaks(dataset)
    if found:
        raise RuntimeError("the evaluation suite reaches training: " + "; ".join(found))
    return dataset


def grid_digest(*grids: np.ndarray) -> str:
    """A 128-bit hex digest of the bytes and shapes of `grids` (e.g. a scene's label and
    instance grids): equal grids, equal digests."""
    digest = hashlib.blake2b(digest_size=16)
    for grid in grids:
        digest.update(np.ascontiguousarray(grid).data)
        digest.update(repr((grid.shape, str(grid.dtype))).encode())
    return digest.hexdigest()


def leaks(dataset: Dataset) -> list[str]:
    """What of the evaluation suite reaches training, a line each (empty: nothing does): a
    training task in a scene that is not a training scene, a training scene with a held-out
    scene's seed or grids (a collision of seeds is a leak), or a training task with the goal of
    a seen evaluation task that starts closer to it than `TaskConfig.min_task_separation` (the
    builder's rule that keeps them distinct)."""
    found = []
    train_scenes = set(dataset.train_scenes)
    tasks, evals = dataset.train_tasks, dataset.eval_tasks
    outside = sorted(set(tasks.scene.tolist()) - train_scenes)
    if outside:
        found.append(f"training tasks in scenes {outside[:10]}, which are not training scenes")
    held_out = dataset.unseen_scenes
    seeds = {dataset.scene_seeds[i]: i for i in held_out}
    grids = {grid_digest(dataset.labels[i], dataset.instances[i]): i for i in held_out}
    for i in dataset.train_scenes:
        if dataset.scene_seeds[i] in seeds:
            found.append(
                f"training scene {i} has the seed of held-out scene {seeds[dataset.scene_seeds[i]]}"
            )
        digest = grid_digest(dataset.labels[i], dataset.instances[i])
        if digest in grids:
            found.append(f"training scene {i} has the grids of held-out scene {grids[digest]}")
    for e in range(evals.num_tasks):
        if evals.scene[e] not in train_scenes:
            continue
        same = (
            (tasks.scene == evals.scene[e])
            & (tasks.target == evals.target[e])
            & (tasks.instance == evals.instance[e])
        )
        near = (
            np.linalg.norm(tasks.start - evals.start[e], axis=1)
            < dataset.config.min_task_separation
        )
        for t in np.flatnonzero(same & near)[:3]:
            found.append(f"training task {t} repeats evaluation task {e} (goal and start)")
    return found


def scene_dataset(
    scene: Scene,
    config: TaskConfig,
    eval_tasks: int = SplitSizes.tasks_per_eval_scene,
    train_tasks: int = SplitSizes.tasks_per_train_scene,
    seed: int = 0,
    params: render.RenderParams = render.RenderParams(),
) -> tuple[Dataset, dict[str, dict[str, int]]]:
    """A dataset of one given scene (e.g. `scenes.importer.import_scene`'s), its only training
    and evaluation scene: up to `eval_tasks` evaluation tasks drawn first under `config`'s rules,
    then up to `train_tasks` training tasks that differ from them (`make_dataset`'s fixed_eval
    order and tries: `EVAL_TRIES_PER_TASK`, `TRAIN_TRIES_PER_TASK` a task asked for). Returns the
    dataset and, per split, why candidate starts were refused (`sample_tasks`' rejections, with
    "tried": the candidates drawn). Raises RuntimeError naming the refusals when no evaluation
    task is found."""
    if eval_tasks < 1 or train_tasks < 0:
        raise ValueError(
            f"need eval_tasks >= 1 and train_tasks >= 0, got {eval_tasks}, {train_tasks}"
        )
    caches = _caches(scene, config, params)
    refused: dict[str, dict[str, int]] = {"eval": {}, "train": {}}
    drawn = {}
    for split, count, tries, stream, avoid in (
        ("eval", eval_tasks, EVAL_TRIES_PER_TASK, 2, ()),
        ("train", train_tasks, TRAIN_TRIES_PER_TASK, 1, None),
    ):
        drawn[split] = (
            sample_tasks(
                scene,
                count,
                [seed, stream, 0],
                split=split,
                avoid=drawn["eval"] if avoid is None else avoid,
                max_tries=tries * count,
                at_least=0,
                rejections=refused[split],
                **caches,
            )
            if count
            else []
        )
        refused[split]["tried"] = sum(refused[split].values()) + len(drawn[split])
    if not drawn["eval"]:
        raise RuntimeError(
            f"no evaluation task in {refused['eval']['tried']} candidate starts (refused: "
            + ", ".join(f"{k} {v}" for k, v in refused["eval"].items() if k != "tried")
            + ")"
        )
    dataset = _dataset(
        drawn["train"],
        drawn["eval"],
        labels=scene.labels[None],
        instances=scene.instance_ids[None],
        spec=scene.spec,
        scene_styles=(scene.style,),
        scene_seeds=(int(scene.seed),),
        train_scenes=(0,),
        eval_scenes=(0,),
        objects=(scene.objects,),
        colours=(scene.colours,),
        config=config,
        seed=int(seed),
    )
    return dataset, refused


def _dataset(train: Sequence[Task], evals: Sequence[Task], config: TaskConfig, **fields) -> Dataset:
    """A `Dataset` of the train and eval `Task`s (stacked, with their descriptions) and `fields`."""
    return Dataset(
        train_tasks=stack_tasks(train, config.route_budget),
        eval_tasks=stack_tasks(evals, config.route_budget),
        train_descriptions=tuple(t.description for t in train),
        eval_descriptions=tuple(t.description for t in evals),
        config=config,
        **fields,
    )


def _write_atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_dataset(dataset: Dataset, path, tier: str | None = None) -> Path:
    """Write `scenes.npz`, `tasks.json` and `meta.json` into directory `path` (created); tier:
    the name of the tier it was built as (`tiers`), recorded in meta.json."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    records = []
    for split in ("train", "eval"):
        for task in unstack_tasks(dataset.tasks(split), dataset.descriptions(split), split):
            records.append(task.to_json(task_id=len(records)))
    split_of = {i: "train" for i in dataset.train_scenes}
    meta = {
        "format_version": FORMAT_VERSION,
        "kind": "apex_jax.sim dataset",
        "seed": dataset.seed,
        "spec": dataclasses.asdict(dataset.spec),
        "classes": list(CLASSES),
        "colours": list(COLOURS),
        "targets": list(TARGETS),
        "task_config": dataclasses.asdict(dataset.config),
        **({"tier": tier} if tier else {}),
        "num_scenes": dataset.num_scenes,
        "train_scenes": list(dataset.train_scenes),
        "eval_scenes": list(dataset.eval_scenes),
        "geodesic": {
            "cell_size": dataset.config.cell_size,
            "ceiling": geodesic_ceiling(dataset.spec, dataset.config),
            "success_radius": dataset.config.success_radius,
            "connectivity": "26-neighbour, metric step lengths, no corner cutting",
        },
        "scenes": [
            {
                "index": i,
                "seed": dataset.scene_seeds[i],
                "style": dataset.scene_styles[i],
                "split": split_of.get(i, "unseen"),
                "objects": {
                    k: np.round(v.astype(np.float64), 4).tolist()
                    for k, v in dataset.objects[i].items()
                },
                "colours": {k: v.tolist() for k, v in dataset.colours[i].items()},
            }
            for i in range(dataset.num_scenes)
        ],
    }

    def write_npz(p):
        with open(p, "wb") as f:
            np.savez_compressed(f, labels=dataset.labels, instances=dataset.instances)

    _write_atomic(path / "scenes.npz", write_npz)
    _write_atomic(
        path / "tasks.json",
        lambda p: p.write_text(
            json.dumps({"format_version": FORMAT_VERSION, "tasks": records}, indent=1)
        ),
    )
    _write_atomic(path / "meta.json", lambda p: p.write_text(json.dumps(meta, indent=1)))
    return path


def build_dataset(path, *args, **kwargs) -> Dataset:
    """`make_dataset(*args, **kwargs)` then `save_dataset(..., path)`; returns the dataset."""
    dataset = make_dataset(*args, **kwargs)
    save_dataset(dataset, path)
    return dataset


# -- loading ------------------------------------------------------------------------------------


def _read_json(file: Path) -> dict:
    if not file.is_file():
        raise FileNotFoundError(f"dataset file {file} is missing")
    try:
        data = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        # RecursionError: nested deeper than the parser goes (a corrupt file, not a dataset's)
        raise ValueError(f"{file}: not valid JSON ({e})") from e
    if not isinstance(data, dict):
        raise ValueError(f"{file}: expected a JSON object at the top level")
    version = data.get("format_version")
    if version != FORMAT_VERSION:
        raise ValueError(
            f"{file}: format_version {version!r}, this code reads version {FORMAT_VERSION} "
            f"(rebuild it: python -m apex_jax.cli.tasks build DIR)"
        )
    return data


_TASK_KEYS = (
    "scene",
    "start",
    "yaw",
    "target",
    "instance",
    "colour",
    "goal",
    "description",
    "geodesic",
    "euclidean",
    "distractors",
    "route",
    "split",
    "seen",
)


def _parse_task(file: Path, i: int, rec, n_scenes: int, route_budget: int) -> Task:
    def bad(msg):
        return ValueError(f"{file}: task {i}: {msg}")

    if not isinstance(rec, dict):
        raise bad("not a JSON object")
    missing = [k for k in _TASK_KEYS if k not in rec]
    if missing:
        raise bad(f"missing fields {missing}")
    try:
        start = np.asarray(rec["start"], np.float32)
        goal = np.asarray(rec["goal"], np.float32)
        scene, target, instance = int(rec["scene"]), int(rec["target"]), int(rec["instance"])
        colour, distractors = int(rec["colour"]), int(rec["distractors"])
        yaw, geo, euc = float(rec["yaw"]), float(rec["geodesic"]), float(rec["euclidean"])
        route = tuple(int(a) for a in rec["route"])
    except (TypeError, ValueError, OverflowError) as e:  # OverflowError: an int past float range
        raise bad(f"malformed field ({e})") from e
    if start.shape != (3,) or goal.shape != (3,):
        raise bad(f"start and goal must have 3 numbers, got shapes {start.shape}, {goal.shape}")
    if not 0 <= scene < n_scenes:
        raise bad(f"scene {scene} outside [0, {n_scenes})")
    if target not in _TARGET_IDS:
        raise bad(f"target {target} is not a target class id")
    if not 1 <= instance <= 255 or not 0 <= colour < len(COLOURS) or distractors < 0:
        raise bad(f"instance {instance}, colour {colour} or distractors {distractors} invalid")
    if len(route) > route_budget or any(not 0 <= a < len(motion.APEX_ACTIONS) for a in route):
        raise bad(f"route must be at most {route_budget} APEX action ids")
    if not (
        np.all(np.isfinite(start))
        and np.all(np.isfinite(goal))
        and math.isfinite(geo)
        and math.isfinite(euc)
        and math.isfinite(yaw)
    ):
        raise bad("non-finite number")
    if rec["split"] not in ("train", "eval"):
        raise bad(f"split {rec['split']!r} is not 'train' or 'eval'")
    return Task(
        scene=scene,
        start=start,
        yaw=yaw,
        target=target,
        instance=instance,
        colour=colour,
        goal=goal,
        description=str(rec["description"]),
        geodesic=geo,
        euclidean=euc,
        distractors=distractors,
        route=route,
        split=rec["split"],
        seen=bool(rec["seen"]),
    )


def _load_grids(npz_file: Path, expected: tuple) -> tuple[np.ndarray, np.ndarray]:
    try:
        with np.load(npz_file, allow_pickle=False) as z:
            missing = [k for k in ("labels", "instances") if k not in z.files]
            if missing:
                raise ValueError(f"{npz_file}: no {missing} array (has {z.files})")
            labels, instances = z["labels"], z["instances"]
    except ValueError as e:
        if str(npz_file) in str(e):
            raise
        raise ValueError(f"{npz_file}: corrupted or unreadable npz ({e})") from e
    except Exception as e:  # a damaged zip: BadZipFile, zlib.error, NotImplementedError, ...
        raise ValueError(f"{npz_file}: corrupted or unreadable npz ({e!r})") from e
    for name, grid in (("labels", labels), ("instances", instances)):
        if grid.dtype != np.uint8 or grid.shape != expected:
            raise ValueError(
                f"{npz_file}: {name} are {grid.dtype}{list(grid.shape)}, meta.json "
                f"says uint8{list(expected)}"
            )
    if labels.max(initial=0) >= len(CLASSES):
        raise ValueError(f"{npz_file}: label {labels.max()} outside the class table")
    return labels, instances


def load_dataset(path) -> Dataset:
    """Read a dataset directory written by `save_dataset`.

    Raises FileNotFoundError for a missing directory or file, and ValueError (naming the file
    and the problem) for a wrong format version, unreadable / truncated npz, invalid JSON, a
    different class table, or shapes and indices that do not agree with each other.
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"dataset directory {path} does not exist")
    meta_file, tasks_file, npz_file = path / "meta.json", path / "tasks.json", path / "scenes.npz"
    meta = _read_json(meta_file)
    tasks_data = _read_json(tasks_file)
    if not npz_file.is_file():
        raise FileNotFoundError(f"dataset file {npz_file} is missing")
    try:
        spec = from_dict(SceneSpec, meta["spec"], "spec")
        config = from_dict(TaskConfig, meta["task_config"], "task_config")
        n_scenes = int(meta["num_scenes"])
        scenes_meta = meta["scenes"]
        train_scenes = tuple(int(i) for i in meta["train_scenes"])
        eval_scenes = tuple(int(i) for i in meta["eval_scenes"])
        classes, colour_names = meta["classes"], meta["colours"]
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{meta_file}: missing or malformed field ({e!r})") from e
    if list(classes) != list(CLASSES) or list(colour_names) != list(COLOURS):
        raise ValueError(
            f"{meta_file}: its class or colour table differs from "
            f"apex_jax.sim.scenes.CLASSES / COLOURS"
        )
    if len(scenes_meta) != n_scenes:
        raise ValueError(f"{meta_file}: {len(scenes_meta)} scene entries but num_scenes {n_scenes}")
    labels, instances = _load_grids(npz_file, (n_scenes, *spec.shape))
    records = tasks_data.get("tasks")
    if not isinstance(records, list):
        raise ValueError(f"{tasks_file}: 'tasks' must be a list")
    tasks = [
        _parse_task(tasks_file, i, r, n_scenes, config.route_budget) for i, r in enumerate(records)
    ]
    train = [t for t in tasks if t.split == "train"]
    evals = [t for t in tasks if t.split == "eval"]
    if any(t.scene not in train_scenes for t in train) or any(
        t.scene not in eval_scenes for t in evals
    ):
        raise ValueError(
            f"{tasks_file}: a task's scene is not in its split's scene list in {meta_file}"
        )
    try:
        objects = tuple(
            {k: np.asarray(v, np.float32).reshape(-1, 3) for k, v in s["objects"].items()}
            for s in scenes_meta
        )
        colours = tuple(
            {k: np.asarray(v, np.uint8) for k, v in s["colours"].items()} for s in scenes_meta
        )
        styles = tuple(str(s["style"]) for s in scenes_meta)
        seeds = tuple(int(s["seed"]) for s in scenes_meta)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{meta_file}: malformed scene entry ({e!r})") from e
    return _dataset(
        train,
        evals,
        labels=labels,
        instances=instances,
        spec=spec,
        scene_styles=styles,
        scene_seeds=seeds,
        train_scenes=train_scenes,
        eval_scenes=eval_scenes,
        objects=objects,
        colours=colours,
        config=config,
        seed=int(meta.get("seed", 0)),
    )
