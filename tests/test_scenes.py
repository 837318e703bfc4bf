"""Procedural scenes (`apex_jax.sim.scenes`): class table, determinism, promised classes, and
context rules measured on the generated label grids."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from apex_jax.core.geometry import GridSpec
from apex_jax.sim import scenes
from apex_jax.sim.scenes import (
    CLASSES,
    GROUND_CLASSES,
    STYLE_CLASSES,
    STYLES,
    TARGETS,
    SceneSpec,
    build_scene,
    class_id,
    class_name,
    generate_scene,
    scene_summary,
)

SMALL = SceneSpec((96, 96, 32))
FULL = SceneSpec()


@functools.cache
def full_scene(style: str, seed: int) -> scenes.Scene:
    return build_scene(seed, style, FULL)


def ground_under(scene: scenes.Scene, centre) -> int:
    """Surface class of the column containing a centre (metres)."""
    s = scene.spec.voxel_size
    i, j = int(centre[0] // s), int(centre[1] // s)
    return int(scene.labels[i, j, scene.spec.ground_layers - 1])


def class_within(scene: scenes.Scene, centre, name: str, radius: float) -> bool:
    """Whether a voxel of class `name` has its centre within `radius` m (3D) of `centre`."""
    s = scene.spec.voxel_size
    c = np.asarray(centre, np.float64)
    lo = np.clip(np.floor((c - radius) / s).astype(int), 0, scene.labels.shape)
    hi = np.clip(np.floor((c + radius) / s).astype(int) + 1, 0, scene.labels.shape)
    sub = scene.labels[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    ax = [(np.arange(a, b) + 0.5) * s - x for a, b, x in zip(lo, hi, c, strict=True)]
    d2 = ax[0][:, None, None] ** 2 + ax[1][None, :, None] ** 2 + ax[2][None, None] ** 2
    return bool(np.any(sub[d2 <= radius * radius] == class_id(name)))


# ------------------------------------------------------------------------------------------
# Class table
# ------------------------------------------------------------------------------------------


def test_class_table():
    assert CLASSES[0] == "air"
    assert len(set(CLASSES)) == len(CLASSES) <= 256
    assert len(TARGETS) >= 10 and set(TARGETS) <= set(CLASSES)
    assert set(GROUND_CLASSES) <= set(CLASSES)
    for i, name in enumerate(CLASSES):
        assert class_id(name) == i and class_name(i) == name
    assert class_id("Beach_Chair") == class_id("beach chair")
    with pytest.raises(ValueError, match="unknown class"):
        class_id("spaceship")
    with pytest.raises(ValueError):
        class_name(len(CLASSES))
    for style in STYLES:
        assert set(STYLE_CLASSES[style]) <= set(CLASSES)


def test_spec_and_grid():
    g = scenes.grid(FULL)
    assert isinstance(g, GridSpec)
    assert g.shape == (320, 320, 64) and g.voxel_size == 1.0 and g.origin == (0.0, 0.0, 0.0)
    assert FULL.extent == (320.0, 320.0, 64.0) and FULL.surface_z == 2.0
    # larger than any episode's 200 x 200 x 50 m map region
    assert all(e > m for e, m in zip(FULL.extent, (200.0, 200.0, 50.0), strict=True))
    with pytest.raises(ValueError):
        SceneSpec((10, 10))
    with pytest.raises(ValueError):
        SceneSpec((10, 10, 10), voxel_size=0.0)
    with pytest.raises(ValueError, match="style"):
        build_scene(0, "moon", SMALL)
    with pytest.raises(ValueError, match="at least"):
        build_scene(0, "park", SceneSpec((32, 32, 16)))


# ------------------------------------------------------------------------------------------
# Determinism and variety
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("style", STYLES)
def test_deterministic(style):
    a, b = build_scene(7, style, SMALL), build_scene(7, style, SMALL)
    np.testing.assert_array_equal(a.labels, b.labels)
    assert a.objects.keys() == b.objects.keys()
    for k in a.objects:
        np.testing.assert_array_equal(a.objects[k], b.objects[k])
    np.testing.assert_array_equal(generate_scene(7, style, SMALL), a.labels)
    c = build_scene(8, style, SMALL)
    assert not np.array_equal(a.labels, c.labels)


def test_styles_differ():
    labels = [generate_scene(3, style, SMALL) for style in STYLES]
    for i in range(len(labels)):
        for j in range(i + 1, len(labels)):
            assert not np.array_equal(labels[i], labels[j])
    # styles differ in kind, not only in layout: their class mixes differ
    mixes = [frozenset(scene_summary(lab)) for lab in labels]
    assert len(set(mixes)) == len(STYLES)


@pytest.mark.parametrize("style", STYLES)
@pytest.mark.parametrize("seed", [0, 1])
def test_promised_classes(style, seed):
    scene = full_scene(style, seed)
    summary = scene_summary(scene.labels)
    missing = [c for c in STYLE_CLASSES[style] if c not in summary]
    assert not missing, f"{style} seed {seed} lacks {missing}"
    # every promised object class is also recorded as objects (ground classes are not objects;
    # roofs are recorded as part of their house)
    for c in STYLE_CLASSES[style]:
        if c not in GROUND_CLASSES and c != "roof":
            assert len(scene.instances(c)) > 0, c
    assert sum(summary.values()) == scene.labels.size


@pytest.mark.parametrize("style", STYLES)
def test_layout_and_objects(style):
    scene = full_scene(style, 0)
    lab, spec = scene.labels, scene.spec
    assert lab.dtype == np.uint8 and lab.shape == spec.shape and lab.flags.c_contiguous
    g = spec.ground_layers
    ground_ids = [class_id(c) for c in GROUND_CLASSES]
    # the ground layers are ground everywhere; ground classes never float above them
    assert np.isin(lab[:, :, :g], ground_ids).all()
    assert not np.isin(lab[:, :, g:], ground_ids).any()
    assert (lab[:, :, :g] == lab[:, :, g - 1 : g]).all()  # the surface class repeats downwards
    assert (lab[:, :, -1] == 0).all()  # nothing reaches the top of the grid
    lo, hi = np.zeros(3), np.array(spec.extent)
    for name, centres in scene.objects.items():
        assert centres.dtype == np.float32 and centres.shape[1] == 3
        assert len(centres) <= scenes.MAX_INSTANCES
        assert np.all((centres > lo) & (centres < hi)), name
        for c in centres[:20]:
            # each recorded object is made of its class (a pool lies in the ground layer)
            assert class_within(scene, c, name, 2.5), (name, c)


@pytest.mark.parametrize("style", STYLES)
def test_instance_grid_and_colours(style):
    """Every voxel of a placed target object carries 1 + its index in objects[class], whose
    centre is the voxels' bounding-box centre; air carries 0; each rare colour names at most one
    instance of its class; the colour table looks the pairs up; colours are seeded."""
    scene = build_scene(5, style, SMALL)
    assert scene.instance_ids.shape == scene.labels.shape
    assert scene.instance_ids.dtype == np.uint8 and not scene.instance_ids[scene.labels == 0].any()
    table = scenes.colour_table(scene.colours)
    for name in TARGETS:
        centres = scene.objects.get(name)
        if centres is None or not len(centres):
            continue
        mask = scene.labels == class_id(name)
        values = scene.instance_ids[mask]
        assert values.min() >= 1 and values.max() <= len(centres)
        where = np.argwhere(mask)
        for value in np.unique(values)[:10]:
            voxels = where[values == value]
            box = (voxels.min(axis=0) + voxels.max(axis=0) + 1) / 2.0
            np.testing.assert_allclose(box[:2], centres[value - 1][:2], atol=1e-4)
        if name in scenes.COLOUR_PALETTES:
            colours = scene.colours[name]
            assert colours.shape == (len(centres),) and colours.min() >= 1
            common, rare = scenes.COLOUR_PALETTES[name]
            for colour in rare:
                assert np.sum(colours == scenes.COLOURS.index(colour)) <= 1
            np.testing.assert_array_equal(table[class_id(name), 1 : 1 + len(centres)], colours)
        assert table[class_id(name), 0] == 0
    again = build_scene(5, style, SMALL)
    for name in scene.colours:
        np.testing.assert_array_equal(again.colours[name], scene.colours[name])


def test_other_voxel_size():
    spec = SceneSpec((48, 48, 16), voxel_size=2.0)
    scene = build_scene(0, "park", spec)
    assert scene.labels.shape == (48, 48, 16)
    assert spec.ground_layers == 1
    assert {"tree", "water", "tent"} <= set(scene_summary(scene.labels))
    assert np.all(scene.instances("tree") < 96.0)


def test_connected_instances():
    scene = full_scene("downtown", 0)
    recorded = scene.instances("fountain")
    found = scenes.instances(scene.labels, "fountain")
    assert len(found) == len(recorded) > 0
    for c in recorded:
        assert np.min(np.linalg.norm(found[:, :2] - c[:2], axis=1)) < 1.0
    np.testing.assert_array_equal(scenes.instances(scene, "fountain"), recorded)


# ------------------------------------------------------------------------------------------
# Context: targets stand where they make sense
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_tents_near_trees_and_campfires_on_grass(seed):
    for scene in (full_scene("park", seed), build_scene(seed, "park", SMALL)):
        tents = scene.instances("tent")
        assert len(tents) > 0
        for t in tents:
            assert class_within(scene, t, "tree", 15.0), t
            assert CLASSES[ground_under(scene, t)] in ("grass", "dirt")
        for f in scene.instances("campfire"):
            assert class_within(scene, f, "tent", 10.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_beach_objects_on_sand_and_boats_on_water(seed):
    scene = full_scene("waterfront", seed)
    sand, water = class_id("sand"), class_id("water")
    for name in ("umbrella", "beach chair"):
        assert len(scene.instances(name)) > 0
        for u in scene.instances(name):
            assert ground_under(scene, u) == sand, (name, u)
    for s in ("waterfront", "park"):
        boats = full_scene(s, seed).instances("boat")
        assert len(boats) > 0
        for b in boats:
            assert ground_under(full_scene(s, seed), b) == water, (s, b)
    for u in scene.instances("umbrella"):
        assert class_within(scene, u, "water", 60.0)


@pytest.mark.parametrize("style", STYLES)
def test_vehicles_on_roads_or_driveways(style):
    scene = full_scene(style, 0)
    ok = {class_id("road"), class_id("driveway")}
    for name in ("car", "bus"):
        for c in scene.instances(name):
            assert ground_under(scene, c) in ok, (style, name, c)


def test_gardens_and_plazas():
    res = full_scene("residential", 0)
    for p in res.instances("pool"):
        assert ground_under(res, p) == class_id("pool")
        assert class_within(res, p, "house", 25.0)
    for s in res.instances("sandbox"):
        assert CLASSES[ground_under(res, s)] in ("grass", "sand")
    assert any(ground_under(res, c) == class_id("driveway") for c in res.instances("car"))
    down = full_scene("downtown", 0)
    for f in down.instances("fountain"):
        assert ground_under(down, f) == class_id("plaza")
    for lp in down.instances("lamp post"):
        assert CLASSES[ground_under(down, lp)] in ("sidewalk", "plaza")
    park = full_scene("park", 0)
    for pg in park.instances("playground"):
        assert class_within(park, pg, "sandbox", 15.0)


def test_realistic_sizes():
    scene = full_scene("downtown", 0)
    heights = []
    s = scene.spec.voxel_size
    g = scene.spec.ground_layers
    building = scene.labels == class_id("building")
    for c in scene.instances("building"):
        i, j = int(c[0] // s), int(c[1] // s)
        heights.append((np.flatnonzero(building[i, j]).max() + 1 - g) * s)
    assert min(heights) >= 15.0 - 1e-6 and max(heights) <= 60.0 + 1e-6
    car = scene.labels == class_id("car")
    c = scene.instances("car")[0]
    i, j, k = (np.asarray(c) // s).astype(int)
    assert car[i, j].sum() == 2  # 1.5 m rounds to two 1 m voxels
