"""Tasks, splits, geodesic distances and the dataset directory (`apex_jax.sim.tasks`)."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from apex_jax.sim import tasks
from apex_jax.sim.scenes import CLASSES, TARGETS, SceneSpec, build_scene, class_id
from apex_jax.sim.tasks import (
    GeodesicOracle,
    TaskConfig,
    distance_field,
    geodesic_distance,
    load_dataset,
    make_dataset,
    save_dataset,
)

SMALL = SceneSpec((96, 96, 32))


@pytest.fixture(scope="module")
def dataset():
    """APEX's split sizes (9 x 4 train, 12 x 10 eval) on small scenes."""
    return make_dataset(seed=0, spec=SMALL)


@pytest.fixture(scope="module")
def saved(dataset, tmp_path_factory):
    path = tmp_path_factory.mktemp("ds") / "data"
    save_dataset(dataset, path)
    return path


def all_tasks(ds):
    return [("train", ds.train_tasks), ("eval", ds.eval_tasks)]


# ------------------------------------------------------------------------------------------
# Sampling rules
# ------------------------------------------------------------------------------------------


def test_task_constraints(dataset):
    cfg = dataset.config
    spec = dataset.spec
    lo, hi = tasks.start_band(spec, cfg)
    for _, b in all_tasks(dataset):
        n = b.num_tasks
        assert b.start.shape == (n, 3) and b.targets.shape == (n, cfg.max_targets, 3)
        assert b.scene.dtype == np.int32 and b.target.dtype == np.int32
        assert b.start.dtype == b.yaw.dtype == b.targets.dtype == np.float32
        alt = b.start[:, 2] - spec.surface_z
        assert np.all((alt >= 6.0 - 1e-4) & (alt <= 10.0 + 1e-4))
        assert np.all((b.start[:, :2] >= lo) & (b.start[:, :2] <= hi))
        assert np.all((b.euclidean >= 15.0 - 1e-4) & (b.euclidean <= 60.0 + 1e-4))
        assert np.all(np.isfinite(b.geodesic))
        assert np.all(b.geodesic >= b.euclidean - cfg.success_radius - 1e-3)
        quarter = b.yaw / (math.pi / 2)
        np.testing.assert_allclose(quarter, np.round(quarter), atol=1e-5)
        assert set(np.round(quarter).astype(int).tolist()) <= {0, 1, 2, 3}
        assert set(b.target.tolist()) <= {class_id(t) for t in TARGETS}
        for i in range(n):
            labels = dataset.labels[b.scene[i]]
            k = b.num_targets[i]
            assert 1 <= k <= cfg.max_targets
            assert np.all(np.isnan(b.targets[i, k:]))
            pos = b.targets[i, :k]
            # all instances of the class in the scene, nearest first
            inst = dataset.objects[b.scene[i]][CLASSES[b.target[i]]]
            assert k == min(len(inst), cfg.max_targets)
            d = np.linalg.norm(pos.astype(np.float64) - b.start[i], axis=1)
            assert np.all(np.diff(d) >= -1e-4)
            assert b.euclidean[i] == pytest.approx(
                np.min(np.linalg.norm(inst - b.start[i], axis=1)), abs=1e-3)
            # clearance: brute force over every occupied voxel near the start
            occ = np.argwhere(labels != 0)
            near = occ[np.all(np.abs(occ + 0.5 - b.start[i]) < 4.0, axis=1)]
            if len(near):
                assert np.min(np.linalg.norm(near + 0.5 - b.start[i], axis=1)) > cfg.clearance
            assert labels[tuple(np.floor(b.start[i]).astype(int))] == 0


def test_task_batch_is_a_pytree(dataset):
    import jax

    b = dataset.eval_tasks
    on_device = jax.device_put(b)
    assert isinstance(on_device, tasks.TaskBatch) and on_device.targets.shape == b.targets.shape
    first = jax.tree.map(lambda x: x[:3], b)
    assert first.num_tasks == 3 and b._replace(seen=~b.seen).num_tasks == b.num_tasks


