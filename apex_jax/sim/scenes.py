"""Deterministic procedural worlds: the project's class table and uint8 label grids.

Scene frame (docs/architecture.md, "Conventions"): right-handed, metres, x east, y north, z up,
origin (0, 0, 0) at the scene's low corner; voxel (i, j, k) covers [i s, (i + 1) s) x [j s, (j + 1)
s) x [k s, (k + 1) s) with s = `SceneSpec.voxel_size` (`grid(spec)` is the matching `GridSpec`).
A label grid is `uint8[X, Y, Z]`; label 0 is air (empty space), any other label is a solid voxel
of class `CLASSES[label]`. The bottom `SceneSpec.ground_layers` layers are ground (the surface
class of each column repeated downwards: grass, road, water, a pool, ...), so the ground surface
lies at z = `SceneSpec.surface_z` (2 m by default) and everything above it starts as air.

`build_scene(seed, style, spec)` returns a `Scene`: the labels and the centre of every placed
object per class (metres, scene frame: the centre of the object's voxel bounding box), so that
tasks and success checks do not need connected components. `generate_scene` returns the labels
only. Generation is NumPy slicing driven by `np.random.default_rng(seed)` and a per-style seed
offset, fully deterministic in (seed, style, spec); each style lays out its world in a canonical
frame and then applies a seeded mirror / 90-degree symmetry, so shorelines, roads and parks face
every direction across seeds.

Styles (`STYLES`), each with the classes it always contains (`STYLE_CLASSES`):
- "downtown": a street grid (roads with sidewalks), blocks of 15-60 m buildings on paved lots,
  plazas with a fountain, benches, lamp posts and trees; cars parked along the kerbs, buses.
- "residential": a sparser street grid; lots with a house (walls + roof), a driveway with a car,
  gardens with pools, sandboxes, playgrounds, picnic tables, trees and fences; pocket parks.
- "park": lawns, dirt paths, tree clusters with campsites (tents next to trees, campfires, picnic
  tables), a pond with boats and a pier, a playground on sand with a sandbox, benches, lamp
  posts, and a road with parked cars along one edge.
- "waterfront": water behind a wavy shoreline, a sand beach with umbrellas and beach chairs,
  piers with moored boats and boats on the water, a promenade (sidewalk + road with cars and
  buses, lamp posts, benches) and a strip of buildings, houses and trees behind it.

Context is placed so that it predicts the target: tents stand within a few metres of a tree,
umbrellas and beach chairs stand on sand, boats float on water, cars stand on roads or
driveways, pools lie in gardens next to houses, fountains on plazas, sandboxes next to
playgrounds. Object sizes are realistic (car 4.5 x 2 x 1.5 m, bus 12 x 2.5 x 3.2 m, tent
3 x 3 x 2 m, umbrella 2.5 m wide and 2.5 m tall, buildings 15-60 m tall, trees a trunk plus a
4-8 m canopy blob) and rounded to whole voxels (at least one voxel per axis).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from apex_jax.core.geometry import GridSpec

__all__ = [
    "AIR",
    "CLASSES",
    "COLOUR_PALETTES",
    "COLOURS",
    "GROUND_CLASSES",
    "MAX_INSTANCES",
    "MIN_EXTENT",
    "STYLE_CLASSES",
    "STYLES",
    "TARGETS",
    "build_scene",
    "class_id",
    "class_name",
    "colour_table",
    "generate_scene",
    "grid",
    "instances",
    "paint_colours",
    "Scene",
    "scene_summary",
    "SceneSpec",
]

# --------------------------------------------------------------------------------------------
# Class table
# --------------------------------------------------------------------------------------------

CLASSES: tuple[str, ...] = (
    "air",  # 0: empty space, never an object
    # ground surface classes (the bottom layers of the grid)
    "grass",
    "road",
    "sidewalk",
    "sand",
    "water",
    "plaza",
    "dirt",
    "driveway",
    # structures
    "building",
    "house",
    "roof",
    "fence",
    "pier",
    # vegetation (trunk and canopy share the class)
    "tree",
    # target and context objects
    "car",
    "bus",
    "tent",
    "umbrella",
    "beach chair",
    "playground",
    "sandbox",
    "bench",
    "boat",
    "pool",
    "picnic table",
    "fountain",
    "lamp post",
    "campfire",
)
"""Every class of the project; a class's id is its index (uint8). Id 0 is air."""

TARGETS: tuple[str, ...] = CLASSES[CLASSES.index("car") :]
"""The categories a task may ask for."""

GROUND_CLASSES: tuple[str, ...] = (
    "grass",
    "road",
    "sidewalk",
    "sand",
    "water",
    "plaza",
    "dirt",
    "driveway",
    "pool",
)
"""Classes that occur as ground surface (a pool is flush with the ground)."""

STYLES: tuple[str, ...] = ("downtown", "residential", "park", "waterfront")

COLOURS: tuple[str, ...] = (
    "none",
    "white",
    "black",
    "grey",
    "red",
    "blue",
    "green",
    "yellow",
    "orange",
    "purple",
    "pink",
    "brown",
)
"""Colour ids of object instances (u8): 0 "none" (the class has no colour attribute), 1.. the
colours an instance of a coloured target class is painted in (`COLOUR_PALETTES`)."""

MIN_EXTENT = 48.0
"""Smallest horizontal scene size (m) the styles can lay out."""

MAX_INSTANCES = 255
"""The generator places at most this many objects of one class in a scene, so that an object's
instance value (1 + its index within its class) fits the uint8 instance grid."""

COLOUR_PALETTES: dict[str, tuple[dict[str, float], tuple[str, ...]]] = {
    "car": (
        {"white": 0.3, "black": 0.25, "grey": 0.25, "blue": 0.2},
        ("red", "green", "yellow", "orange", "purple", "pink", "brown"),
    ),
    "bus": ({"white": 0.5, "blue": 0.5}, ("red", "yellow", "green", "orange", "purple")),
    "tent": ({"green": 0.5, "grey": 0.5}, ("orange", "red", "blue", "yellow", "purple", "pink")),
    "umbrella": (
        {"white": 0.5, "blue": 0.5},
        ("red", "yellow", "green", "orange", "purple", "pink"),
    ),
    "beach chair": ({"white": 0.5, "blue": 0.5}, ("red", "green", "yellow", "orange", "pink")),
    "bench": (
        {"green": 0.4, "black": 0.3, "grey": 0.3},
        ("red", "white", "blue", "yellow", "brown"),
    ),
    "boat": ({"white": 0.6, "blue": 0.4}, ("red", "yellow", "green", "orange", "black")),
    "playground": ({"blue": 1.0}, ("red", "yellow", "green", "orange")),
    "picnic table": ({"grey": 0.5, "green": 0.5}, ("red", "blue", "black")),
    "sandbox": ({"yellow": 1.0}, ("red", "blue", "green")),
    "fountain": ({"grey": 0.5, "white": 0.5}, ("blue", "green", "pink")),
}
"""Colours of each coloured target class: (common colours with their weights, rare colours).
Most instances wear a common colour; a few, one per rare colour, wear a rare one that no other
instance of the class has, so that "the red car" names one car of the scene and every other car
is a distractor of another colour. Target classes absent here (pool, lamp post, campfire) are
uncoloured (colour 0): a task can name one of them only where it is the only instance of its
class in the scene. (A lamp post is 0.3 m thick: the detector's 20 x 20 px box filter at 512 px
accepts it only from under 4 m, so a task could not ask for it fairly.)"""

STYLE_CLASSES: dict[str, tuple[str, ...]] = {
    "downtown": (
        "road",
        "sidewalk",
        "plaza",
        "building",
        "tree",
        "car",
        "bus",
        "bench",
        "fountain",
        "lamp post",
    ),
    "residential": (
        "grass",
        "road",
        "sidewalk",
        "driveway",
        "house",
        "roof",
        "fence",
        "tree",
        "car",
        "pool",
        "playground",
        "sandbox",
        "bench",
    ),
    "park": (
        "grass",
        "dirt",
        "water",
        "road",
        "tree",
        "tent",
        "campfire",
        "picnic table",
        "bench",
        "boat",
        "playground",
        "sandbox",
        "lamp post",
        "car",
    ),
    "waterfront": (
        "sand",
        "water",
        "road",
        "sidewalk",
        "pier",
        "building",
        "tree",
        "umbrella",
        "beach chair",
        "boat",
        "car",
        "bench",
        "lamp post",
    ),
}
"""Classes each style always places (on the default `SceneSpec`; tiny scenes may lack some)."""

