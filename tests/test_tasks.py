"""Tasks, splits and the dataset directory (`apex_jax.sim.tasks`): instance-level goals, hidden
starts, certified routes, distinct splits, and the files on disk."""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest
from tiny import SPEC, TASKS, small_dataset

from apex_jax.cli import tasks as tasks_cli
from apex_jax.core.config import from_dict
from apex_jax.core.geometry import GridSpec
from apex_jax.sim import render, scenes, tasks, visibility
from apex_jax.sim.env import AerialObjectNav, EnvConfig
from apex_jax.sim.offline import load_offline_maps
from apex_jax.sim.scenes import CLASSES, COLOURS, TARGETS, build_scene, class_id
from apex_jax.sim.tasks import load_dataset, save_dataset

# APEX's splits are 9 x 4 train and 12 x 10 eval tasks (`make_dataset`'s defaults, checked in
# test_splits); the tests build the same structure smaller: 5 x 2 train, 7 x 3 eval.
TRAIN_SCENES, TRAIN_TASKS, UNSEEN_SCENES, EVAL_TASKS = 5, 2, 2, 3
SCENES = TRAIN_SCENES + UNSEEN_SCENES


@pytest.fixture(scope="module")
def dataset():
    return small_dataset(
        seed=0,
        train_scenes=TRAIN_SCENES,
        train_tasks=TRAIN_TASKS,
        unseen_scenes=UNSEEN_SCENES,
        eval_tasks=EVAL_TASKS,
    )


@pytest.fixture(scope="module")
def saved(dataset, tmp_path_factory):
    path = tmp_path_factory.mktemp("ds") / "data"
    save_dataset(dataset, path)
    return path


def splits(ds):
    return [("train", ds.train_tasks), ("eval", ds.eval_tasks)]


# ------------------------------------------------------------------------------------------
# Sampling rules
# ------------------------------------------------------------------------------------------


def test_task_constraints(dataset):
    cfg = dataset.config
    lo, hi = tasks.start_band(SPEC, cfg)
    for split, b in splits(dataset):
        n = b.num_tasks
        assert b.start.shape == b.goal.shape == (n, 3) and b.route.shape == (n, cfg.route_budget)
        assert b.start.dtype == b.goal.dtype == b.yaw.dtype == np.float32
        alt = b.start[:, 2] - SPEC.surface_z
        assert np.all((alt >= 6.0 - 1e-4) & (alt <= 10.0 + 1e-4))
        assert np.all((b.start[:, :2] >= lo) & (b.start[:, :2] <= hi))
        euclid = np.linalg.norm(b.goal.astype(np.float64) - b.start, axis=1)
        np.testing.assert_allclose(b.euclidean, euclid, rtol=1e-5)
        assert np.all((euclid >= cfg.distance[0] - 1e-4) & (euclid <= cfg.distance[1] + 1e-4))
        assert np.all(np.isfinite(b.geodesic))
        assert np.all(b.geodesic >= b.euclidean - cfg.success_radius - 1e-3)
        quarter = b.yaw / (math.pi / 2)
        np.testing.assert_allclose(quarter, np.round(quarter), atol=1e-5)
        assert set(b.target.tolist()) <= {class_id(t) for t in TARGETS}
        assert np.all((b.route_length >= 1) & (b.route_length <= cfg.route_budget))
        for i in range(n):
            labels = dataset.labels[b.scene[i]]
            # the goal is one placed instance, named by a colour no other instance of its
            # category has (or the category's only instance)
            name = CLASSES[b.target[i]]
            centres = dataset.objects[b.scene[i]][name]
            np.testing.assert_allclose(b.goal[i], centres[b.instance[i] - 1], atol=1e-4)
            assert b.distractors[i] == len(centres) - 1
            if b.colour[i]:
                colours = dataset.colours[b.scene[i]][name]
                assert colours[b.instance[i] - 1] == b.colour[i]
                assert np.sum(colours == b.colour[i]) == 1
                assert COLOURS[b.colour[i]] in dataset.descriptions(split)[i]
            else:
                assert len(centres) == 1
            assert name in dataset.descriptions(split)[i]
            # clearance: brute force over every occupied voxel near the start
            occ = np.argwhere(labels != 0)
            near = occ[np.all(np.abs(occ + 0.5 - b.start[i]) < 4.0, axis=1)]
            if len(near):
                assert np.min(np.linalg.norm(near + 0.5 - b.start[i], axis=1)) > cfg.clearance
            assert labels[tuple(np.floor(b.start[i]).astype(int))] == 0