def test_descriptions(dataset):
    assert len(dataset.train_descriptions) == dataset.train_tasks.num_tasks
    assert len(dataset.eval_descriptions) == dataset.eval_tasks.num_tasks
    for target, text in zip(dataset.eval_tasks.target, dataset.eval_descriptions, strict=True):
        options = {t.format(colour=c) for t in tasks.DESCRIPTIONS[CLASSES[target]]
                   for c in tasks._COLOURS}
        assert text in {o.replace("a orange", "an orange") for o in options}
        assert "a orange" not in text


def test_start_band_default_scene():
    lo, hi = tasks.start_band(SceneSpec(), TaskConfig())
    np.testing.assert_allclose(lo, [100.0, 100.0])
    np.testing.assert_allclose(hi, [156.0, 156.0])
    lo, hi = tasks.start_band(SMALL, TaskConfig())  # too small: wider band, map past the edge
    np.testing.assert_allclose(lo, [10.0, 10.0])
    np.testing.assert_allclose(hi, [86.0, 86.0])


def test_default_scene_tasks_keep_map_inside():
    scene = build_scene(4, "park")
    got = tasks.sample_tasks(scene, 3, seed=5)
    for t in got:
        assert np.all(t.start[:2] - 100.0 >= 0) and np.all(t.start[:2] + 100.0 <= 256.0)
        assert 15.0 <= t.euclidean <= 60.0 and t.geodesic >= t.euclidean - 10.0


# ------------------------------------------------------------------------------------------
# Splits and determinism
# ------------------------------------------------------------------------------------------


def test_splits(dataset):
    tr, ev = dataset.train_tasks, dataset.eval_tasks
    assert dataset.num_scenes == 12 and dataset.labels.shape == (12, *SMALL.shape)
    assert tr.num_tasks == 36 and ev.num_tasks == 120
    assert np.bincount(tr.scene, minlength=12).tolist() == [4] * 9 + [0] * 3
    assert np.bincount(ev.scene, minlength=12).tolist() == [10] * 12
    assert dataset.train_scenes == tuple(range(9))
    assert dataset.eval_scenes == tuple(range(12)) and dataset.unseen_scenes == (9, 10, 11)
    np.testing.assert_array_equal(ev.seen, ev.scene < 9)
    assert ev.seen.sum() == 90 and tr.seen.all()
    # styles cycle, every style is seen in training
    assert dataset.scene_styles[:4] == ("downtown", "residential", "park", "waterfront")
    assert set(dataset.scene_styles[:9]) == set(dataset.scene_styles)
    # eval tasks differ from training tasks of the same scene
    for i in range(ev.num_tasks):
        same = (tr.scene == ev.scene[i]) & (tr.target == ev.target[i])
        if same.any():
            d = np.linalg.norm(tr.start[same] - ev.start[i], axis=1)
            assert d.min() >= dataset.config.min_task_separation - 1e-4
    # several target classes are asked for
    assert len(set(ev.target.tolist())) >= 6


