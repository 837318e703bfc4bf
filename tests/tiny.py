"""Small datasets and hand-built scenes shared by the tests (CPU-sized: 96 x 96 x 40 m scenes,
a 48 x 48 view camera for the task builder's visibility checks)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from apex_jax.core.geometry import Camera
from apex_jax.sim import scenes
from apex_jax.sim.tasks import Dataset, TaskBatch, TaskConfig, make_dataset

SPEC = scenes.SceneSpec(shape=(96, 96, 40))
VIEW = Camera(width=48, height=48, fov_deg=90.0, max_depth=100.0)
TASKS = TaskConfig(view_camera=VIEW, distance=(15.0, 45.0))
TENT = scenes.class_id("tent")
TINY = {"seed": 3, "train_scenes": 1, "train_tasks": 2, "unseen_scenes": 1, "eval_tasks": 1}
"""The tiny on-disk dataset of the `tiny_dir` fixture: 2 training tasks, 2 evaluation tasks (one
seen scene, one unseen)."""


@functools.cache
def small_dataset(
    seed: int = 1,
    train_scenes: int = 2,
    train_tasks: int = 2,
    unseen_scenes: int = 1,
    eval_tasks: int = 2,
) -> Dataset:
    """A dataset of small scenes (built once per argument set and test session)."""
    return make_dataset(
        seed=seed,
        num_train_scenes=train_scenes,
        tasks_per_train_scene=train_tasks,
        num_unseen_scenes=unseen_scenes,
        tasks_per_eval_scene=eval_tasks,
        spec=SPEC,
        config=TASKS,
    )


def ground_scene() -> np.ndarray:
    """u8[SPEC.shape]: grass two voxels deep, air above."""
    labels = np.zeros(SPEC.shape, np.uint8)
    labels[:, :, :2] = scenes.class_id("grass")
    return labels


def task_batch(
    start,
    yaw: float,
    goal,
    target: int = TENT,
    instance: int = 1,
    colour: int = 0,
    route=(),
    distractors: int = 0,
    route_budget: int = 100,
) -> TaskBatch:
    """One task as a `TaskBatch`: start (m), yaw (rad), goal instance (class, value, colour id)
    at centre `goal` (m)."""
    padded = np.full((1, route_budget), -1, np.int32)
    padded[0, : len(route)] = route
    return TaskBatch(
        scene=np.zeros(1, np.int32),
        start=np.asarray([start], np.float32),
        yaw=np.asarray([yaw], np.float32),
        target=np.asarray([target], np.int32),
        instance=np.asarray([instance], np.int32),
        colour=np.asarray([colour], np.int32),
        goal=np.asarray([goal], np.float32),
        geodesic=np.ones(1, np.float32),
        euclidean=np.ones(1, np.float32),
        distractors=np.asarray([distractors], np.int32),
        route=padded,
        route_length=np.asarray([len(route)], np.int32),
        seen=np.ones(1, bool),
    )


def hand_dataset(
    labels: np.ndarray,
    task: TaskBatch,
    instances: np.ndarray | None = None,
    colours: dict | None = None,
    base: Dataset | None = None,
) -> Dataset:
    """`base` (default `small_dataset()`) with one scene (`labels`, its instance grid and
    colours) and `task` as the only task of both splits."""
    base = base or small_dataset()
    instances = np.zeros_like(labels) if instances is None else instances
    return dataclasses.replace(
        base,
        labels=labels[None],
        instances=instances[None],
        train_tasks=task,
        eval_tasks=task,
        train_descriptions=("a hand-built task",),
        eval_descriptions=("a hand-built task",),
        objects=({},),
        colours=(colours or {},),
        scene_styles=("park",),
        scene_seeds=(0,),
        train_scenes=(0,),
        eval_scenes=(0,),
    )