def test_goal_never_visible_in_a_first_frame(dataset):
    """Not one pixel of the goal in the start frame (the env's own, at the dataset's evaluation
    camera) nor in the other three headings; distractors of the category may be in view."""
    camera = dataset.config.view_camera
    accel = render.build_accel(dataset.labels)
    for split, b in splits(dataset):
        env = AerialObjectNav(
            dataset, split, EnvConfig(camera=camera, expose_frame=True), allow_empty_attraction=True
        )
        states = jax.jit(jax.vmap(env.reset_to))(
            np.arange(b.num_tasks, dtype=np.int32),
            jax.random.split(jax.random.PRNGKey(0), b.num_tasks),
        )
        goal_pixels = (np.asarray(states.info["labels"]) == b.target[:, None, None]) & (
            np.asarray(states.info["instances"]) == b.instance[:, None, None]
        )
        assert not goal_pixels.any(), split
        for i in range(b.num_tasks):
            yaws = float(b.yaw[i]) + np.arange(4) * math.pi / 2
            pixels = visibility.instance_pixels(
                dataset.labels,
                accel,
                dataset.instances,
                int(b.scene[i]),
                np.tile(b.start[i], (4, 1)),
                yaws,
                int(b.target[i]),
                int(b.instance[i]),
                camera,
                scenes.grid(SPEC),
            )
            assert not np.any(np.asarray(pixels)), (split, i)


def test_routes_fly_clear_and_end_seeing_the_goal(dataset):
    """Replayed through the environment, every certified route stays clear and inside the map,
    and its last frame shows the goal on at least min_view_fraction of the pixels, with a pixel
    box of min_view_box of the width both ways."""
    cfg = dataset.config
    camera = cfg.view_camera
    for split, b in splits(dataset):
        env = AerialObjectNav(
            dataset,
            split,
            EnvConfig(camera=camera, expose_frame=True, success_ends_episode=False),
            allow_empty_attraction=True,
        )
        step = jax.jit(jax.vmap(env.step))
        state = jax.jit(jax.vmap(env.reset_to))(
            np.arange(b.num_tasks, dtype=np.int32),
            jax.random.split(jax.random.PRNGKey(1), b.num_tasks),
        )
        done = np.zeros(b.num_tasks, bool)
        for t in range(int(b.route_length.max())):
            going = t < b.route_length
            state = step(state, np.where(going, b.route[:, t], 1).astype(np.int32))
            failed = np.asarray(state.info["collision"] + state.info["out_of_bounds"]) > 0
            assert not (failed & going).any(), (split, t)
            last = t == b.route_length - 1
            goal = (np.asarray(state.info["labels"]) == b.target[:, None, None]) & (
                np.asarray(state.info["instances"]) == b.instance[:, None, None]
            )
            pixels = goal.sum(axis=(1, 2))
            assert np.all(pixels[last] >= cfg.min_view_fraction * camera.width * camera.height)
            for i in np.flatnonzero(last):  # the pixel box is big enough for the detector
                rows, cols = np.flatnonzero(goal[i].any(axis=1)), np.flatnonzero(goal[i].any(0))
                side = cfg.min_view_box * camera.width
                assert rows[-1] - rows[0] + 1 >= side and cols[-1] - cols[0] + 1 >= side
            done |= last
        assert done.all()


def test_describable_goals_are_unique_instances():
    scene = build_scene(3, "park", SPEC)
    goals = tasks.describable_goals(scene)
    assert goals
    for g in goals:
        name = CLASSES[g.target]
        centres = scene.objects[name]
        np.testing.assert_allclose(g.centre, centres[g.instance - 1])
        if g.colour:
            assert np.sum(scene.colours[name] == g.colour) == 1
        else:
            assert len(centres) == 1
        text = tasks.describe(g, scene)
        assert text.startswith("the ") and name in text


# ------------------------------------------------------------------------------------------
# Splits and determinism
# ------------------------------------------------------------------------------------------