_INDEX = {name: i for i, name in enumerate(CLASSES)}


def class_id(name: str) -> int:
    """Id of a class name (case-insensitive; "_" may stand for a space: "beach_chair")."""
    key = str(name).strip().lower().replace("_", " ")
    if key not in _INDEX:
        raise ValueError(f"unknown class {name!r}; known classes: {', '.join(CLASSES)}")
    return _INDEX[key]


def class_name(class_id_: int) -> str:
    """Name of a class id in [0, len(CLASSES))."""
    i = int(class_id_)
    if not 0 <= i < len(CLASSES):
        raise ValueError(f"class id {class_id_} outside [0, {len(CLASSES)})")
    return CLASSES[i]


# Ids used by the generator.
AIR = 0
_C = {name: np.uint8(i) for i, name in enumerate(CLASSES)}


# --------------------------------------------------------------------------------------------
# Specification and result
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """Size of a scene (hashable).

    shape: (X, Y, Z) voxels; voxel_size: metres; ground_height: metres of ground at the bottom
    (rounded to whole voxels, at least one). The default, 320 x 320 x 64 m at 1 m, is larger than
    any episode's 200 x 200 x 50 m map region.
    """

    shape: tuple[int, int, int] = (320, 320, 64)
    voxel_size: float = 1.0
    ground_height: float = 2.0

    def __post_init__(self):
        shape = tuple(int(n) for n in self.shape)
        if len(shape) != 3 or min(shape) < 1:
            raise ValueError(f"SceneSpec.shape must be 3 positive ints, got {self.shape!r}")
        object.__setattr__(self, "shape", shape)
        if not (math.isfinite(self.voxel_size) and self.voxel_size > 0):
            raise ValueError(f"SceneSpec.voxel_size must be > 0, got {self.voxel_size!r}")
        if self.ground_layers + 2 > shape[2]:
            raise ValueError(
                f"SceneSpec: {self.ground_layers} ground layers leave no room above the ground "
                f"in {shape[2]} layers"
            )

    @property
    def ground_layers(self) -> int:
        """Number of voxel layers of ground at the bottom of the grid."""
        return max(1, int(math.floor(self.ground_height / self.voxel_size + 0.5)))

    @property
    def surface_z(self) -> float:
        """Height (m, scene frame) of the ground surface: the top of the ground layers."""
        return self.ground_layers * self.voxel_size

    @property
    def extent(self) -> tuple[float, float, float]:
        """Size in metres along x, y, z."""
        x, y, z = self.shape
        return (x * self.voxel_size, y * self.voxel_size, z * self.voxel_size)


