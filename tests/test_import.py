"""Scenes from a user's 3D data (`apex_jax.sim.scenes.importer`, `cli.tasks import-scene`): a
plaza built here from primitives (a building, a fountain, trees, benches on a paved ground) as a
GLB and as a labelled point cloud sampled from the same primitives; voxel counts against the
primitives' volumes, instances, tasks on the imported scene flown by the evaluation runner, and
a one-line error for every bad input."""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest
import trimesh
from tiny import TASKS

from apex_jax.agent import methods
from apex_jax.cli import tasks as tasks_cli
from apex_jax.experiments import evaluation
from apex_jax.sim.env import AerialObjectNav
from apex_jax.sim.scenes import COLOURS, class_id, importer
from apex_jax.sim.tasks import load_dataset
from apex_jax.sim.tasks.dataset import scene_dataset

S = 1.0  # voxel size, metres

# Primitives of the plaza (z up, metres): (node name, kind, size, centre). Offsets avoid voxel
# faces, so no voxel centre lies on a primitive's surface.
PRIMITIVES = (
    ("building_a", "box", (20.3, 16.2, 12.4), (30.3, 60.2, 6.2)),
    ("building_b", "box", (12.1, 24.4, 18.2), (72.2, 28.4, 9.1)),
    ("fountain", "cylinder", (3.1, 1.6), (55.4, 55.3, 0.8)),
    ("tree_1", "sphere", (3.2,), (20.6, 20.3, 6.3)),
    ("tree_2", "sphere", (2.7,), (80.2, 75.6, 5.7)),
    ("bench_1_red", "box", (2.1, 0.6, 0.5), (52.4, 48.3, 0.25)),
    ("bench_2_blue", "box", (2.1, 0.6, 0.5), (61.3, 57.4, 0.25)),
    ("bench_3_green", "box", (2.1, 0.6, 0.5), (45.2, 70.3, 0.25)),
    ("bench_4_green", "box", (2.1, 0.6, 0.5), (66.4, 40.2, 0.25)),
)
"""Within a class, in the order of their names: the importer's order of instances."""
CLASS = {"building": "building", "fountain": "fountain", "tree": "tree", "bench": "bench"}
NAME_MAP = {
    "classes": {"ground": "plaza", **{f"{k}*": v for k, v in CLASS.items()}},
    "colours": {"*red*": "red", "*blue*": "blue", "*green*": "green"},
}


def _mesh(kind, size, centre):
    if kind == "box":
        mesh = trimesh.creation.box(extents=size)
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=size[0], height=size[1], sections=48)
    else:
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=size[0])
    return mesh.apply_translation(centre)


def _volume_and_area(kind, size):
    if kind == "box":
        x, y, z = size
        return x * y * z, 2 * (x * y + y * z + x * z)
    if kind == "cylinder":
        r, h = size
        return math.pi * r * r * h, 2 * math.pi * r * (r + h)
    return 4 / 3 * math.pi * size[0] ** 3, 4 * math.pi * size[0] ** 2


def _plaza_glb(path, y_up=True):
    scene = trimesh.Scene()
    ground = trimesh.creation.box(extents=(100.0, 100.0, 0.4)).apply_translation((50, 50, -0.2))
    for name, mesh in [("ground", ground)] + [(n, _mesh(k, s, c)) for n, k, s, c in PRIMITIVES]:
        if y_up:  # glTF's convention: (x, y, z) z up is (x, z, -y)
            mesh = mesh.copy()
            mesh.vertices = np.stack(
                [mesh.vertices[:, 0], mesh.vertices[:, 2], -mesh.vertices[:, 1]], 1
            )
        scene.add_geometry(mesh, node_name=name, geom_name=name)
    scene.export(str(path))
    return path


def _name_map(tmp_path, **changes):
    """A name map file of its own: NAME_MAP with `changes`."""
    path = tmp_path / f"names-{len(list(tmp_path.glob('names-*.json')))}.json"
    path.write_text(json.dumps({**NAME_MAP, **changes}))
    return path