def test_splits(dataset):
    tr, ev = dataset.train_tasks, dataset.eval_tasks
    defaults = inspect.signature(tasks.make_dataset).parameters
    assert [
        defaults[name].default
        for name in (
            "num_train_scenes",
            "tasks_per_train_scene",
            "num_unseen_scenes",
            "tasks_per_eval_scene",
        )
    ] == [9, 4, 3, 10]  # APEX's splits
    assert dataset.num_scenes == SCENES and dataset.labels.shape == (SCENES, *SPEC.shape)
    assert dataset.instances.shape == dataset.labels.shape
    assert tr.num_tasks == TRAIN_SCENES * TRAIN_TASKS and ev.num_tasks == SCENES * EVAL_TASKS
    assert np.bincount(tr.scene, minlength=SCENES).tolist() == (
        [TRAIN_TASKS] * TRAIN_SCENES + [0] * UNSEEN_SCENES
    )
    assert np.bincount(ev.scene, minlength=SCENES).tolist() == [EVAL_TASKS] * SCENES
    assert dataset.eval_scenes == tuple(range(SCENES))
    assert dataset.unseen_scenes == tuple(range(TRAIN_SCENES, SCENES))
    np.testing.assert_array_equal(ev.seen, ev.scene < TRAIN_SCENES)
    assert dataset.scene_styles[:4] == ("downtown", "residential", "park", "waterfront")
    sep = dataset.config.min_task_separation
    # a seen eval task differs from every training task of its scene: another goal, or a start
    # far from it; tasks of one split sharing a goal start far apart
    for i in range(ev.num_tasks):
        same = (
            (tr.scene == ev.scene[i])
            & (tr.target == ev.target[i])
            & (tr.instance == ev.instance[i])
        )
        if same.any():
            assert np.linalg.norm(tr.start[same] - ev.start[i], axis=1).min() >= sep - 1e-4
    for _, b in splits(dataset):
        for i in range(b.num_tasks):
            same = (
                (b.scene == b.scene[i]) & (b.target == b.target[i]) & (b.instance == b.instance[i])
            )
            same[i] = False
            if same.any():
                assert np.linalg.norm(b.start[same] - b.start[i], axis=1).min() >= sep - 1e-4
    assert len(set(ev.target.tolist())) >= 5