def grid(spec: SceneSpec = SceneSpec()) -> GridSpec:
    """The scene's `GridSpec`: the spec's shape and voxel size, origin (0, 0, 0)."""
    return GridSpec(shape=spec.shape, voxel_size=spec.voxel_size, origin=(0.0, 0.0, 0.0))


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A generated world.

    labels: uint8[X, Y, Z] class ids (scene frame, `grid(spec)`). objects: class name ->
    f32[N, 3] centres (metres, scene frame) of the N objects of that class placed by the
    generator (the centre of each object's voxel bounding box; a pool's z is the centre of the
    top ground layer). instance_ids: uint8[X, Y, Z], per voxel 1 + the index (into
    objects[name]) of the object the voxel belongs to, 0 for ground, air and untracked solids;
    the index counts within the object's class `name` (parts of another class, e.g. a house's
    roof, carry the house's value). colours: class name -> uint8[N] colour ids (`COLOURS`) of
    the objects of each coloured class (`COLOUR_PALETTES`). style, seed, spec: what built it.
    """

    labels: np.ndarray
    objects: dict[str, np.ndarray]
    instance_ids: np.ndarray
    colours: dict[str, np.ndarray]
    style: str
    seed: int
    spec: SceneSpec

    def instances(self, name: str) -> np.ndarray:
        """f32[N, 3] centres of the placed objects of class `name` (N = 0 if none)."""
        return self.objects.get(CLASSES[class_id(name)], np.zeros((0, 3), np.float32))


def scene_summary(labels: np.ndarray) -> dict[str, int]:
    """Voxel count per class name for the classes present in a label grid (air included)."""
    counts = np.bincount(np.asarray(labels).ravel(), minlength=len(CLASSES))
    return {CLASSES[i]: int(c) for i, c in enumerate(counts[: len(CLASSES)]) if c > 0}


def instances(
    scene_or_labels: Scene | np.ndarray, name: str, voxel_size: float = 1.0
) -> np.ndarray:
    """f32[N, 3] centres (metres, scene frame) of the objects of class `name`.

    For a `Scene`, the generator's record (exact, one entry per placed object). For a bare label
    grid, the centroids of the 26-connected components of that class (needs scipy; touching
    objects merge) with `voxel_size` metres per voxel.
    """
    if isinstance(scene_or_labels, Scene):
        return scene_or_labels.instances(name)
    try:
        from scipy import ndimage
    except ImportError as e:  # pragma: no cover - scipy is normally present
        raise ImportError("instances() of a bare label grid needs scipy; pass a Scene") from e
    mask = np.asarray(scene_or_labels) == class_id(name)
    # scipy is unannotated; the inferred return includes label's in-place form (a bare count)
    comp, n = ndimage.label(mask, structure=np.ones((3, 3, 3), bool))  # pyright: ignore[reportGeneralTypeIssues]
    if n == 0:
        return np.zeros((0, 3), np.float32)
    centres = ndimage.center_of_mass(mask, comp, range(1, n + 1))
    return ((np.asarray(centres, np.float64) + 0.5) * voxel_size).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Builder: metre-level drawing primitives over a voxel grid
# --------------------------------------------------------------------------------------------


def _round(x: float) -> int:
    return int(math.floor(x + 0.5))


# Object templates: parts (class, u0, v0, z0, u1, v1, z1) in metres around the object's
# footprint centre, u along the object's length, v across, z above the ground surface.
_TEMPLATES: dict[str, list[tuple]] = {
    "car": [("car", -2.25, -1.0, 0.0, 2.25, 1.0, 1.5)],
    "bus": [("bus", -6.0, -1.25, 0.0, 6.0, 1.25, 3.2)],
    "tent": [("tent", -1.5, -1.5, 0.0, 1.5, 1.5, 1.2), ("tent", -1.5, -0.5, 1.2, 1.5, 0.5, 2.0)],
    "umbrella": [
        ("umbrella", -0.25, -0.25, 0.0, 0.25, 0.25, 2.0),
        ("umbrella", -1.25, -1.25, 2.0, 1.25, 1.25, 2.5),
    ],
    "beach chair": [("beach chair", -1.0, -0.4, 0.0, 1.0, 0.4, 0.8)],
    "bench": [("bench", -1.0, -0.35, 0.0, 1.0, 0.35, 0.9)],
    "picnic table": [("picnic table", -1.0, -1.0, 0.0, 1.0, 1.0, 0.8)],
    "sandbox": [("sandbox", -1.5, -1.5, 0.0, 1.5, 1.5, 0.4)],
    "campfire": [("campfire", -0.6, -0.6, 0.0, 0.6, 0.6, 0.5)],
    "lamp post": [("lamp post", -0.15, -0.15, 0.0, 0.15, 0.15, 5.0)],
    "boat": [
        ("boat", -3.0, -1.25, 0.0, 3.0, 1.25, 1.2),
        ("boat", -1.0, -0.75, 1.2, 1.0, 0.75, 2.2),
    ],
    "fountain": [
        ("fountain", -3.0, -3.0, 0.0, 3.0, 3.0, 0.8),
        ("fountain", -0.5, -0.5, 0.8, 0.5, 0.5, 3.0),
    ],
    "playground": [
        # climbing tower: four posts, a platform and a roof
        ("playground", -4.0, -3.0, 0.0, -3.5, -2.5, 3.0),
        ("playground", -1.5, -3.0, 0.0, -1.0, -2.5, 3.0),
        ("playground", -4.0, -0.5, 0.0, -3.5, 0.0, 3.0),
        ("playground", -1.5, -0.5, 0.0, -1.0, 0.0, 3.0),
        ("playground", -4.0, -3.0, 2.0, -1.0, 0.0, 2.5),
        ("playground", -4.0, -3.0, 3.0, -1.0, 0.0, 3.5),
        # slide down from the platform
        ("playground", -1.0, -2.0, 1.5, 0.0, -1.0, 2.0),
        ("playground", 0.0, -2.0, 1.0, 1.0, -1.0, 1.5),
        ("playground", 1.0, -2.0, 0.5, 2.0, -1.0, 1.0),
        ("playground", 2.0, -2.0, 0.0, 3.0, -1.0, 0.5),
        # swing frame
        ("playground", 0.5, 2.0, 0.0, 1.0, 2.5, 2.5),
        ("playground", 3.5, 2.0, 0.0, 4.0, 2.5, 2.5),
        ("playground", 0.5, 2.0, 2.5, 4.0, 2.5, 3.0),
    ],
}


class _Builder:
    """Mutable drawing surface used while one scene is generated (never escapes this module)."""

    def __init__(self, spec: SceneSpec, rng: np.random.Generator):
        self.spec = spec
        self.rng = rng
        self.s = spec.voxel_size
        self.X, self.Y, self.Z = spec.shape
        self.W, self.D, self.H = spec.extent
        self.g = spec.ground_layers
        self.top = self.H - spec.surface_z  # metres of air above the ground surface
        self.ground = np.full((self.X, self.Y), _C["grass"], np.uint8)
        self.vol = np.zeros(spec.shape, np.uint8)
        self.inst = np.zeros(spec.shape, np.uint8)  # 1 + object index within its class
        self.ground_inst = np.zeros((self.X, self.Y), np.uint8)
        self.objects: dict[str, list[tuple[float, float, float]]] = {}
        # voxel-centre coordinates (m) along x and y, for masks
        self.xc = (np.arange(self.X) + 0.5) * self.s
        self.yc = (np.arange(self.Y) + 0.5) * self.s

    # -- index conversion ---------------------------------------------------------------------
    def span(self, lo: float, hi: float) -> tuple[int, int]:
        """Voxel index range [i0, i1) of the metre interval [lo, hi) (unclipped, >= 1 voxel)."""
        i0 = _round(lo / self.s)
        return i0, max(i0 + 1, _round(hi / self.s))

    def zspan(self, z0: float, z1: float) -> tuple[int, int]:
        k0, k1 = self.span(z0, z1)
        return k0 + self.g, k1 + self.g

    def snap(self, x: float) -> float:
        """Nearest voxel-centre coordinate."""
        return (math.floor(x / self.s) + 0.5) * self.s

    def ground_ids(self, names) -> np.ndarray:
        return np.array([_C[n] for n in names], np.uint8)

    # -- ground painting ----------------------------------------------------------------------
    def paint_rect(self, x0, y0, x1, y1, name):
        i0, i1 = self.span(x0, x1)
        j0, j1 = self.span(y0, y1)
        self.ground[max(i0, 0) : max(i1, 0), max(j0, 0) : max(j1, 0)] = _C[name]

    def paint_mask(self, mask: np.ndarray, name: str, where: tuple[str, ...] | None = None):
        if where is not None:
            mask = mask & np.isin(self.ground, self.ground_ids(where))
        self.ground[mask] = _C[name]

    def ellipse_mask(self, cx, cy, rx, ry) -> np.ndarray:
        return ((self.xc[:, None] - cx) / rx) ** 2 + ((self.yc[None, :] - cy) / ry) ** 2 <= 1.0

    def segment_mask(self, x0, y0, x1, y1, half_width) -> np.ndarray:
        """Columns whose centre lies within half_width of the segment (x0, y0)-(x1, y1)."""
        px, py = self.xc[:, None], self.yc[None, :]
        dx, dy = x1 - x0, y1 - y0
        t = np.clip(((px - x0) * dx + (py - y0) * dy) / max(dx * dx + dy * dy, 1e-9), 0.0, 1.0)
        return (px - (x0 + t * dx)) ** 2 + (py - (y0 + t * dy)) ** 2 <= half_width**2

    # -- objects --------------------------------------------------------------------------------
    def record(self, name, centre):
        self.objects.setdefault(name, []).append(centre)

    def next_instance(self, name) -> int:
        """Instance value (1 + index within the class) the next recorded `name` object gets."""
        return len(self.objects.get(name, ())) + 1

    def place(
        self,
        name,
        cx,
        cy,
        axis=0,
        ground_ok=None,
        margin=0.0,
        parts=None,
        z0=0.0,
        record=True,
        instance=0,
    ) -> bool:
        """Place a template (or explicit `parts`) centred on (cx, cy), length along x (axis 0)
        or y (axis 1). Refuses (returns False) unless the object lies inside the scene, its
        bounding box grown by `margin` metres is air, and the ground under its footprint is one
        of `ground_ok` (any ground if None). A recorded object's voxels get its instance value;
        an unrecorded one's get `instance`."""
        if record and len(self.objects.get(name, ())) >= MAX_INSTANCES:
            return False
        parts = _TEMPLATES[name] if parts is None else parts
        boxes = []
        for cls, u0, v0, pz0, u1, v1, pz1 in parts:
            if axis == 0:
                x0, x1, y0, y1 = cx + u0, cx + u1, cy + v0, cy + v1
            else:
                x0, x1, y0, y1 = cx + v0, cx + v1, cy + u0, cy + u1
            boxes.append(
                (_C[cls], *self.span(x0, x1), *self.span(y0, y1), *self.zspan(z0 + pz0, z0 + pz1))
            )
        arr = np.array([b[1:] for b in boxes])
        i0, i1, j0, j1 = arr[:, 0].min(), arr[:, 1].max(), arr[:, 2].min(), arr[:, 3].max()
        k0, k1 = arr[:, 4].min(), arr[:, 5].max()
        if i0 < 0 or j0 < 0 or i1 > self.X or j1 > self.Y or k1 > self.Z or k0 < self.g:
            return False
        m = _round(margin / self.s)
        if self.vol[max(i0 - m, 0) : i1 + m, max(j0 - m, 0) : j1 + m, k0:k1].any():
            return False
        if (
            ground_ok is not None
            and not np.isin(self.ground[i0:i1, j0:j1], self.ground_ids(ground_ok)).all()
        ):
            return False
        value = self.next_instance(name) if record else instance
        for cls, a0, a1, b0, b1, c0, c1 in boxes:
            self.vol[a0:a1, b0:b1, c0:c1] = cls
            self.inst[a0:a1, b0:b1, c0:c1] = value
        if record:
            s = self.s
            self.record(name, ((i0 + i1) * s / 2, (j0 + j1) * s / 2, (k0 + k1) * s / 2))
        return True

    def place_ground_object(self, name, cx, cy, lx, ly, ground_ok, margin=1.0) -> bool:
        """A flush ground object (a pool): replaces the surface class over an lx x ly footprint
        whose surroundings (grown by `margin`) are `ground_ok` ground with air above."""
        if len(self.objects.get(name, ())) >= MAX_INSTANCES:
            return False
        i0, i1 = self.span(cx - lx / 2, cx + lx / 2)
        j0, j1 = self.span(cy - ly / 2, cy + ly / 2)
        m = _round(margin / self.s)
        a0, a1, b0, b1 = i0 - m, i1 + m, j0 - m, j1 + m
        if a0 < 0 or b0 < 0 or a1 > self.X or b1 > self.Y:
            return False
        if not np.isin(self.ground[a0:a1, b0:b1], self.ground_ids(ground_ok)).all():
            return False
        if self.vol[a0:a1, b0:b1, self.g : self.g + 1].any():
            return False
        self.ground[i0:i1, j0:j1] = _C[name]
        self.ground_inst[i0:i1, j0:j1] = self.next_instance(name)
        s = self.s
        self.record(name, ((i0 + i1) * s / 2, (j0 + j1) * s / 2, (self.g - 0.5) * s))
        return True

    def box(self, name, x0, y0, x1, y1, h, ground_ok=None, margin=0.0, z0=0.0) -> bool:
        """An axis-aligned solid of height h (m) over the footprint [x0, x1) x [y0, y1)."""
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        hx, hy = (x1 - x0) / 2, (y1 - y0) / 2
        return self.place(
            name, cx, cy, 0, ground_ok, margin, parts=[(name, -hx, -hy, 0.0, hx, hy, h)], z0=z0
        )

    def tree(
        self,
        cx,
        cy,
        ground_ok=("grass", "dirt", "sidewalk", "plaza", "sand"),
        canopy=None,
        scale=1.0,
    ) -> bool:
        """A tree: a one-voxel trunk of 2-4 m and an ellipsoidal canopy 4-8 m wide on top; the
        trunk's column must be free and on `ground_ok`; the canopy fills air only."""
        rng = self.rng
        d = canopy if canopy is not None else rng.uniform(4.0, 8.0) * scale
        trunk = rng.uniform(2.0, 4.0) * scale
        ch = rng.uniform(0.7, 1.1) * d
        if trunk + ch > self.top - self.s or len(self.objects.get("tree", ())) >= MAX_INSTANCES:
            return False
        cx, cy = self.snap(cx), self.snap(cy)
        value = self.next_instance("tree")
        if not self.place(
            "tree",
            cx,
            cy,
            0,
            ground_ok,
            margin=1.0,
            parts=[("tree", -0.1, -0.1, 0.0, 0.1, 0.1, trunk)],
            record=False,
            instance=value,
        ):
            return False
        r = d / 2
        i0, i1 = self.span(cx - r, cx + r)
        j0, j1 = self.span(cy - r, cy + r)
        k0, k1 = self.zspan(trunk, trunk + ch)
        i0, j0 = max(i0, 0), max(j0, 0)
        i1, j1, k1 = min(i1, self.X), min(j1, self.Y), min(k1, self.Z)
        s = self.s
        zc = self.spec.surface_z + trunk + ch / 2
        x = (np.arange(i0, i1) + 0.5) * s - cx
        y = (np.arange(j0, j1) + 0.5) * s - cy
        z = (np.arange(k0, k1) + 0.5) * s - zc
        blob = (x[:, None, None] / r) ** 2 + (y[None, :, None] / r) ** 2 + (
            z[None, None, :] / (ch / 2)
        ) ** 2 <= 1.0
        region = self.vol[i0:i1, j0:j1, k0:k1]
        canopy = blob & (region == AIR)
        region[canopy] = _C["tree"]
        self.inst[i0:i1, j0:j1, k0:k1][canopy] = value
        self.record("tree", (cx, cy, zc))
        return True

    def fence(self, x0, y0, x1, y1, h=1.0):
        """A one-voxel-thick fence along an axis-aligned segment; fills air only."""
        i0, i1 = self.span(min(x0, x1), max(x0, x1))
        j0, j1 = self.span(min(y0, y1), max(y0, y1))
        k0, k1 = self.zspan(0.0, h)
        i0, j0, i1, j1 = max(i0, 0), max(j0, 0), min(i1, self.X), min(j1, self.Y)
        if i1 <= i0 or j1 <= j0:
            return
        region = self.vol[i0:i1, j0:j1, k0:k1]
        air = region == AIR
        region[air] = _C["fence"]
        if self.next_instance("fence") > MAX_INSTANCES:  # drawn, but no longer tracked
            return
        self.inst[i0:i1, j0:j1, k0:k1][air] = self.next_instance("fence")
        s = self.s
        self.record("fence", ((i0 + i1) * s / 2, (j0 + j1) * s / 2, (k0 + k1) * s / 2))

    def scatter(self, n, tries, sampler: Callable[[], tuple], placer: Callable[..., bool]) -> int:
        """Try up to `tries` samples until `n` placements succeed; returns how many did."""
        done = 0
        for _ in range(tries):
            if done >= n:
                break
            if placer(*sampler()):
                done += 1
        return done

    def building_height(self, lo, hi) -> float:
        cap = self.top - 2.0 * self.s
        return float(min(self.rng.uniform(lo, hi), cap))

    # -- finishing ----------------------------------------------------------------------------
    def finish(self, symmetric=True) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(labels, instances, objects) of the drawn scene, after the seeded mirror / 90-degree
        symmetry (applied alike to the grids and the object centres)."""
        labels, inst = self.vol, self.inst
        labels[:, :, : self.g] = self.ground[:, :, None]
        # Later ground painting may cover a flush object: its value leaves with its class.
        ground_inst = np.where(self.ground == _C["pool"], self.ground_inst, 0)
        inst[:, :, : self.g] = ground_inst[:, :, None]
        objects = {k: np.asarray(v, np.float64).reshape(-1, 3) for k, v in self.objects.items()}
        if symmetric:
            square = self.X == self.Y
            code = int(self.rng.integers(8 if square else 4))
            if code & 4:
                labels, inst = labels.transpose(1, 0, 2), inst.transpose(1, 0, 2)
                for v in objects.values():
                    v[:, [0, 1]] = v[:, [1, 0]]
            if code & 1:
                labels, inst = labels[::-1], inst[::-1]
                for v in objects.values():
                    v[:, 0] = self.W - v[:, 0]
            if code & 2:
                labels, inst = labels[:, ::-1], inst[:, ::-1]
                for v in objects.values():
                    v[:, 1] = self.D - v[:, 1]
        labels = np.ascontiguousarray(labels, np.uint8)
        inst = np.ascontiguousarray(np.where(labels != AIR, inst, 0), np.uint8)
        return labels, inst, {k: v.astype(np.float32) for k, v in sorted(objects.items())}


# --------------------------------------------------------------------------------------------
# Shared layout pieces
# --------------------------------------------------------------------------------------------


def _road_centres(b: _Builder, length: float, pitch: float) -> list[float]:
    start = b.rng.uniform(0.35, 0.75) * pitch
    out = []
    c = start
    while c < length - 0.25 * pitch:
        out.append(float(c + b.rng.uniform(-4.0, 4.0)))
        c += pitch
    return out


def _street_grid(b: _Builder, pitch: tuple[float, float], road_w: float, side_w: float):
    """Paint roads (with sidewalks) along x and y; return road centres and the blocks between
    them as (x0, y0, x1, y1) inner rectangles (sidewalks excluded)."""
    xs = _road_centres(b, b.W, b.rng.uniform(*pitch))
    ys = _road_centres(b, b.D, b.rng.uniform(*pitch))
    half = road_w / 2 + side_w
    for c in xs:
        b.paint_rect(c - half, 0.0, c + half, b.D, "sidewalk")
    for c in ys:
        b.paint_rect(0.0, c - half, b.W, c + half, "sidewalk")
    for c in xs:
        b.paint_rect(c - road_w / 2, 0.0, c + road_w / 2, b.D, "road")
    for c in ys:
        b.paint_rect(0.0, c - road_w / 2, b.W, c + road_w / 2, "road")

    def intervals(cs, length):
        edges = [0.0] + [e for c in cs for e in (c - half, c + half)] + [length]
        return [
            (edges[i], edges[i + 1])
            for i in range(0, len(edges), 2)
            if edges[i + 1] - edges[i] >= 12.0
        ]

    blocks = [(x0, y0, x1, y1) for x0, x1 in intervals(xs, b.W) for y0, y1 in intervals(ys, b.D)]
    return xs, ys, blocks


def _road_traffic(b: _Builder, xs, ys, road_w, p_parked, n_buses, p_moving=0.08):
    """Parked cars along both kerbs, a few moving cars and `n_buses` buses in the inner lanes."""
    rng = b.rng
    kerb = road_w / 2 - 1.4
    inner = road_w / 4 if road_w >= 8 else 0.0
    roads = [(c, 1, b.D) for c in xs] + [(c, 0, b.W) for c in ys]  # (centre, axis of travel, len)
    for c, axis, length in roads:
        t = rng.uniform(2.0, 8.0)
        while t < length - 3.0:
            for side in (-1, 1):
                if rng.random() < p_parked:
                    off = c + side * kerb
                    x, y = (off, t) if axis == 1 else (t, off)
                    b.place("car", x, y, axis, ("road",), margin=0.5)
                if rng.random() < p_moving:
                    off = c + side * inner
                    x, y = (off, t) if axis == 1 else (t, off)
                    b.place("car", x, y, axis, ("road",), margin=1.0)
            t += rng.uniform(6.0, 8.0)
    if roads and n_buses:
        for _ in range(4 * n_buses):
            if len(b.objects.get("bus", [])) >= n_buses:
                break
            c, axis, length = roads[rng.integers(len(roads))]
            t = rng.uniform(8.0, max(length - 8.0, 8.5))
            off = c + rng.choice([-1, 1]) * inner
            x, y = (off, t) if axis == 1 else (t, off)
            b.place("bus", x, y, axis, ("road",), margin=1.0)


def _sidewalk_furniture(
    b: _Builder, xs, ys, road_w, side_w, lamp_every=(18.0, 25.0), p_bench=0.25, p_tree=0.25
):
    """Lamp posts at the kerb, benches at the back of the sidewalk, street trees."""
    rng = b.rng
    roads = [(c, 1, b.D) for c in xs] + [(c, 0, b.W) for c in ys]
    for c, axis, length in roads:
        for side in (-1, 1):
            t = rng.uniform(3.0, 10.0)
            while t < length - 2.0:
                lamp = c + side * (road_w / 2 + 0.5)
                back = c + side * (road_w / 2 + side_w - 0.6)
                mid = c + side * (road_w / 2 + side_w / 2)

                def xy(o, tt=t, a=axis):
                    return (o, tt) if a == 1 else (tt, o)

                b.place("lamp post", *xy(lamp), axis, ("sidewalk",))
                if rng.random() < p_bench:
                    b.place("bench", *xy(back), axis, ("sidewalk",), margin=0.5)
                if side_w >= 3.0 and rng.random() < p_tree:
                    b.tree(*xy(mid), ground_ok=("sidewalk",), scale=0.8)
                t += rng.uniform(*lamp_every)


def _plaza(b: _Builder, x0, y0, x1, y1, trees=True):
    """A paved plaza: a fountain in the middle, benches around it, lamp posts, a few trees."""
    rng = b.rng
    b.paint_rect(x0, y0, x1, y1, "plaza")
    cx, cy = b.snap((x0 + x1) / 2), b.snap((y0 + y1) / 2)
    if min(x1 - x0, y1 - y0) >= 10.0:
        b.place("fountain", cx, cy, 0, ("plaza",), margin=1.0)
    r = min(7.0, min(x1 - x0, y1 - y0) / 2 - 1.5)
    for k in range(4):
        ang = k * math.pi / 2 + rng.uniform(-0.3, 0.3)
        b.place(
            "bench",
            cx + r * math.cos(ang),
            cy + r * math.sin(ang),
            1 if k % 2 == 0 else 0,
            ("plaza",),
            margin=0.5,
        )
    for px, py in (
        (x0 + 1.5, y0 + 1.5),
        (x1 - 1.5, y0 + 1.5),
        (x0 + 1.5, y1 - 1.5),
        (x1 - 1.5, y1 - 1.5),
    ):
        b.place("lamp post", px, py, 0, ("plaza",))
    if trees:
        b.scatter(
            int(rng.integers(2, 6)),
            20,
            lambda: (rng.uniform(x0 + 3, x1 - 3), rng.uniform(y0 + 3, y1 - 3)),
            lambda x, y: (
                b.tree(x, y, ("plaza",), scale=0.8)
                if (abs(x - cx) > 6 or abs(y - cy) > 6)
                else False
            ),
        )


def _playground_area(b: _Builder, x0, y0, x1, y1, surface="sand", ground_ok=None):
    """A playground on `surface` with a sandbox next to it and benches around."""
    rng = b.rng
    b.paint_rect(x0, y0, x1, y1, surface)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    ok = (surface,) if ground_ok is None else ground_ok
    placed = b.place(
        "playground", b.snap(cx - 2.0), b.snap(cy), int(rng.integers(2)), ok, margin=0.5
    )
    b.scatter(
        1,
        15,
        lambda: (rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2)),
        lambda x, y: b.place("sandbox", b.snap(x), b.snap(y), 0, ok, margin=1.0),
    )
    b.scatter(
        2,
        15,
        lambda: (rng.uniform(x0 - 2, x1 + 2), rng.choice([y0 - 1.5, y1 + 1.5])),
        lambda x, y: b.place("bench", x, y, 0, None, margin=0.5),
    )
    return placed


def _lots(b: _Builder, x0, y0, x1, y1):
    """Residential lots along the block's y-facing sides: house, driveway + car, garden."""
    rng = b.rng
    depth = y1 - y0
    rows = (
        [("low", y0, y0 + depth / 2), ("high", y0 + depth / 2, y1)]
        if depth >= 34
        else [("low", y0, y1)]
    )
    for front, ly0, ly1 in rows:
        ld = ly1 - ly0
        u = x0
        while u < x1 - 10.0:
            lw = min(rng.uniform(16.0, 24.0), x1 - u)
            if x1 - (u + lw) < 10.0:
                lw = x1 - u
            _lot(b, u, ly0, u + lw, ly1, front, ld)
            u += lw