@pytest.fixture(scope="module")
def plaza(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plaza")
    glb = _plaza_glb(folder / "plaza.glb")
    names = importer.load_name_map(_name_map(folder))
    return folder, glb, importer.import_scene(glb, names, voxel_size=S, ground=0.0)


def _count(scene, name, value=None):
    mine = scene.labels == class_id(name)
    if value is not None:
        mine &= scene.instance_ids == value
    return int(mine.sum())


def test_mesh_voxels_hold_the_primitives(plaza):
    """Thick parts: voxel volume within half a voxel of shell (A s / 2) of the primitive's;
    thin benches (0.5 m: no voxel centre inside): a few voxels each, where they stand; each
    part its own instance; the paved ground under everything; glTF's y-up read as z-up."""
    _, _, scene = plaza
    assert scene.spec.voxel_size == S and scene.spec.shape[:2] == (100, 100)
    g = scene.spec.ground_layers
    assert np.all(scene.labels[:, :, :g] == class_id("plaza"))
    for kind in ("building", "tree"):
        assert len(scene.objects[kind]) == 2
    for value, (name, kind, size, _) in enumerate(
        [p for p in PRIMITIVES if p[0].startswith("building")], start=1
    ):
        volume, area = _volume_and_area(kind, size)
        assert abs(_count(scene, "building", value) * S**3 - volume) <= area * S / 2, name
    for kind, name in (("cylinder", "fountain"), ("sphere", "tree")):
        wanted = [p for p in PRIMITIVES if p[1] == kind]
        volume = sum(_volume_and_area(kind, p[2])[0] for p in wanted)
        area = sum(_volume_and_area(kind, p[2])[1] for p in wanted)
        assert abs(_count(scene, name) * S**3 - volume) <= area * S / 2, name
    benches = [p for p in PRIMITIVES if p[0].startswith("bench")]
    centres = scene.objects["bench"]
    assert len(centres) == len(benches)
    for value, (name, _, _, centre) in enumerate(benches, start=1):
        cells = np.argwhere((scene.labels == class_id("bench")) & (scene.instance_ids == value))
        assert 1 <= len(cells) <= 3 * 2 * 2, name  # within its box grown to whole voxels
        assert np.all(cells[:, 2] == g), name  # standing on the ground
        # the object centre the tasks use lies within a voxel of the primitive's
        assert np.all(np.abs(centres[value - 1, :2] - np.array(centre[:2])) <= S), name
    assert [COLOURS[c] for c in scene.colours["bench"]] == ["red", "blue", "green", "green"]


def test_point_clouds_match_the_mesh(plaza, tmp_path):
    """Points sampled inside every primitive (and on the ground), labelled by integer ids with
    instances, from an NPZ and from a PLY: the same classes and instances as the mesh, each
    thick object's voxels within one voxel of shell (A s) of its volume."""
    _, _, mesh_scene = plaza
    rng = np.random.default_rng(0)
    ids = {"ground": 0, "building": 1, "fountain": 2, "tree": 3, "bench": 4}
    points, label, instance = [], [], []
    ground = rng.uniform([0, 0, -0.4], [100, 100, 0], (60_000, 3))
    points.append(ground)
    label += [0] * len(ground)
    instance += [0] * len(ground)
    for k, (name, kind, size, centre) in enumerate(PRIMITIVES, start=1):
        volume = _volume_and_area(kind, size)[0]
        count = max(int(40 * volume), 200)
        if kind == "box":
            p = rng.uniform(-0.5, 0.5, (count, 3)) * size
        elif kind == "cylinder":
            r = size[0] * np.sqrt(rng.uniform(0, 1, count))
            a = rng.uniform(0, 2 * math.pi, count)
            p = np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(-0.5, 0.5, count) * size[1]], 1)
        else:
            p = rng.uniform(-1, 1, (count * 2, 3))
            p = p[np.linalg.norm(p, axis=1) <= 1][:count] * size[0]
        points.append(p + centre)
        label += [ids[CLASS[name.split("_")[0]]]] * len(p)
        instance += [k] * len(p)
    points = np.concatenate(points)
    label, instance = np.array(label), np.array(instance)
    names = _name_map(tmp_path, classes={str(v): CLASS.get(k, "plaza") for k, v in ids.items()})
    npz = tmp_path / "plaza.npz"
    np.savez(npz, points=points, label=label, instance=instance)
    ply = tmp_path / "plaza.ply"
    rows = np.column_stack([points, label, instance])
    header = (
        f"ply\nformat ascii 1.0\nelement vertex {len(points)}\nproperty float x\n"
        "property float y\nproperty float z\nproperty int label\nproperty int instance\n"
        "end_header"
    )
    np.savetxt(ply, rows, fmt=["%.4f"] * 3 + ["%d", "%d"], header=header, comments="")
    name_map = importer.load_name_map(names)
    for path in (npz, ply):
        scene = importer.import_scene(path, name_map, voxel_size=S, ground=0.0)
        assert scene.spec.shape == mesh_scene.spec.shape
        assert {k: len(v) for k, v in scene.objects.items()} == {
            k: len(v) for k, v in mesh_scene.objects.items()
        }
        for name, kind, size, _ in PRIMITIVES[:5]:
            cls = CLASS[name.split("_")[0]]
            volume, area = _volume_and_area(kind, size)
            same = [p[0] for p in PRIMITIVES if CLASS[p[0].split("_")[0]] == cls]
            value = same.index(name) + 1
            assert abs(_count(scene, cls, value) * S**3 - volume) <= area * S, (path.suffix, name)