def test_deterministic_and_seeded():
    kw = dict(num_train_scenes=2, tasks_per_train_scene=2, num_unseen_scenes=1,
              tasks_per_eval_scene=2, spec=SMALL)
    a, b, c = make_dataset(3, **kw), make_dataset(3, **kw), make_dataset(4, **kw)
    np.testing.assert_array_equal(a.labels, b.labels)
    for x, y in zip(a.eval_tasks + a.train_tasks, b.eval_tasks + b.train_tasks, strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.eval_descriptions == b.eval_descriptions
    assert not np.array_equal(a.labels, c.labels)
    assert not np.array_equal(a.train_tasks.start, c.train_tasks.start)
    # more training scenes on request; seen eval scenes capped at 9
    assert a.num_scenes == 3 and a.eval_scenes == (0, 1, 2)


def test_sample_tasks_direct_and_errors():
    scene = build_scene(2, "waterfront", SMALL)
    got = tasks.sample_tasks(scene, 4, seed=[1, 2], scene_index=7, split="eval", seen=False)
    assert len(got) == 4 and all(t.scene == 7 and t.split == "eval" and not t.seen for t in got)
    again = tasks.sample_tasks(scene, 4, seed=[1, 2], scene_index=7, split="eval", seen=False)
    for x, y in zip(got, again, strict=True):
        np.testing.assert_array_equal(x.start, y.start)
        assert x.target == y.target and x.geodesic == y.geodesic
    d = got[0].to_json(task_id=3)
    assert d["id"] == 3 and d["target_name"] == CLASSES[got[0].target]
    assert d["num_targets"] == len(d["targets"]) and d["yaw_deg"] in (0, 90, 180, 270)
    impossible = TaskConfig(distance=(500.0, 600.0))
    with pytest.raises(RuntimeError, match="tasks after"):
        tasks.sample_tasks(scene, 1, seed=0, config=impossible, max_tries=50)


# ------------------------------------------------------------------------------------------
# Geodesic distance
# ------------------------------------------------------------------------------------------


def maze() -> np.ndarray:
    """A one-layer maze at 1 m voxels: floor (z = 0) and ceiling (z = 2) solid, the free layer
    z = 1 split by a wall along y = 2 for x = 0..2; the gap is x = 3..4.

        x\\y  0 1 2 3 4
         0    S . # . G
         1    . . # . .
         2    . . # . .
         3    . . . . .
         4    . . . . .
    """
    lab = np.zeros((5, 5, 3), np.uint8)
    lab[:, :, 0] = lab[:, :, 2] = class_id("grass")
    lab[0:3, 2, 1] = class_id("building")
    return lab


def test_geodesic_maze_known_shortest_path():
    lab = maze()
    start, goal = (0.5, 0.5, 1.5), (0.5, 4.5, 1.5)
    # S -> (3,1): 2 + sqrt 2; (3,1) -> (3,2) -> (3,3): 2 (the diagonals around the wall's end
    # would cut its corner); (3,3) -> G: 2 + sqrt 2.
    expected = 6.0 + 2.0 * math.sqrt(2.0)
    for method in ("scipy", "numpy"):
        got = geodesic_distance(lab, 1.0, start, [goal], radius=0.5, cell_size=1.0,
                                method=method)
        assert got == pytest.approx(expected, abs=1e-9), method
    # a success radius lets the path stop early: the goal set is every cell within 1.5 m of G,
    # so (3, 3) -> (1, 3) ends it
    got = geodesic_distance(lab, 1.0, start, [goal], radius=1.5, cell_size=1.0)
    assert got == pytest.approx(expected - math.sqrt(2.0), abs=1e-9)
    # the start's offset from its cell centre is added
    got = geodesic_distance(lab, 1.0, (0.5, 0.8, 1.5), [goal], radius=0.5, cell_size=1.0)
    assert got == pytest.approx(expected + 0.3, abs=1e-9)
    # closing the gap makes the goal unreachable; a start inside the wall has no distance
    closed = lab.copy()
    closed[:, 2, 1] = class_id("building")
    assert geodesic_distance(closed, 1.0, start, [goal], 0.5, 1.0) == math.inf
    assert geodesic_distance(lab, 1.0, (1.5, 2.5, 1.5), [goal], 0.5, 1.0) == math.inf


def test_geodesic_coarse_cells_and_open_space():
    # open space: the geodesic is at least the straight line minus the radius, and a straight
    # axis-aligned run is exact
    lab = np.zeros((40, 10, 10), np.uint8)
    lab[:, :, 0] = class_id("grass")
    start, goal = np.array([3.0, 5.0, 5.0]), np.array([37.0, 5.0, 5.0])
    got = geodesic_distance(lab, 1.0, start, [goal], radius=2.0, cell_size=2.0)
    # start cell centre (3, 5, 5): offset 0; goal cells within 2 m of x = 37: centre x = 35
    assert got == pytest.approx(32.0)
    with pytest.raises(ValueError, match="multiple"):
        geodesic_distance(lab, 1.0, start, [goal], cell_size=1.5)


def test_distance_field_scipy_matches_numpy():
    rng = np.random.default_rng(0)
    free = rng.random((12, 11, 6)) > 0.3
    goal = np.zeros_like(free)
    goal[rng.integers(12, size=3), rng.integers(11, size=3), rng.integers(6, size=3)] = True
    a = distance_field(free, goal, 2.0, method="scipy")
    b = distance_field(free, goal, 2.0, method="numpy")
    np.testing.assert_allclose(a, b, rtol=1e-12)
    assert np.isfinite(a).sum() > 50 and np.all(np.isinf(a[~free]))
    assert np.all(distance_field(free, np.zeros_like(free), 2.0) == np.inf)


def test_oracle_caches_per_key():
    scene = build_scene(1, "park", SMALL)
    oracle = GeodesicOracle(scene.labels, 1.0, 2.0, 38.0)
    tents = scene.instances("tent")
    f1 = oracle.field(tents, key="tent")
    assert oracle.field(np.zeros((0, 3)), key="tent") is f1
    assert oracle.free.shape == (48, 48, 16)


# ------------------------------------------------------------------------------------------
# Dataset directory
# ------------------------------------------------------------------------------------------


def test_save_load_round_trip(dataset, saved):
    back = load_dataset(saved)
    np.testing.assert_array_equal(back.labels, dataset.labels)
    assert back.labels.dtype == np.uint8
    for x, y in zip(back.train_tasks + back.eval_tasks,
                    dataset.train_tasks + dataset.eval_tasks, strict=True):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    assert back.train_descriptions == dataset.train_descriptions
    assert back.eval_descriptions == dataset.eval_descriptions
    assert back.spec == dataset.spec and back.config == dataset.config
    assert back.scene_styles == dataset.scene_styles and back.scene_seeds == dataset.scene_seeds
    assert back.train_scenes == dataset.train_scenes
    assert back.eval_scenes == dataset.eval_scenes and back.seed == dataset.seed
    for a, b in zip(back.objects, dataset.objects, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_allclose(a[k], b[k], atol=1e-3)
    records = json.loads((saved / "tasks.json").read_text())["tasks"]
    assert len(records) == 156 and records[0]["split"] == "train" and records[-1]["split"] == "eval"
    assert {r["seen"] for r in records if r["scene"] >= 9} == {False}
    meta = json.loads((saved / "meta.json").read_text())
    assert meta["classes"] == list(CLASSES) and meta["spec"]["shape"] == [96, 96, 32]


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
    # truncated npz
    path = broken_copy(saved, tmp_path / "trunc")
    data = (path / "scenes.npz").read_bytes()
    (path / "scenes.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="scenes.npz"):
        load_dataset(path)
    # garbage json
    path = broken_copy(saved, tmp_path / "json")
    (path / "tasks.json").write_text('{"format_version": 1, "tasks": [')
    with pytest.raises(ValueError, match="tasks.json.*JSON"):
        load_dataset(path)
    # wrong version
    path = broken_copy(saved, tmp_path / "version")
    meta = json.loads((path / "meta.json").read_text())
    meta["format_version"] = 99
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="format_version 99"):
        load_dataset(path)
    # labels of the wrong shape
    path = broken_copy(saved, tmp_path / "shape")
    np.savez_compressed(path / "scenes.npz", labels=np.zeros((12, 8, 8, 8), np.uint8))
    with pytest.raises(ValueError, match="scenes.npz.*labels"):
        load_dataset(path)
    # a task pointing at a scene that does not exist; one with a missing field
    path = broken_copy(saved, tmp_path / "scene")
    data = json.loads((path / "tasks.json").read_text())
    data["tasks"][5]["scene"] = 40
    (path / "tasks.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="task 5: scene 40"):
        load_dataset(path)
    del data["tasks"][6]["geodesic"]
    data["tasks"][5]["scene"] = 0
    (path / "tasks.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="task 6: missing"):
        load_dataset(path)
    # a task whose targets disagree with num_targets
    data = json.loads((saved / "tasks.json").read_text())
    data["tasks"][2]["num_targets"] += 1
    (path / "tasks.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="task 2: num_targets"):
        load_dataset(path)


def test_cli(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = tasks.main(["build", str(out), "--seed", "2", "--shape", "96", "96", "32",
                     "--num-train-scenes", "2", "--tasks-per-train-scene", "1",
                     "--num-unseen-scenes", "1", "--tasks-per-eval-scene", "1", "-q"])
    assert rc == 0 and "wrote" in capsys.readouterr().out
    ds = load_dataset(out)
    assert ds.train_tasks.num_tasks == 2 and ds.eval_tasks.num_tasks == 3 and ds.seed == 2
    assert tasks.main(["info", str(out)]) == 0
    assert "3 scenes" in capsys.readouterr().out
    assert tasks.main(["info", str(tmp_path / "missing")]) == 1
    assert "does not exist" in capsys.readouterr().err