def _lot(b: _Builder, lx0, ly0, lx1, ly1, front, ld):
    rng = b.rng
    lw = lx1 - lx0

    def rect(u0, v0, u1, v1):  # lot-local (u along frontage, v depth from the front) -> world
        if front == "low":
            return lx0 + u0, ly0 + v0, lx0 + u1, ly0 + v1
        return lx0 + u0, ly1 - v1, lx0 + u1, ly1 - v0

    def point(u, v):
        x0, y0, x1, y1 = rect(u, v, u, v)
        return x0, y0

    hw = min(rng.uniform(8.0, 12.0), lw - 7.0)
    hd = min(rng.uniform(8.0, 11.0), ld - 10.0)
    if hw < 5.0 or hd < 5.0:
        return
    setback = rng.uniform(4.0, 7.0)
    drive_left = rng.random() < 0.5
    if drive_left:
        du0, hu0 = 1.0, 5.0 + rng.uniform(0.0, max(lw - hw - 6.0, 0.0))
    else:
        hu0 = 1.0 + rng.uniform(0.0, max(lw - hw - 6.0, 0.0))
        du0 = min(hu0 + hw + 1.0, lw - 4.0)
    # house walls + a two-step roof
    h = rng.uniform(5.0, 7.0)
    hx0, hy0, hx1, hy1 = rect(hu0, setback, hu0 + hw, setback + hd)
    cx, cy = (hx0 + hx1) / 2, (hy0 + hy1) / 2
    parts = _house_parts(hx1 - hx0, hy1 - hy0, h)
    if not b.place("house", cx, cy, 0, ("grass",), margin=1.0, parts=parts):
        return
    # driveway from the front edge alongside the house, with a car
    dx0, dy0, dx1, dy1 = rect(du0, 0.0, du0 + 3.0, setback + min(hd, 7.0))
    b.paint_rect(dx0, dy0, dx1, dy1, "driveway")
    if rng.random() < 0.7:
        vx, vy = point(du0 + 1.5, 3.5)
        b.place("car", b.snap(vx), vy, 1, ("driveway",), margin=0.0)
    # back garden
    gv0, gv1 = setback + hd + 1.5, ld - 1.5
    if gv1 - gv0 >= 5.0:

        def garden_point():
            return point(rng.uniform(1.5, lw - 1.5), rng.uniform(gv0, gv1))

        if rng.random() < 0.45:
            pw, pd = rng.choice([(8.0, 4.0), (6.0, 3.0), (10.0, 5.0)])
            b.scatter(
                1,
                8,
                garden_point,
                lambda x, y: b.place_ground_object(
                    "pool", b.snap(x), b.snap(y), pw, pd, ("grass",)
                ),
            )
        if rng.random() < 0.3:
            b.scatter(
                1,
                8,
                garden_point,
                lambda x, y: b.place("sandbox", b.snap(x), b.snap(y), 0, ("grass",), margin=0.5),
            )
        if rng.random() < 0.12:
            b.scatter(
                1,
                8,
                garden_point,
                lambda x, y: b.place(
                    "playground", b.snap(x), b.snap(y), int(rng.integers(2)), ("grass",), margin=0.5
                ),
            )
        if rng.random() < 0.2:
            b.scatter(
                1,
                8,
                garden_point,
                lambda x, y: b.place("picnic table", x, y, 0, ("grass",), margin=0.5),
            )
        b.scatter(
            int(rng.integers(0, 3)),
            10,
            garden_point,
            lambda x, y: b.tree(x, y, ("grass",), scale=0.9),
        )
    # fences: the back edge and the rear part of both sides
    fv = setback + hd / 2
    for a, c_, d_, e_ in (
        (0.0, ld - 0.5, lw, ld - 0.5),
        (0.5, fv, 0.5, ld),
        (lw - 0.5, fv, lw - 0.5, ld),
    ):
        fx0, fy0, fx1, fy1 = rect(a, c_, d_, e_)
        b.fence(fx0, fy0, fx1, fy1)