def test_tasks_on_an_imported_scene_are_certified_and_flown(plaza):
    """The task rules sample evaluation and training tasks on the imported scene (routes
    certified), and the evaluation runner flies the oracle on it to the goal."""
    _, _, scene = plaza
    config = TASKS  # the small view camera of tests/tiny.py, goals 15-45 m away
    dataset, refused = scene_dataset(scene, config, eval_tasks=2, train_tasks=2, seed=1)
    assert dataset.eval_tasks.num_tasks == 2 and dataset.train_tasks.num_tasks >= 1
    assert refused["eval"]["tried"] >= 2 and np.all(dataset.eval_tasks.route_length > 0)
    assert np.all(dataset.eval_tasks.seen)
    flight = evaluation.EvalConfig(
        max_steps=30, camera=config.view_camera, detector_camera=None, grounding="detector"
    )
    env = AerialObjectNav(dataset, "eval", evaluation.eval_env_config(flight))
    act, grounding = methods.actor("oracle", env)
    assert grounding == "detector"
    record, rollout, _ = evaluation.evaluate(env, act, [0, 1], jax.random.PRNGKey(0), flight)
    assert rollout.detected.any() and record.success.any()


def test_the_cli_writes_a_dataset_the_project_reads(plaza, tmp_path, capsys):
    folder, glb, _ = plaza
    out = tmp_path / "suite"
    code = tasks_cli.main(
        [
            "import-scene",
            str(glb),
            "--labels",
            str(_name_map(tmp_path)),
            "--out",
            str(out),
            "--tier",
            "apex-v1",
            "--eval-tasks",
            "1",
            "--train-tasks",
            "1",
            "--ground",
            "0",
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "100 x 100 x 64 voxels of 1.0 m" in printed and "bench 4" in printed
    assert "eval: 1 of 1 tasks from" in printed
    dataset = load_dataset(out)
    assert dataset.num_scenes == 1 and dataset.eval_tasks.num_tasks == 1
    assert dataset.scene_styles == ("imported:plaza.glb",)


def _bad(tmp_path, capsys, argv) -> str:
    out = tmp_path / "never"
    code = tasks_cli.main(["import-scene", *argv, "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and err.startswith("error: "), err
    assert not out.exists()
    return err


def test_bad_inputs_are_one_line_errors(plaza, tmp_path, capsys):
    folder, glb, _ = plaza
    names = _name_map(tmp_path)
    assert "no such file" in _bad(
        tmp_path, capsys, [str(tmp_path / "none.glb"), "--labels", str(names)]
    )
    assert "no such name map" in _bad(
        tmp_path, capsys, [str(glb), "--labels", str(tmp_path / "x.json")]
    )
    (tmp_path / "scene.fbx").write_text("x")
    assert "unknown format" in _bad(
        tmp_path, capsys, [str(tmp_path / "scene.fbx"), "--labels", str(names)]
    )
    faceless = tmp_path / "points.obj"
    faceless.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    assert "no faces" in _bad(tmp_path, capsys, [str(faceless), "--labels", str(names)])
    nan = tmp_path / "nan.obj"
    nan.write_text("o bench_nan\nv 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    assert "not finite" in _bad(tmp_path, capsys, [str(nan), "--labels", str(names)])
    nothing = _name_map(tmp_path, classes={"nothing*": "bench"}, default="ignore")
    assert "maps none of its" in _bad(tmp_path, capsys, [str(glb), "--labels", str(nothing)])
    partial = _name_map(tmp_path, classes={"bench*": "bench"})
    assert "gives no class to" in _bad(tmp_path, capsys, [str(glb), "--labels", str(partial)])
    unknown = _name_map(tmp_path, classes={"bench*": "sofa"})
    assert "not classes of CLASSES" in _bad(tmp_path, capsys, [str(glb), "--labels", str(unknown)])
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    assert "not valid JSON" in _bad(tmp_path, capsys, [str(glb), "--labels", str(broken)])
    assert "more than the renderer indexes" in _bad(
        tmp_path, capsys, [str(glb), "--labels", str(names), "--voxel-size", "0.05"]
    )
    # where the tier's rules find no task: the rule that refused, and how many candidates
    small = [str(glb), "--labels", str(names), "--crop", "40", "40", "70", "70"]
    err = _bad(tmp_path, capsys, [*small, "--tier", "apex-v2", "--eval-tasks", "1"])
    assert "no evaluation task in 600 candidate starts (refused: no goal in range 600)" in err
    no_goal = _name_map(tmp_path, classes={**NAME_MAP["classes"], "bench*": "ignore"})
    err = _bad(tmp_path, capsys, [str(glb), "--labels", str(no_goal), "--tier", "apex-v2"])
    assert "has no describable goal" in err


def test_the_committed_example_is_what_its_script_writes(tmp_path):
    """examples/plaza: plaza.glb and plaza.json are what make_plaza.py writes (glTF's y up),
    and importing them gives every object of the script its class."""
    import importlib.util
    from pathlib import Path

    folder = Path(__file__).parents[1] / "examples" / "plaza"
    spec = importlib.util.spec_from_file_location("make_plaza", folder / "make_plaza.py")
    assert spec is not None and spec.loader is not None
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    glb, names = script.write(tmp_path)
    assert json.loads(names.read_text()) == json.loads((folder / "plaza.json").read_text())
    ours, theirs = (
        trimesh.load(p, force="scene", process=False) for p in (glb, folder / "plaza.glb")
    )
    assert sorted(ours.geometry) == sorted(theirs.geometry)
    for name, mesh in ours.geometry.items():
        np.testing.assert_allclose(mesh.vertices, theirs.geometry[name].vertices, atol=1e-5)
    scene = importer.import_scene(
        folder / "plaza.glb", importer.load_name_map(folder / "plaza.json"), ground=0.0
    )
    made = {}
    for name, _ in script.objects():
        cls = importer.load_name_map(folder / "plaza.json").class_of((name,))
        if cls not in ("grass", "plaza", "road", "sand"):
            made[cls] = made.get(cls, 0) + 1
    assert {k: len(v) for k, v in scene.objects.items()} == made
    assert scene.spec.shape == (200, 200, 64)
