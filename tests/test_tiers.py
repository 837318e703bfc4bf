"""Suite tiers (`apex_jax.sim.tasks.tiers`) and the sampling rules apex-v2 adds: goal
categories, distractors in the map region, a landmark named and in view at the start; the
fixed evaluation suite and the parallel build. Small scenes (tests/tiny.py)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from tiny import SPEC, TASKS

from apex_jax.sim import render, tasks, visibility
from apex_jax.sim.perception.detector import DetectorParams
from apex_jax.sim.scenes import CLASSES, build_scene, class_id, grid
from apex_jax.sim.tasks import (
    TaskConfig,
    dataset,
    load_dataset,
    make_dataset,
    sample_tasks,
    stack_tasks,
    tiers,
)
from apex_jax.sim.tasks.goals import context_of, describable_goals

SMALL = dataclasses.replace(
    TASKS,
    goal_classes=("bench", "picnic table", "beach chair", "sandbox"),
    min_distractors=1,
    distractor_gap=10.0,
    context_classes=tiers.LANDMARKS,
    context_radius=15.0,
    context_pixels=4,
)
"""apex-v2's rules at the small scenes' scale (15-45 m, a 48 x 48 view camera)."""


def test_v2_rules_hold_for_every_sampled_task():
    scene = build_scene(5, "waterfront", SPEC)
    got = sample_tasks(scene, 3, [0, 2], config=SMALL, max_tries=4000)
    labels, accel = scene.labels[None], render.build_accel(scene.labels[None])
    half = np.array(SMALL.map_extent[:2]) / 2
    for task in got:
        name = CLASSES[task.target]
        assert name in SMALL.goal_classes
        centres = scene.objects[name][:, :2]
        inside = np.all(np.abs(centres - task.start[:2]) <= half, axis=1)
        apart = np.linalg.norm(centres - task.goal[:2], axis=1) >= SMALL.distractor_gap
        assert int(np.sum(inside & apart)) >= SMALL.min_distractors
        goal = next(
            g
            for g in describable_goals(scene, SMALL.goal_classes)
            if (g.target, g.instance) == (task.target, task.instance)
        )
        context = context_of(goal, scene, SMALL.context_classes, SMALL.context_radius)
        assert context is not None and task.description.endswith(f"near the {context[0]}")
        gap = np.linalg.norm(scene.objects[context[0]][context[1], :2] - task.goal[:2])
        assert gap < SMALL.context_radius
        pixels = visibility.instance_pixels(
            labels,
            accel,
            scene.instance_ids[None],
            0,
            np.tile(task.start, (4, 1)),
            np.arange(4) * math.pi / 2,
            class_id(context[0]),
            context[1] + 1,
            SMALL.view_camera,
            grid(SPEC),
        )
        assert int(np.max(np.asarray(pixels))) >= SMALL.context_pixels


def test_task_config_rejects_unknown_classes_and_negative_counts():
    with pytest.raises(ValueError, match="goal_classes"):
        TaskConfig(goal_classes=("grass",))
    with pytest.raises(ValueError, match="context_classes"):
        TaskConfig(context_classes=("dragon",))
    with pytest.raises(ValueError, match="min_distractors"):
        TaskConfig(min_distractors=-1)


@pytest.mark.slow
def test_fixed_eval_suite_does_not_move_with_the_training_split():
    """With fixed_eval, a larger training split (more scenes, more tasks) leaves the evaluation
    suite as it was, scenes and tasks; two worker processes build the same dataset as one."""
    common = dict(num_unseen_scenes=1, tasks_per_eval_scene=2, num_seen_eval_scenes=1)
    small = make_dataset(1, 1, 1, spec=SPEC, config=TASKS, fixed_eval=True, workers=2, **common)
    large = make_dataset(1, 2, 3, spec=SPEC, config=TASKS, fixed_eval=True, **common)
    assert small.train_tasks.num_tasks == 1 and large.train_tasks.num_tasks == 6
    np.testing.assert_array_equal(small.labels[1], large.labels[2])  # the held-out scene
    assert small.scene_styles[1] == large.scene_styles[2] == "downtown"  # styles[0 % 4]
    for name in small.eval_tasks._fields:
        if name == "scene":
            continue
        np.testing.assert_array_equal(
            getattr(small.eval_tasks, name), getattr(large.eval_tasks, name), err_msg=name
        )
    assert small.eval_descriptions == large.eval_descriptions
    np.testing.assert_array_equal(large.eval_tasks.scene, [0, 0, 2, 2])
    same = make_dataset(1, 1, 1, spec=SPEC, config=TASKS, fixed_eval=True, **common)
    np.testing.assert_array_equal(same.labels, small.labels)
    for ours, theirs in zip(
        same.train_tasks + same.eval_tasks, small.train_tasks + small.eval_tasks, strict=True
    ):
        np.testing.assert_array_equal(ours, theirs)


def test_tiers_and_their_directories():
    assert tiers.DEFAULT_TIER == "apex-v2"
    assert tiers.tier_of_dir("data/apex").name == "apex-v1"
    assert tiers.tier_of_dir(Path("somewhere") / "apex-v2").name == "apex-v2"
    assert tiers.tier_of_dir("mine").name == tiers.DEFAULT_TIER
    v1, v2 = tiers.TIERS["apex-v1"], tiers.TIERS["apex-v2"]
    assert v1.config == TaskConfig() and not v1.fixed_eval
    assert v2.config.distance[0] >= 50.0 and set(v2.config.goal_classes) == set(tiers.SMALL_TARGETS)
    # apex-v2's detector confirms on the certified route's end view, not on a smaller box
    assert v2.config.confirm_box == v2.config.min_view_box > DetectorParams().min_box_fraction
    with pytest.raises(ValueError, match="confirm_box"):
        TaskConfig(confirm_box=1.0)
    with pytest.raises(ValueError, match="unknown split sizes"):
        tiers.build_tier("apex-v2", "nowhere", num_scenes=3)


@pytest.mark.slow
def test_the_committed_v2_suite_is_what_the_builder_makes():
    """data/apex-v2 ships with the repository; its scene 0 and the first three evaluation tasks
    drawn there (the sampler draws tasks in order, so three are the first three of ten) are
    rebuilt here from the seed, bit for bit."""
    committed = load_dataset(Path(__file__).parents[1] / "data" / "apex-v2")
    tier = tiers.TIERS["apex-v2"]
    assert committed.config == tier.config and committed.seed == 0
    assert 27 <= committed.train_tasks.num_tasks <= 36  # 9 scenes, up to 4 tasks each
    assert committed.eval_tasks.num_tasks == 120 and committed.eval_tasks.seen.sum() == 60
    # scene 0's seed index: 0, or a redraw of it (`dataset.SCENE_REDRAWS`)
    index = next(
        k * dataset.REDRAW_STRIDE
        for k in range(dataset.SCENE_REDRAWS)
        if tasks.scene_seed(0, k * dataset.REDRAW_STRIDE) == committed.scene_seeds[0]
    )
    scene = build_scene(committed.scene_seeds[0], tier.styles[0])
    np.testing.assert_array_equal(scene.labels, committed.labels[0])
    np.testing.assert_array_equal(scene.instance_ids, committed.instances[0])
    fresh = stack_tasks(
        sample_tasks(scene, 3, [0, 2, index], split="eval", config=tier.config),
        tier.config.route_budget,
    )
    mine = np.flatnonzero(committed.eval_tasks.scene == 0)[:3]
    for name, ours, theirs in zip(fresh._fields, fresh, committed.eval_tasks, strict=True):
        np.testing.assert_array_equal(ours, theirs[mine], err_msg=name)