def _house_parts(w, d, h):
    """A house of w x d m footprint: walls of height h and a two-step roof (2 m) on top."""
    ex, ey = w / 2, d / 2
    return [
        ("house", -ex, -ey, 0.0, ex, ey, h),
        ("roof", -ex, -ey, h, ex, ey, h + 1.0),
        ("roof", -ex + 1.5, -ey + 1.5, h + 1.0, ex - 1.5, ey - 1.5, h + 2.0),
    ]


def _pocket_park(b: _Builder, x0, y0, x1, y1):
    rng = b.rng
    b.paint_rect(x0, y0, x1, y1, "grass")
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    hw, hh = min(9.0, (x1 - x0) / 2 - 2), min(8.0, (y1 - y0) / 2 - 2)
    _playground_area(b, cx - hw, cy - hh, cx + hw, cy + hh, "sand")
    b.scatter(
        int(rng.integers(4, 9)),
        30,
        lambda: (rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2)),
        lambda x, y: b.tree(x, y, ("grass",)),
    )
    b.scatter(
        int(rng.integers(1, 3)),
        15,
        lambda: (rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2)),
        lambda x, y: b.place("picnic table", x, y, 0, ("grass",), margin=0.5),
    )
    b.scatter(
        2,
        10,
        lambda: (rng.uniform(x0 + 1, x1 - 1), rng.uniform(y0 + 1, y1 - 1)),
        lambda x, y: b.place("lamp post", x, y, 0, ("grass",), margin=0.5),
    )