def test_deterministic_and_seeded():
    kw = dict(train_scenes=2, train_tasks=2, unseen_scenes=1, eval_tasks=2)
    a = small_dataset(3, **kw)
    b = tasks.make_dataset(3, 2, 2, 1, 2, spec=SPEC, config=TASKS)
    c = small_dataset(4, **kw)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.instances, b.instances)
    for x, y in zip(a.eval_tasks + a.train_tasks, b.eval_tasks + b.train_tasks, strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.eval_descriptions == b.eval_descriptions
    assert not np.array_equal(a.labels, c.labels)
    assert a.num_scenes == 3 and a.eval_scenes == (0, 1, 2)


def test_sample_tasks_direct_and_errors():
    scene = build_scene(2, "waterfront", SPEC)
    rejections = {}
    got = tasks.sample_tasks(
        scene,
        3,
        seed=[1, 2],
        scene_index=7,
        split="eval",
        seen=False,
        config=TASKS,
        rejections=rejections,
    )
    assert len(got) == 3 and all(t.scene == 7 and t.split == "eval" and not t.seen for t in got)
    assert rejections.get("goal visible at the start", 0) > 0  # the check does refuse starts
    again = tasks.sample_tasks(
        scene, 3, seed=[1, 2], scene_index=7, split="eval", seen=False, config=TASKS
    )
    for x, y in zip(got, again, strict=True):
        np.testing.assert_array_equal(x.start, y.start)
        assert (x.target, x.instance, x.route) == (y.target, y.instance, y.route)
    d = got[0].to_json(task_id=3)
    assert d["id"] == 3 and d["target_name"] == CLASSES[got[0].target]
    assert d["colour_name"] == COLOURS[got[0].colour] and d["yaw_deg"] in (0, 90, 180, 270)
    impossible = tasks.TaskConfig(distance=(500.0, 600.0), view_camera=TASKS.view_camera)
    with pytest.raises(RuntimeError, match="tasks after"):
        tasks.sample_tasks(scene, 1, seed=0, config=impossible, max_tries=50)


def test_config_round_trip():
    saved = json.loads(json.dumps(dataclasses.asdict(TASKS)))
    assert from_dict(tasks.TaskConfig, saved) == TASKS
    assert TASKS.map_grid == GridSpec() and TASKS.map_extent == (200.0, 200.0, 50.0)
    lo, hi = tasks.start_band(scenes.SceneSpec(), tasks.TaskConfig())
    np.testing.assert_allclose(lo, [100.0, 100.0])
    np.testing.assert_allclose(hi, [220.0, 220.0])
    lo, hi = tasks.start_band(SPEC, tasks.TaskConfig())  # too small: wider band, map past edge
    np.testing.assert_allclose(lo, [10.0, 10.0])
    np.testing.assert_allclose(hi, [86.0, 86.0])


# ------------------------------------------------------------------------------------------
# Dataset directory
# ------------------------------------------------------------------------------------------


def test_save_load_round_trip(dataset, saved):
    back = load_dataset(saved)
    np.testing.assert_array_equal(back.labels, dataset.labels)
    np.testing.assert_array_equal(back.instances, dataset.instances)
    for x, y in zip(
        back.train_tasks + back.eval_tasks, dataset.train_tasks + dataset.eval_tasks, strict=True
    ):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    assert back.train_descriptions == dataset.train_descriptions
    assert back.eval_descriptions == dataset.eval_descriptions
    assert back.spec == dataset.spec and back.config == dataset.config
    assert back.scene_styles == dataset.scene_styles and back.scene_seeds == dataset.scene_seeds
    assert back.eval_scenes == dataset.eval_scenes and back.seed == dataset.seed
    np.testing.assert_array_equal(back.colour_tables, dataset.colour_tables)
    for a, b in zip(back.objects, dataset.objects, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_allclose(a[k], b[k], atol=1e-3)
    records = json.loads((saved / "tasks.json").read_text())["tasks"]
    assert len(records) == TRAIN_SCENES * TRAIN_TASKS + SCENES * EVAL_TASKS
    assert records[0]["split"] == "train" and records[-1]["split"] == "eval"
    meta = json.loads((saved / "meta.json").read_text())
    assert meta["classes"] == list(CLASSES) and meta["spec"]["shape"] == list(SPEC.shape)


def broken_copy(saved, tmp_path):
    path = tmp_path / "copy"
    shutil.copytree(saved, path)
    return path


def test_bad_datasets(saved, tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        load_dataset(tmp_path / "nowhere")
    for name in ("scenes.npz", "tasks.json", "meta.json"):
        path = broken_copy(saved, tmp_path / name)
        (path / name).unlink()
        with pytest.raises(FileNotFoundError, match=name):
            load_dataset(path)
    path = broken_copy(saved, tmp_path / "trunc")
    data = (path / "scenes.npz").read_bytes()
    (path / "scenes.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="scenes.npz"):
        load_dataset(path)
    path = broken_copy(saved, tmp_path / "json")
    (path / "tasks.json").write_text('{"format_version": 2, "tasks": [')
    with pytest.raises(ValueError, match="tasks.json.*JSON"):
        load_dataset(path)
    path = broken_copy(saved, tmp_path / "version")
    meta = json.loads((path / "meta.json").read_text())
    meta["format_version"] = 1
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="format_version 1.*rebuild"):
        load_dataset(path)
    path = broken_copy(saved, tmp_path / "shape")
    np.savez_compressed(
        path / "scenes.npz",
        labels=np.zeros((12, 8, 8, 8), np.uint8),
        instances=np.zeros((12, 8, 8, 8), np.uint8),
    )
    with pytest.raises(ValueError, match="scenes.npz.*labels"):
        load_dataset(path)
    np.savez_compressed(path / "scenes.npz", labels=np.zeros((12, *SPEC.shape), np.uint8))
    with pytest.raises(ValueError, match="instances"):
        load_dataset(path)
    path = broken_copy(saved, tmp_path / "scene")
    data = json.loads((path / "tasks.json").read_text())
    data["tasks"][5]["scene"] = 40
    (path / "tasks.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="task 5: scene 40"):
        load_dataset(path)
    data["tasks"][5]["scene"] = 0
    del data["tasks"][6]["goal"]
    (path / "tasks.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="task 6: missing"):
        load_dataset(path)
    data = json.loads((saved / "tasks.json").read_text())
    data["tasks"][2]["route"] = [9]
    (path / "tasks.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="task 2: route"):
        load_dataset(path)


def test_cli(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = tasks_cli.main(
        [
            "build",
            str(out),
            "--tier",
            "apex-v1",
            "--seed",
            "2",
            "--shape",
            "96",
            "96",
            "40",
            "--num-train-scenes",
            "2",
            "--tasks-per-train-scene",
            "1",
            "--num-unseen-scenes",
            "1",
            "--tasks-per-eval-scene",
            "1",
            "--offline",
            "-q",
        ]
    )
    printed = capsys.readouterr().out
    assert rc == 0 and "wrote" in printed and "flew 2 offline attraction maps" in printed
    ds = load_dataset(out)
    assert ds.train_tasks.num_tasks == 2 and ds.eval_tasks.num_tasks == 3 and ds.seed == 2
    grid = EnvConfig().grid  # what train.py reads, on the env's default grid
    assert load_offline_maps(out, "train", 2, grid).shape == (2, *grid.shape)
    assert json.loads((out / "meta.json").read_text())["tier"] == "apex-v1"
    assert tasks_cli.main(["info", str(out)]) == 0
    assert "3 scenes" in capsys.readouterr().out
    assert tasks_cli.main(["info", str(tmp_path / "missing")]) == 1
    assert "does not exist" in capsys.readouterr().err


def test_stats_cli_reports_the_difficulty(tmp_path, capsys):
    """`python -m apex_jax.cli.tasks stats DIR`: distances, visibility at the start (none),
    distractors, the confirming range and the SR of the rules that know nothing and the
    oracle, as text and JSON."""
    data = small_dataset(seed=2, train_scenes=1, train_tasks=1, unseen_scenes=1, eval_tasks=1)
    save_dataset(data, tmp_path / "data")
    out = tmp_path / "stats.json"
    assert (
        tasks_cli.main(
            [
                "stats",
                str(tmp_path / "data"),
                "--camera",
                "16",
                "--detector-camera",
                "32",
                "--max-steps",
                "4",
                "--splits",
                "eval",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "goal visible at the start: 0 tasks in the start frame, 0 in any heading" in text
    report = json.loads(out.read_text())
    assert out.with_suffix(".txt").read_text().strip() == text.strip()
    assert "train" not in report
    for split in ("eval",):
        s = report[split]
        assert s["tasks_goal_in_any_start_heading"] == 0 and s["goal_pixels_in_start_frame"] == 0
        assert set(s["SR"]) == {"random", "hover", "straight", "safe-random", "oracle"}
        ranges = s["confirming_range_m"]
        assert 0.0 <= ranges["min"] <= ranges["max"] <= 70.0
        assert s["distractors_in_map_region"]["min"] >= 0
        assert s["euclidean_m"]["min"] >= TASKS.distance[0] - 1e-3


@pytest.mark.slow
def test_the_committed_suite_is_what_the_builder_makes():
    """data/apex ships with the repository (a benchmark's tasks are fixed, and building them
    takes minutes); its scene 0 and that scene's tasks are rebuilt here from the seed."""
    committed = load_dataset(Path(__file__).parents[1] / "data" / "apex")
    assert committed.num_scenes == 12 and committed.seed == 0
    assert committed.train_tasks.num_tasks == 36 and committed.eval_tasks.num_tasks == 120
    fresh = tasks.make_dataset(0, 1, 4, 0, 10)
    np.testing.assert_array_equal(fresh.labels[0], committed.labels[0])
    np.testing.assert_array_equal(fresh.instances[0], committed.instances[0])
    for split in ("train", "eval"):
        mine = committed.tasks(split).scene == 0
        rebuilt = fresh.tasks(split)
        assert rebuilt.num_tasks == int(mine.sum())
        for name, ours, theirs in zip(
            rebuilt._fields, rebuilt, committed.tasks(split), strict=True
        ):
            np.testing.assert_array_equal(ours, theirs[mine], err_msg=f"{split} {name}")
        texts = [t for t, m in zip(committed.descriptions(split), mine, strict=True) if m]
        assert list(fresh.descriptions(split)) == texts
