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


def test_the_large_tier_keeps_its_held_out_scenes_apart():
    """apex-v2-large: at least 500 training scenes asking 10,000 tasks or more, the evaluation
    suite of apex-v2, and no seed that a training scene or any of its redraws could take is a
    seed that a held-out scene or its redraws could take (a collision would be a leak)."""
    large, v2 = tiers.TIERS["apex-v2-large"], tiers.TIERS["apex-v2"]
    sizes = large.sizes
    assert sizes.num_train_scenes >= 500
    assert sizes.num_train_scenes * sizes.tasks_per_train_scene >= 10_000
    assert (large.config, large.styles, large.fixed_eval) == (v2.config, v2.styles, True)
    for name in ("num_unseen_scenes", "tasks_per_eval_scene", "num_seen_eval_scenes"):
        assert getattr(sizes, name) == getattr(v2.sizes, name)
    assert tiers.tier_of_dir("data/apex-v2-large") is large

    def seeds(indices):
        return {
            tasks.scene_seed(0, i + k * dataset.REDRAW_STRIDE)
            for i in indices
            for k in range(dataset.SCENE_REDRAWS)
        }

    held_out = range(dataset.UNSEEN_SEED_BASE, dataset.UNSEEN_SEED_BASE + sizes.num_unseen_scenes)
    assert not seeds(range(sizes.num_train_scenes)) & seeds(held_out)


def test_leaks_are_found():
    """`dataset.leaks` names a training scene that shares a held-out scene's seed or grids and
    a training task that repeats a seen evaluation task; a clean build has none."""
    common = dict(num_unseen_scenes=1, tasks_per_eval_scene=1, num_seen_eval_scenes=1)
    clean = make_dataset(2, 2, 1, spec=SPEC, config=TASKS, fixed_eval=True, **common)
    assert dataset.leaks(clean) == []
    held_out = clean.unseen_scenes[0]
    seeds = list(clean.scene_seeds)
    seeds[1] = seeds[held_out]
    assert dataset.leaks(dataclasses.replace(clean, scene_seeds=tuple(seeds))) == [
        f"training scene 1 has the seed of held-out scene {held_out}"
    ]
    labels, instances = clean.labels.copy(), clean.instances.copy()
    labels[0], instances[0] = labels[held_out], instances[held_out]
    assert dataset.leaks(dataclasses.replace(clean, labels=labels, instances=instances)) == [
        f"training scene 0 has the grids of held-out scene {held_out}"
    ]
    seen = int(np.flatnonzero(clean.eval_tasks.seen)[0])
    copied = [np.concatenate([f, f[:0]]) for f in clean.train_tasks]
    for name in ("scene", "target", "instance", "start"):
        field = clean.train_tasks._fields.index(name)
        copied[field] = copied[field].copy()
        copied[field][0] = getattr(clean.eval_tasks, name)[seen]
    repeat = dataclasses.replace(clean, train_tasks=type(clean.train_tasks)(*copied))
    assert dataset.leaks(repeat) == [
        f"training task 0 repeats evaluation task {seen} (goal and start)"
    ]
    outside = [f.copy() for f in clean.train_tasks]
    outside[0][0] = held_out
    found = dataset.leaks(dataclasses.replace(clean, train_tasks=type(clean.train_tasks)(*outside)))
    assert found[0] == f"training tasks in scenes [{held_out}], which are not training scenes"


def test_bad_split_sizes_are_one_line_errors(tmp_path, capsys):
    from apex_jax.cli import tasks as tasks_cli

    for kwargs, match in (
        (dict(num_train_scenes=0), "num_train_scenes >= 1"),
        (dict(tasks_per_train_scene=-1), "tasks_per_train_scene >= 0"),
        (dict(num_unseen_scenes=-2), "num_unseen_scenes >= 0"),
        (dict(num_train_scenes=dataset.UNSEEN_SEED_BASE + 1, fixed_eval=True), "at most"),
        (dict(workers=0), "workers must be >= 1"),
    ):
        with pytest.raises(ValueError, match=match):
            make_dataset(0, spec=SPEC, config=TASKS, **kwargs)
    code = tasks_cli.main(["build", str(tmp_path / "d"), "--num-train-scenes", "0"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "num_train_scenes >= 1" in err
    assert not (tmp_path / "d").exists()