def _central(blocks, b: _Builder):
    """Index of the block whose centre is nearest the scene centre."""
    d = [
        ((x0 + x1) / 2 - b.W / 2) ** 2 + ((y0 + y1) / 2 - b.D / 2) ** 2 for x0, y0, x1, y1 in blocks
    ]
    return int(np.argmin(d))


# --------------------------------------------------------------------------------------------
# Styles
# --------------------------------------------------------------------------------------------


def _blocks(b: _Builder, pitch, road_w, side_w, p_special):
    """Street grid, its blocks (the whole scene if none) and which blocks are special (each with
    probability p_special, and at least the central one)."""
    xs, ys, blocks = _street_grid(b, pitch, road_w, side_w)
    if not blocks:
        blocks = [(0.0, 0.0, b.W, b.D)]
    special = [b.rng.random() < p_special for _ in blocks]
    if not any(special):
        special[_central(blocks, b)] = True
    return xs, ys, blocks, special


def _downtown(b: _Builder):
    rng = b.rng
    road_w, side_w = 10.0, 4.0
    xs, ys, blocks, plaza = _blocks(b, (55.0, 75.0), road_w, side_w, 0.2)
    for (x0, y0, x1, y1), is_plaza in zip(blocks, plaza, strict=True):
        if is_plaza:
            _plaza(b, x0, y0, x1, y1)
            continue
        b.paint_rect(x0, y0, x1, y1, "plaza")
        # split the block into 1-3 lots along its longer side, one building per lot
        along_x = (x1 - x0) >= (y1 - y0)
        length = (x1 - x0) if along_x else (y1 - y0)
        n = int(np.clip(length // 22, 1, 3))
        edges = np.linspace(0.0, length, n + 1)
        edges[1:-1] += rng.uniform(-0.15, 0.15, n - 1) * length / n
        for a, c in zip(edges[:-1], edges[1:], strict=True):
            e = rng.uniform(1.0, 3.0, 4)  # insets from the lot's edges
            if along_x:
                fx0, fx1, fy0, fy1 = x0 + a + e[0], x0 + c - e[1], y0 + e[2], y1 - e[3]
            else:
                fx0, fx1, fy0, fy1 = x0 + e[0], x1 - e[1], y0 + a + e[2], y0 + c - e[3]
            if fx1 - fx0 < 8.0 or fy1 - fy0 < 8.0:
                continue
            h = b.building_height(15.0, 60.0)
            if rng.random() < 0.3 and fx1 - fx0 > 14 and fy1 - fy0 > 14:
                # a tower on a podium
                ph = min(h, rng.uniform(6.0, 12.0))
                ix, iy = (fx1 - fx0) * 0.25, (fy1 - fy0) * 0.25
                cx, cy = (fx0 + fx1) / 2, (fy0 + fy1) / 2
                ex, ey = (fx1 - fx0) / 2, (fy1 - fy0) / 2
                b.place(
                    "building",
                    cx,
                    cy,
                    0,
                    ("plaza",),
                    parts=[
                        ("building", -ex, -ey, 0.0, ex, ey, ph),
                        ("building", -ex + ix, -ey + iy, ph, ex - ix, ey - iy, max(h, ph + 1.0)),
                    ],
                )
            else:
                b.box("building", fx0, fy0, fx1, fy1, h, ("plaza",))
    _road_traffic(b, xs, ys, road_w, p_parked=0.35, n_buses=int(rng.integers(2, 6)))
    _sidewalk_furniture(b, xs, ys, road_w, side_w)


def _residential(b: _Builder):
    rng = b.rng
    road_w, side_w = 8.0, 2.0
    xs, ys, blocks, park = _blocks(b, (62.0, 80.0), road_w, side_w, 0.12)
    for (x0, y0, x1, y1), is_park in zip(blocks, park, strict=True):
        if is_park:
            _pocket_park(b, x0, y0, x1, y1)
        else:
            _lots(b, x0, y0, x1, y1)
    # guarantee the garden classes somewhere (tiny scenes, unlucky seeds)
    for name in ("pool", "sandbox"):
        if name not in b.objects:
            b.scatter(
                1,
                200,
                lambda: (rng.uniform(2, b.W - 2), rng.uniform(2, b.D - 2)),
                (
                    lambda x, y: b.place_ground_object(
                        "pool", b.snap(x), b.snap(y), 6.0, 3.0, ("grass",)
                    )
                )
                if name == "pool"
                else (
                    lambda x, y: b.place("sandbox", b.snap(x), b.snap(y), 0, ("grass",), margin=0.5)
                ),
            )
    _road_traffic(b, xs, ys, road_w, p_parked=0.12, n_buses=int(rng.integers(0, 2)), p_moving=0.04)
    _sidewalk_furniture(
        b, xs, ys, road_w, side_w, lamp_every=(25.0, 35.0), p_bench=0.08, p_tree=0.0
    )


def _park(b: _Builder):
    rng = b.rng
    W, D = b.W, b.D
    scale = min(W, D) / 256.0
    # a road with sidewalks along the south edge (the symmetry turns it to any edge)
    road_y0 = 2.0
    b.paint_rect(0.0, road_y0, W, road_y0 + 12.0, "sidewalk")
    b.paint_rect(0.0, road_y0 + 2.0, W, road_y0 + 10.0, "road")
    # dirt paths: two or three long lines across the lawn
    for _ in range(int(rng.integers(2, 4))):
        if rng.random() < 0.5:
            x = rng.uniform(0.2, 0.8) * W
            m = b.segment_mask(x, road_y0 + 12, x + rng.uniform(-0.3, 0.3) * W, D, 1.5)
        else:
            y = rng.uniform(0.3, 0.85) * D
            m = b.segment_mask(0.0, y, W, y + rng.uniform(-0.2, 0.2) * D, 1.5)
        b.paint_mask(m, "dirt", where=("grass",))
    # pond with a pier, boats and benches on its shore
    rx, ry = rng.uniform(18.0, 32.0) * max(scale, 0.5), rng.uniform(14.0, 26.0) * max(scale, 0.5)
    pcx = rng.uniform(rx + 4, W - rx - 4)
    pcy = rng.uniform(road_y0 + 16 + ry, D - ry - 4)
    pond = b.ellipse_mask(pcx, pcy, rx, ry)
    b.paint_mask(pond, "water")
    shore = b.ellipse_mask(pcx, pcy, rx + 3.0, ry + 3.0) & ~pond
    b.paint_mask(shore, "grass", where=("dirt",))
    pier_len = 0.45 * rx
    b.box("pier", pcx - rx - 1.0, b.snap(pcy) - 1.0, pcx - rx + pier_len, b.snap(pcy) + 1.0, 0.5)
    b.place("boat", b.snap(pcx - rx + pier_len * 0.6), b.snap(pcy) + 3.0, 0, ("water",), margin=0.5)
    b.scatter(
        int(rng.integers(2, 5)),
        40,
        lambda: (rng.uniform(pcx - rx, pcx + rx), rng.uniform(pcy - ry, pcy + ry)),
        lambda x, y: b.place(
            "boat", b.snap(x), b.snap(y), int(rng.integers(2)), ("water",), margin=1.0
        ),
    )
    angles = rng.uniform(0, 2 * math.pi, 12)
    b.scatter(
        4,
        12,
        lambda: (angles[rng.integers(12)],),
        lambda a: b.place(
            "bench",
            pcx + (rx + 4) * math.cos(a),
            pcy + (ry + 4) * math.sin(a),
            int(abs(math.cos(a)) > 0.7),
            ("grass", "dirt"),
            margin=0.5,
        ),
    )

    def lawn_point(margin=4.0):
        return rng.uniform(margin, W - margin), rng.uniform(road_y0 + 12 + margin, D - margin)

    # playground on sand with a sandbox and benches
    for _ in range(30):
        px, py = lawn_point(14.0)
        if (px - pcx) ** 2 / (rx + 14) ** 2 + (py - pcy) ** 2 / (ry + 14) ** 2 > 1.0:
            break
    _playground_area(b, px - 8.0, py - 7.0, px + 8.0, py + 7.0, "sand")
    # tree clusters, with campsites next to some of them
    n_clusters = max(2, int(round(rng.uniform(5, 9) * scale * scale)))
    clusters = []
    for _ in range(n_clusters):
        for _ in range(20):
            cx, cy = lawn_point(10.0)
            if ((cx - pcx) / (rx + 10)) ** 2 + ((cy - pcy) / (ry + 10)) ** 2 > 1.0 and (
                abs(cx - px) > 18 or abs(cy - py) > 18
            ):
                break
        sigma = rng.uniform(6.0, 12.0)
        before = len(b.objects.get("tree", []))
        b.scatter(
            int(rng.integers(12, 25)),
            80,
            lambda cx=cx, cy=cy, sigma=sigma: (rng.normal(cx, sigma), rng.normal(cy, sigma)),
            lambda x, y: b.tree(x, y, ("grass",)),
        )
        clusters.append(b.objects.get("tree", [])[before:])
    b.scatter(
        int(rng.integers(25, 45) * scale * scale) + 3,
        120,
        lawn_point,
        lambda x, y: b.tree(x, y, ("grass",)),
    )
    n_camps = max(1, min(len(clusters), int(rng.integers(2, 4))))
    for trees in [c for c in clusters if c][:n_camps]:
        _campsite(b, trees)
    # picnic tables on the lawns near trees, benches and lamp posts along the paths
    all_trees = b.objects.get("tree", [])
    if all_trees:

        def near_tree():
            t = all_trees[rng.integers(len(all_trees))]
            a, r = rng.uniform(0, 2 * math.pi), rng.uniform(5.0, 9.0)
            return t[0] + r * math.cos(a), t[1] + r * math.sin(a)

        b.scatter(
            int(rng.integers(3, 7)),
            40,
            near_tree,
            lambda x, y: b.place(
                "picnic table", x, y, int(rng.integers(2)), ("grass",), margin=0.5
            ),
        )
    dirt = np.argwhere(b.ground == _C["dirt"])
    if len(dirt):

        def path_point():
            i, j = dirt[rng.integers(len(dirt))]
            return (i + 0.5) * b.s + rng.choice([-2.5, 2.5]), (j + 0.5) * b.s

        b.scatter(
            int(rng.integers(5, 10)),
            60,
            path_point,
            lambda x, y: b.place("bench", x, y, int(rng.integers(2)), ("grass",), margin=0.5),
        )
        b.scatter(
            int(rng.integers(5, 10)),
            60,
            path_point,
            lambda x, y: b.place("lamp post", x, y, 0, ("grass",), margin=1.0),
        )
    _road_traffic(
        b, [], [road_y0 + 6.0], 8.0, p_parked=0.4, n_buses=int(rng.integers(0, 2)), p_moving=0.0
    )
    _sidewalk_furniture(
        b, [], [road_y0 + 6.0], 8.0, 2.0, lamp_every=(20.0, 30.0), p_bench=0.1, p_tree=0.0
    )


def _campsite(b: _Builder, trees):
    """Tents 3.5-8 m from trees of a cluster, campfires beside tents, picnic tables nearby."""
    rng = b.rng
    n_tents = int(rng.integers(3, 7))

    def by_tree():
        t = trees[rng.integers(len(trees))]
        a, r = rng.uniform(0, 2 * math.pi), rng.uniform(3.5, 8.0)
        return t[0] + r * math.cos(a), t[1] + r * math.sin(a)

    before = len(b.objects.get("tent", []))
    b.scatter(
        n_tents,
        80,
        by_tree,
        lambda x, y: b.place(
            "tent", b.snap(x), b.snap(y), int(rng.integers(2)), ("grass", "dirt"), margin=1.0
        ),
    )
    tents = b.objects.get("tent", [])[before:]
    for tent in tents:
        if rng.random() < 0.6:

            def by_tent(tent=tent):
                a, r = rng.uniform(0, 2 * math.pi), rng.uniform(3.0, 5.0)
                return tent[0] + r * math.cos(a), tent[1] + r * math.sin(a)

            def fire(x, y):
                if not b.place("campfire", b.snap(x), b.snap(y), 0, ("grass", "dirt"), margin=1.0):
                    return False
                b.paint_mask(
                    b.ellipse_mask(b.snap(x), b.snap(y), 1.6, 1.6), "dirt", where=("grass",)
                )
                return True

            b.scatter(1, 10, by_tent, fire)
        if rng.random() < 0.4:

            def by_tent2(tent=tent):
                a, r = rng.uniform(0, 2 * math.pi), rng.uniform(4.0, 7.0)
                return tent[0] + r * math.cos(a), tent[1] + r * math.sin(a)

            b.scatter(
                1,
                10,
                by_tent2,
                lambda x, y: b.place(
                    "picnic table", x, y, int(rng.integers(2)), ("grass", "dirt"), margin=0.5
                ),
            )


def _waterfront(b: _Builder):
    rng = b.rng
    W, D = b.W, b.D
    # shoreline y_s(x): water north of it
    base = rng.uniform(0.55, 0.65) * D
    amp, wavelength, phase = rng.uniform(2.0, 6.0), rng.uniform(60.0, 150.0), rng.uniform(0, 6.3)
    ys = base + amp * np.sin(2 * math.pi * b.xc / wavelength + phase)  # per column
    water = b.yc[None, :] >= ys[:, None]
    beach_w = rng.uniform(22.0, 32.0) * max(min(W, D) / 256.0, 0.6)
    y_p = float(ys.min() - beach_w)  # the promenade's seaward edge
    sand = (b.yc[None, :] >= y_p) & ~water
    b.paint_mask(sand, "sand")
    b.paint_mask(water, "water")
    # promenade: sidewalk 5 m, road 10 m, sidewalk 3 m
    b.paint_rect(0.0, y_p - 18.0, W, y_p, "sidewalk")
    b.paint_rect(0.0, y_p - 15.0, W, y_p - 5.0, "road")
    # piers across the beach into the water, boats moored beside them
    n_piers = int(rng.integers(1, 3))
    for k in range(n_piers):
        px = b.snap(W * (k + 1) / (n_piers + 1) + rng.uniform(-10, 10))
        length = rng.uniform(20.0, 35.0)
        i = int(np.clip(px // b.s, 0, b.X - 1))
        y_end = min(float(ys[i]) + length, D - 4.0)
        b.box("pier", px - 1.5, y_p, px + 1.5, y_end, 0.5)
        for side in (-1, 1):
            for t in np.arange(float(ys[i]) + 5.0, y_end - 3.0, 8.0):
                if rng.random() < 0.6:
                    b.place("boat", px + side * 4.0, b.snap(t), 1, ("water",), margin=0.5)
    # boats out on the water
    b.scatter(
        int(rng.integers(4, 10)),
        60,
        lambda: (rng.uniform(4, W - 4), rng.uniform(base + 8, D - 4)),
        lambda x, y: b.place(
            "boat", b.snap(x), b.snap(y), int(rng.integers(2)), ("water",), margin=2.0
        ),
    )
    # umbrellas on the sand, beach chairs beside them, a few chairs alone
    sand_y0, sand_y1 = y_p + 2.0, float(ys.min())
    n_umb = max(6, int(rng.integers(14, 30) * W / 256.0))
    before = len(b.objects.get("umbrella", []))
    b.scatter(
        n_umb,
        8 * n_umb,
        lambda: (rng.uniform(3, W - 3), rng.uniform(sand_y0, sand_y1)),
        lambda x, y: b.place("umbrella", b.snap(x), b.snap(y), 0, ("sand",), margin=1.0),
    )
    for u in b.objects.get("umbrella", [])[before:]:
        for _ in range(int(rng.integers(1, 3))):
            dx, dy = rng.choice([(2.5, 0.0), (-2.5, 0.0), (0.0, 2.5), (0.0, -2.5)], axis=0) * [
                1.0,
                1.0,
            ]
            axis = 1 if dx != 0 else 0
            b.place(
                "beach chair",
                u[0] + dx + (0.5 * np.sign(dx)),
                u[1] + dy + 0.5 * np.sign(dy),
                axis,
                ("sand",),
                margin=0.0,
            )
    b.scatter(
        int(rng.integers(2, 6)),
        30,
        lambda: (rng.uniform(3, W - 3), rng.uniform(sand_y0, sand_y1)),
        lambda x, y: b.place("beach chair", b.snap(x), b.snap(y), 1, ("sand",), margin=1.0),
    )
    # promenade traffic and furniture
    _road_traffic(b, [], [y_p - 10.0], 10.0, p_parked=0.45, n_buses=int(rng.integers(1, 3)))
    t = rng.uniform(3.0, 10.0)
    while t < W - 3.0:
        b.place("lamp post", t, y_p - 4.5, 0, ("sidewalk",))
        if rng.random() < 0.5:
            b.place("bench", t + 4.0, y_p - 1.0, 0, ("sidewalk",), margin=0.5)
        t += rng.uniform(15.0, 22.0)
    # land behind the promenade: buildings, houses, trees, maybe a plaza
    land_y1 = y_p - 21.0
    if land_y1 > 4.0:
        b.paint_rect(0.0, 0.0, W, y_p - 18.0, "grass")
    if land_y1 > 24.0:
        n_build = int(rng.integers(4, 9) * W / 256.0) + 1
        b.scatter(
            n_build,
            40,
            lambda: (
                rng.uniform(10, W - 10),
                rng.uniform(12.0, land_y1 - 8.0),
                rng.uniform(14.0, 30.0),
                rng.uniform(12.0, 22.0),
            ),
            lambda x, y, w, d: b.box(
                "building",
                x - w / 2,
                max(y - d / 2, 2.0),
                x + w / 2,
                min(y + d / 2, land_y1),
                b.building_height(10.0, 35.0),
                ("grass",),
                margin=3.0,
            ),
        )
        n_house = int(rng.integers(5, 12) * W / 256.0)
        b.scatter(
            n_house,
            6 * n_house + 1,
            lambda: (
                rng.uniform(8, W - 8),
                rng.uniform(8.0, land_y1 - 6.0),
                rng.uniform(8.0, 12.0),
                rng.uniform(8.0, 11.0),
                rng.uniform(5.0, 7.0),
            ),
            lambda x, y, w, d, h: b.place(
                "house",
                b.snap(x),
                b.snap(y),
                0,
                ("grass",),
                margin=2.0,
                parts=_house_parts(w, d, h),
            ),
        )
        if rng.random() < 0.6 and land_y1 > 26.0:
            b.scatter(
                1,
                10,
                lambda: (rng.uniform(12.0, W - 12.0),),
                lambda x: _plaza_if_free(b, x - 11.0, land_y1 - 22.0, x + 11.0, land_y1),
            )
    if land_y1 > 4.0:
        b.scatter(
            int(rng.integers(20, 40) * W / 256.0) + 2,
            120,
            lambda: (rng.uniform(2, W - 2), rng.uniform(2.0, land_y1)),
            lambda x, y: b.tree(x, y, ("grass",)),
        )


def _plaza_if_free(b: _Builder, x0, y0, x1, y1) -> bool:
    i0, i1 = b.span(x0, x1)
    j0, j1 = b.span(y0, y1)
    if i0 < 0 or j0 < 0 or i1 > b.X or j1 > b.Y or b.vol[i0:i1, j0:j1].any():
        return False
    _plaza(b, x0, y0, x1, y1, trees=False)
    return True


_STYLE_FNS = {
    "downtown": _downtown,
    "residential": _residential,
    "park": _park,
    "waterfront": _waterfront,
}


# --------------------------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------------------------


def build_scene(seed: int, style: str, spec: SceneSpec = SceneSpec()) -> Scene:
    """Generate the scene of (seed, style, spec): labels uint8[X, Y, Z] and object centres.

    Deterministic: the same arguments give identical labels and objects. Different styles use
    different random streams even with the same seed.
    """
    if style not in _STYLE_FNS:
        raise ValueError(f"unknown style {style!r}; styles: {', '.join(STYLES)}")
    if not isinstance(spec, SceneSpec):
        raise TypeError(f"spec must be a SceneSpec, got {type(spec).__name__}")
    if min(spec.extent[:2]) < MIN_EXTENT:
        raise ValueError(f"scenes need at least {MIN_EXTENT} m horizontally, got {spec.extent}")
    seed = int(seed)
    rng = np.random.default_rng([seed & 0xFFFFFFFF, seed >> 32 & 0xFFFFFFFF, STYLES.index(style)])
    b = _Builder(spec, rng)
    _STYLE_FNS[style](b)
    labels, instances, objects = b.finish()
    return Scene(
        labels=labels,
        objects=objects,
        instance_ids=instances,
        colours=paint_colours(objects, seed, style, spec),
        style=style,
        seed=seed,
        spec=spec,
    )


_CENTRAL = 0.35  # rare colours favour instances within this fraction of the extent of the centre


def paint_colours(
    objects: dict[str, np.ndarray], seed: int, style: str, spec: SceneSpec = SceneSpec()
) -> dict[str, np.ndarray]:
    """Colour ids (`COLOURS`) per object of each coloured class (`COLOUR_PALETTES`): each rare
    colour goes to one instance (while there are instances), the others draw a common colour.
    Rare colours favour instances near the scene centre (20:1 within 35% of the extent), where
    tasks can use them: starts keep the episode map inside the scene. A random stream of its own
    (seed, style), so colours do not move the layout."""
    rng = np.random.default_rng(
        [seed & 0xFFFFFFFF, seed >> 32 & 0xFFFFFFFF, STYLES.index(style), 1]
    )
    centre = np.array(spec.extent[:2]) / 2
    out = {}
    for name, (common, rare) in COLOUR_PALETTES.items():
        centres = objects.get(name, np.zeros((0, 3), np.float32))
        count = len(centres)
        if count == 0:
            out[name] = np.zeros(0, np.uint8)
            continue
        ids = np.array([COLOURS.index(c) for c in common], np.uint8)
        weights = np.array(list(common.values()), np.float64)
        colours = ids[rng.choice(len(ids), count, p=weights / weights.sum())]
        central = np.all(np.abs(centres[:, :2] - centre) <= _CENTRAL * 2 * centre, axis=1)
        favour = np.where(central, 20.0, 1.0)
        chosen = rng.choice(count, min(count, len(rare)), replace=False, p=favour / favour.sum())
        colours[chosen] = [COLOURS.index(c) for c in rare[: len(chosen)]]
        out[name] = colours.astype(np.uint8)
    return out


def colour_table(scene_colours: dict[str, np.ndarray]) -> np.ndarray:
    """u8[C, 256]: [class id, instance value] -> colour id (0: uncoloured, or no such object),
    the lookup perception uses on a rendered (label, instance) pair."""
    table = np.zeros((len(CLASSES), MAX_INSTANCES + 1), np.uint8)
    for name, ids in scene_colours.items():
        table[class_id(name), 1 : 1 + len(ids)] = ids
    return table


def generate_scene(seed: int, style: str, spec: SceneSpec = SceneSpec()) -> np.ndarray:
    """uint8[X, Y, Z] label grid of `build_scene(seed, style, spec)` (scene frame, `grid(spec)`)."""
    return build_scene(seed, style, spec).labels
