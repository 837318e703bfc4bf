"""Scenes from a user's 3D data: a mesh (GLB / glTF, OBJ, PLY) or a labelled point cloud (PLY,
NPZ) voxelised into the arrays a procedural `Scene` has, so that tasks, offline maps, the env
and the evaluation do not know where a scene came from.

A name map (`NameMap`, a JSON file) gives every part a class of `CLASSES`: a mesh part's node,
geometry or material name, or a point's label (a name, or an integer written as text), matched
by shell-style patterns in file order. The input's frame is taken as metres with `up` its
vertical axis ("z", or "y": glTF's own convention, the default for .glb / .gltf); `scale`
converts its units first.

Voxelisation, on `SceneSpec`'s grid (docs/scenes.md):
- The ground is flat at `ground` (default: the lowest point of the mapped data), which lands on
  the top of the spec's ground layers; anything below it is dropped. The horizontal extent is
  the mapped data's (or `crop`), grown by `pad`; the height is at least the default scene's.
- A mesh part is one object (one instance of its class). A voxel belongs to it when the voxel's
  centre lies inside the part (a watertight part), else, for an open part or one too thin to
  hold a voxel centre, when the part's surface passes through the voxel. Parts are written in
  the order of their names; a voxel keeps the first part that took it.
- A point-cloud voxel takes the class most of its points have (the lowest class id on ties); an
  object is the points of one (class, instance) pair, or, where points carry no instance (0 or
  below), each 26-connected piece of a class.
- Ground classes (`GROUND_CLASSES`: grass, road, plaza, water, a pool, ...) paint the ground
  layers of the columns they cover (a pool with its instance, as the procedural pools); other
  columns get the map's `ground` class. Ground geometry above the ground is flattened into it.
- Colours of coloured target classes (`COLOUR_PALETTES`): the map's colour patterns first, then
  the nearest of `COLOUR_RGB` to the part's material or points' colour, then the class's most
  common colour.

Every problem of the input is a `SceneImportError` (a ValueError) of one line naming it.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from apex_jax.sim.scenes.classes import (
    CLASSES,
    COLOUR_PALETTES,
    COLOUR_RGB,
    COLOURS,
    GROUND_CLASSES,
    class_id,
)
from apex_jax.sim.scenes.spec import MAX_INSTANCES, Scene, SceneSpec

__all__ = [
    "IGNORE",
    "MESH_FORMATS",
    "NameMap",
    "POINT_FORMATS",
    "SceneImportError",
    "import_scene",
    "load_name_map",
]

MESH_FORMATS = (".glb", ".gltf", ".obj", ".ply")
POINT_FORMATS = (".ply", ".npz")
IGNORE = "ignore"
"""A name map's class for parts to leave out."""
_PACK_BITS = 31  # the renderer packs a voxel's three coordinates (each in [-1, n]) in an int32


class SceneImportError(ValueError):
    """A problem of the input, the name map or the size asked for (one line)."""


@dataclasses.dataclass(frozen=True)
class NameMap:
    """Which class each name of the input gets (module docstring).

    classes: (pattern, class name or IGNORE) pairs, the first match wins. colours: (pattern,
    colour name) pairs for coloured target classes. default: the class of names no pattern
    matches (None: such names are an error). ground: the ground class of columns that no ground
    part covers.
    """

    classes: tuple[tuple[str, str], ...]
    colours: tuple[tuple[str, str], ...] = ()
    default: str | None = None
    ground: str = "grass"

    def __post_init__(self):
        unknown = [c for _, c in self.classes if c != IGNORE and c not in CLASSES[1:]]
        if self.default not in (None, IGNORE) and self.default not in CLASSES[1:]:
            unknown.append(self.default)
        if unknown:
            raise SceneImportError(f"name map: {sorted(set(unknown))} are not classes of CLASSES")
        if self.ground not in GROUND_CLASSES or self.ground == "pool":
            raise SceneImportError(f"name map: ground {self.ground!r} is not a ground class")
        bad = [c for _, c in self.colours if c not in COLOURS[1:]]
        if bad:
            raise SceneImportError(f"name map: {sorted(set(bad))} are not colours of COLOURS")

    def class_of(self, names: Sequence[str]) -> str | None:
        """The class of a part known by `names` (node, geometry, material: the first name any
        pattern matches decides), `default` when none matches."""
        for pattern, name in self.classes:
            if any(fnmatch.fnmatchcase(n, pattern) for n in names if n):
                return name
        return self.default

    def colour_of(self, names: Sequence[str]) -> str | None:
        for pattern, colour in self.colours:
            if any(fnmatch.fnmatchcase(n, pattern) for n in names if n):
                return colour
        return None


def load_name_map(path) -> NameMap:
    """The `NameMap` of a JSON file {"classes": {pattern: class}, "colours": {pattern: colour},
    "default": class or "ignore", "ground": class} (only "classes" required)."""
    path = Path(path)
    if not path.is_file():
        raise SceneImportError(f"{path}: no such name map")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SceneImportError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(data, dict) or not isinstance(data.get("classes"), dict):
        raise SceneImportError(f"{path}: needs an object with a 'classes' object")
    unknown = sorted(set(data) - {"classes", "colours", "default", "ground"})
    if unknown:
        raise SceneImportError(f"{path}: unknown keys {unknown}")
    return NameMap(
        classes=tuple((str(k), str(v)) for k, v in data["classes"].items()),
        colours=tuple((str(k), str(v)) for k, v in data.get("colours", {}).items()),
        default=data.get("default"),
        ground=str(data.get("ground", "grass")),
    )


class _Part(NamedTuple):
    """One mesh part in the input frame: its names (node, geometry, material), vertices
    f64[V, 3], faces i[F, 3], watertight, and its colour u8[3] or None."""

    names: tuple[str, ...]
    vertices: np.ndarray
    faces: np.ndarray
    watertight: bool
    rgb: np.ndarray | None


def _z_up(points: np.ndarray, up: str) -> np.ndarray:
    if up == "z":
        return points
    # y up (glTF): x stays east, -z is north, y is up
    return np.stack([points[:, 0], -points[:, 2], points[:, 1]], axis=1)


def _rgb_of(mesh) -> np.ndarray | None:
    visual = getattr(mesh, "visual", None)
    factor = getattr(getattr(visual, "material", None), "baseColorFactor", None)
    if factor is not None:
        return np.asarray(factor, np.float64)[:3]
    if visual is not None and getattr(visual, "kind", None) in ("face", "vertex"):
        return np.asarray(visual.main_color, np.float64)[:3]
    return None


def _read_mesh(path: Path, up: str, scale: float) -> list[_Part]:
    import trimesh

    try:  # unprocessed: trimesh would drop the faces of non-finite vertices
        scene = trimesh.load(str(path), force="scene", process=False)
    except Exception as e:  # a damaged or foreign file: whatever the loader raised
        raise SceneImportError(f"{path}: not a readable mesh ({type(e).__name__}: {e})") from e
    if not isinstance(scene, trimesh.Scene):
        raise SceneImportError(f"{path}: not a mesh scene ({type(scene).__name__})")
    parts = []
    for node in sorted(scene.graph.nodes_geometry):
        transform, geometry = scene.graph[node]
        mesh = scene.geometry[geometry]
        faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), np.int64)
        if not len(faces):
            continue
        vertices = np.asarray(mesh.vertices, np.float64)
        if not np.all(np.isfinite(vertices)):
            bad = int(np.sum(~np.all(np.isfinite(vertices), axis=1)))
            raise SceneImportError(f"{path}: {bad} vertices of part {node!r} are not finite")
        vertices = vertices @ np.asarray(transform)[:3, :3].T + np.asarray(transform)[:3, 3]
        # vertices merged by position, so that a closed part reads as watertight
        merged = trimesh.Trimesh(_z_up(vertices * scale, up), faces, process=True)
        material = getattr(getattr(mesh.visual, "material", None), "name", None) or ""
        parts.append(
            _Part(
                (str(node), str(geometry), str(material)),
                np.asarray(merged.vertices, np.float64),
                np.asarray(merged.faces, np.int64),
                bool(merged.is_watertight),
                _rgb_of(mesh),
            )
        )
    if not parts:
        raise SceneImportError(f"{path}: no faces (a mesh is needed; points need labels)")
    return parts


class _Points(NamedTuple):
    points: np.ndarray  # f64[N, 3], input frame
    names: np.ndarray  # str[N]: each point's label as text
    instances: np.ndarray  # i64[N]: 0 or below: none
    rgb: np.ndarray | None  # f64[N, 3] or None


def _read_points(path: Path, up: str, scale: float) -> _Points:
    if path.suffix.lower() == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                fields = {k: data[k] for k in data.files}
        except Exception as e:  # a damaged zip or a pickled array
            raise SceneImportError(f"{path}: not a readable npz ({type(e).__name__})") from e
    else:
        import trimesh

        try:
            cloud = trimesh.load(str(path))
        except Exception as e:  # a damaged or foreign file: whatever the loader raised
            raise SceneImportError(f"{path}: not a readable PLY ({type(e).__name__}: {e})") from e
        raw = cloud.metadata.get("_ply_raw", {}).get("vertex", {}).get("data", {})
        fields = {k: np.asarray(v).reshape(-1) for k, v in raw.items()}
        if "points" not in fields and {"x", "y", "z"} <= set(fields):
            fields["points"] = np.stack([fields["x"], fields["y"], fields["z"]], axis=1)
        if {"red", "green", "blue"} <= set(fields):
            fields["rgb"] = np.stack([fields["red"], fields["green"], fields["blue"]], axis=1)
    missing = [k for k in ("points", "label") if k not in fields]
    if missing:
        raise SceneImportError(f"{path}: a labelled point cloud needs {missing} per point")
    points = np.asarray(fields["points"], np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or not len(points):
        raise SceneImportError(f"{path}: points must be [N, 3], N > 0, got {points.shape}")
    count = len(points)
    instances = np.asarray(fields.get("instance", np.zeros(count)), np.int64).reshape(-1)
    labels = np.asarray(fields["label"]).reshape(-1)
    rgb = fields.get("rgb")
    if len(labels) != count or len(instances) != count or (rgb is not None and len(rgb) != count):
        raise SceneImportError(f"{path}: label, instance and rgb need one entry per point")
    return _Points(
        _z_up(points * scale, up),
        labels.astype(str),
        instances,
        None if rgb is None else np.asarray(rgb, np.float64).reshape(count, 3),
    )


def _nearest_colour(rgb: np.ndarray) -> str:
    names = list(COLOUR_RGB)
    table = np.array([COLOUR_RGB[n] for n in names], np.float64)
    return names[int(np.argmin(np.sum((table - rgb) ** 2, axis=1)))]


def _colour_id(name: str, rgb: np.ndarray | None, names: Sequence[str], name_map: NameMap) -> int:
    chosen = name_map.colour_of(names)
    if chosen is None and rgb is not None:
        chosen = _nearest_colour(rgb)
    if chosen is None:
        common = COLOUR_PALETTES[name][0]
        chosen = max(common, key=lambda c: common[c])
    return COLOURS.index(chosen)


class _Frame(NamedTuple):
    """Where the input lands: the input-frame point at the scene's origin, and the spec."""

    origin: np.ndarray  # f64[3]
    spec: SceneSpec


def _frame(points: np.ndarray, voxel_size: float, crop, pad: float, ground: float | None) -> _Frame:
    """The scene grid around mapped input points f64[N, 3] (input frame)."""
    if not np.all(np.isfinite(points)):
        bad = int(np.sum(~np.all(np.isfinite(points), axis=1)))
        raise SceneImportError(f"{bad} vertices or points are not finite")
    z0 = float(points[:, 2].min()) if ground is None else float(ground)
    lo, hi = points[:, :2].min(axis=0), points[:, :2].max(axis=0)
    if crop is not None:
        lo, hi = np.asarray(crop[:2], np.float64), np.asarray(crop[2:], np.float64)
        if np.any(hi <= lo):
            raise SceneImportError(f"crop {list(crop)}: needs x0 < x1 and y0 < y1")
    lo, hi = lo - pad, hi + pad
    default = SceneSpec()
    ground_layers = max(1, int(math.floor(default.ground_height / voxel_size + 0.5)))
    top = float(points[:, 2].max()) - z0
    nx, ny = (int(math.ceil(n / voxel_size - 1e-9)) for n in hi - lo)
    nz = max(
        int(math.ceil(default.extent[2] / voxel_size - 1e-9)),
        ground_layers + int(math.ceil(top / voxel_size - 1e-9)) + 2,
    )
    shape = (max(nx, 1), max(ny, 1), nz)
    bits = sum(max(1, int(n + 1).bit_length()) for n in shape)
    if bits > _PACK_BITS or math.prod(shape) * 4 >= 2**31:
        raise SceneImportError(
            f"the scene would be {shape[0]} x {shape[1]} x {shape[2]} voxels of {voxel_size} m, "
            "more than the renderer indexes (coordinates in 31 bits, under 2^29 voxels): crop it "
            "(--crop) or take larger voxels (--voxel-size)"
        )
    spec = SceneSpec(shape, voxel_size, ground_layers * voxel_size)
    return _Frame(np.array([lo[0], lo[1], z0 - spec.surface_z]), spec)


def _inside(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """bool[P]: points f64[P, 3] inside a closed mesh, by its generalised winding number (the
    solid angle its triangles subtend, over 4 pi: 1 inside, 0 outside; Van Oosterom and
    Strackee's formula), in chunks that bound the memory."""
    triangles = vertices[faces]  # [F, 3, 3]
    out = np.zeros(len(points), bool)
    step = max(1, 2_000_000 // max(len(faces), 1))
    for first in range(0, len(points), step):
        rel = triangles[None] - points[first : first + step, None, None]  # [P, F, 3, 3]
        a, b, c = rel[:, :, 0], rel[:, :, 1], rel[:, :, 2]
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("pfi,pfi->pf", a, b) * lc
            + np.einsum("pfi,pfi->pf", b, c) * la
            + np.einsum("pfi,pfi->pf", c, a) * lb
        )
        winding = np.sum(np.arctan2(det, den), axis=1) / (2 * math.pi)
        out[first : first + step] = np.abs(winding) > 0.5
    return out


def _surface_points(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> np.ndarray:
    """f64[P, 3]: points on every triangle at most `spacing` apart along its edges (a
    barycentric lattice of each triangle, its corners included)."""
    triangles = vertices[faces]  # [F, 3, 3]
    longest = np.max(np.linalg.norm(triangles - np.roll(triangles, 1, axis=1), axis=2), axis=1)
    steps = np.maximum(1, np.ceil(longest / spacing).astype(np.int64))
    out = []
    for n in np.unique(steps):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        u, v = i[keep] / n, j[keep] / n  # [Q]
        tri = triangles[steps == n]  # [T, 3, 3]
        a, b, c = tri[:, 0, None], tri[:, 1, None], tri[:, 2, None]
        out.append((a + u[:, None] * (b - a) + v[:, None] * (c - a)).reshape(-1, 3))
    return np.concatenate(out)


def _voxels_of_part(part: _Part, frame: _Frame, footprint: bool = False) -> np.ndarray:
    """i64[M, 3]: the voxels of one mesh part (module docstring), inside the grid: those whose
    centre lies inside a watertight part, and those its surface passes that are not next to one
    of them (a part's features thinner than a voxel: a pole, a bench's seat, an open sheet).
    footprint: every voxel its surface passes too (a ground part paints every column it
    covers)."""
    from scipy import ndimage

    s = frame.spec.voxel_size
    shape = np.array(frame.spec.shape)
    vertices = part.vertices - frame.origin
    lo = np.clip(np.floor(vertices.min(axis=0) / s).astype(int) - 1, 0, shape)
    hi = np.clip(np.floor(vertices.max(axis=0) / s).astype(int) + 2, 0, shape)
    if np.any(hi <= lo):
        return np.zeros((0, 3), np.int64)
    solid = np.zeros(hi - lo, bool)  # the part's box in the grid, one voxel of margin
    if part.watertight:
        cells = np.stack(np.meshgrid(*map(np.arange, lo, hi), indexing="ij"), -1).reshape(-1, 3)
        solid.reshape(-1)[:] = _inside(vertices, part.faces, (cells + 0.5) * s)
    surface = np.floor(_surface_points(vertices, part.faces, s / 2) / s).astype(np.int64) - lo
    surface = surface[np.all((surface >= 0) & (surface < hi - lo), axis=1)]
    near = np.asarray(ndimage.binary_dilation(solid, np.ones((3, 3, 3), bool)), bool)  # 26 nbrs
    thin = np.zeros_like(solid)
    thin[tuple(surface.T)] = True
    voxels = np.argwhere(solid | (thin & (footprint | ~near))) + lo
    return voxels[np.all(voxels < shape, axis=1)]


class _Canvas:
    """The grids of the scene being imported: objects and ground painted in, then the Scene."""

    def __init__(self, frame: _Frame, ground: str):
        spec = self.spec = frame.spec
        self.labels = np.zeros(spec.shape, np.uint8)
        self.instances = np.zeros(spec.shape, np.uint8)
        self.ground = np.full(spec.shape[:2], class_id(ground), np.uint8)
        self.ground_instances = np.zeros(spec.shape[:2], np.uint8)
        self.objects: dict[str, list] = {}
        self.colours: dict[str, list] = {}

    def _record(self, name: str, voxels: np.ndarray, colour: int) -> int:
        """Record an object of class `name` (its voxels i[M, 3]); returns its instance value."""
        if len(self.objects.get(name, ())) >= MAX_INSTANCES:
            raise SceneImportError(f"more than {MAX_INSTANCES} objects of class {name!r}")
        s = self.spec.voxel_size
        centre = (voxels.min(axis=0) + voxels.max(axis=0) + 1) * s / 2
        if name == "pool":  # flush with the ground, as the procedural pools
            centre[2] = (self.spec.ground_layers - 0.5) * s
        self.objects.setdefault(name, []).append(centre)
        if name in COLOUR_PALETTES:
            self.colours.setdefault(name, []).append(colour)
        return len(self.objects[name])

    def paint(self, name: str, voxels: np.ndarray, colour: int = 0) -> None:
        """Voxels i[M, 3] of one part of class `name`: a ground class paints their columns (a
        pool as an object of its own), another class is an object of the voxels above the
        ground that no earlier part took."""
        if name in GROUND_CLASSES:
            self.ground[voxels[:, 0], voxels[:, 1]] = class_id(name)
            if name == "pool":
                value = self._record(name, voxels, 0)
                self.ground_instances[voxels[:, 0], voxels[:, 1]] = value
            return
        voxels = voxels[voxels[:, 2] >= self.spec.ground_layers]
        voxels = voxels[self.labels[tuple(voxels.T)] == 0]
        if not len(voxels):
            return
        value = self._record(name, voxels, colour)
        self.labels[tuple(voxels.T)] = class_id(name)
        self.instances[tuple(voxels.T)] = value

    def scene(self, source: str) -> Scene:
        g = self.spec.ground_layers
        labels, instances = self.labels, self.instances
        labels[:, :, :g] = self.ground[:, :, None]
        instances[:, :, :g] = self.ground_instances[:, :, None]
        return Scene(
            labels=labels,
            objects={
                k: np.asarray(v, np.float32).reshape(-1, 3) for k, v in sorted(self.objects.items())
            },
            instance_ids=np.where(labels != 0, instances, 0).astype(np.uint8),
            colours={k: np.asarray(v, np.uint8) for k, v in sorted(self.colours.items())},
            style=f"imported:{source}",
            seed=0,
            spec=self.spec,
        )


def _unmapped(names: Sequence[str], name_map: NameMap, source: Path) -> None:
    missing = sorted({n for n in names if name_map.class_of((n,)) is None})
    if missing:
        shown = ", ".join(missing[:10]) + (
            f" and {len(missing) - 10} more" if len(missing) > 10 else ""
        )
        raise SceneImportError(
            f"{source}: the name map gives no class to {len(missing)} names ({shown}); map them "
            "or set a 'default'"
        )


def _import_mesh(path, name_map, voxel_size, crop, pad, ground, up, scale) -> Scene:
    parts = _read_mesh(path, up, scale)
    classes = []
    for part in parts:
        name = name_map.class_of(part.names)
        if name is None:
            _unmapped([part.names[0]], name_map, path)
        classes.append(name)
    kept = [(p, c) for p, c in zip(parts, classes, strict=True) if c != IGNORE]
    if not kept:
        raise SceneImportError(
            f"{path}: the name map maps none of its {len(parts)} parts to a class "
            f"(first names: {', '.join(p.names[0] for p in parts[:5])})"
        )
    frame = _frame(np.concatenate([p.vertices for p, _ in kept]), voxel_size, crop, pad, ground)
    canvas = _Canvas(frame, name_map.ground)
    for part, name in kept:
        voxels = _voxels_of_part(part, frame, footprint=name in GROUND_CLASSES)
        if len(voxels):
            coloured = name in COLOUR_PALETTES
            colour = _colour_id(name, part.rgb, part.names, name_map) if coloured else 0
            canvas.paint(name, voxels, colour)
    return canvas.scene(path.name)


def _import_points(path, name_map, voxel_size, crop, pad, ground, up, scale) -> Scene:
    from scipy import ndimage

    cloud = _read_points(path, up, scale)
    names = np.unique(cloud.names)
    _unmapped(list(names), name_map, path)
    class_of = {n: name_map.class_of((n,)) for n in names}
    keep = np.array([class_of[n] != IGNORE for n in cloud.names])
    if not keep.any():
        raise SceneImportError(
            f"{path}: the name map maps none of its {len(names)} labels to a class "
            f"(labels: {', '.join(names[:5])})"
        )
    points = cloud.points[keep]
    frame = _frame(points, voxel_size, crop, pad, ground)
    spec = frame.spec
    ids = np.array([class_id(class_of[n]) for n in cloud.names[keep]], np.int64)
    voxel = np.floor((points - frame.origin) / spec.voxel_size).astype(np.int64)
    inside = np.all((voxel >= 0) & (voxel < np.array(spec.shape)), axis=1)
    voxel, ids, inst = voxel[inside], ids[inside], cloud.instances[keep][inside]
    labels_of = cloud.names[keep][inside]
    rgb = None if cloud.rgb is None else cloud.rgb[keep][inside]
    flat = np.ravel_multi_index(voxel.T, spec.shape)
    # each voxel's class: the most points, the lowest id on ties
    pairs, counts = np.unique(flat * len(CLASSES) + ids, return_counts=True)
    order = np.lexsort((pairs % len(CLASSES), -counts, pairs // len(CLASSES)))
    first = np.unique(pairs[order] // len(CLASSES), return_index=True)[1]
    winner = pairs[order][first]
    voxel_class = np.zeros(math.prod(spec.shape), np.int64)
    voxel_class[winner // len(CLASSES)] = winner % len(CLASSES)
    canvas = _Canvas(frame, name_map.ground)
    mine = voxel_class[flat] == ids  # the points of the class their voxel took
    for cid in np.unique(ids):
        name = CLASSES[cid]
        of_class = mine & (ids == cid)
        if name in GROUND_CLASSES and name != "pool":
            canvas.paint(name, voxel[of_class])
            continue
        groups = [of_class & (inst == value) for value in np.unique(inst[of_class & (inst > 0)])]
        loose = of_class & (inst <= 0)
        if loose.any():  # no instance: each connected piece of the class is an object
            grid = np.zeros(spec.shape, bool)
            grid[tuple(voxel[loose].T)] = True
            pieces, count = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))  # pyright: ignore[reportGeneralTypeIssues]
            piece = pieces[tuple(voxel.T)]
            groups += [loose & (piece == k) for k in range(1, count + 1)]
        for group in groups:
            colour = 0
            if name in COLOUR_PALETTES:
                mean = None if rgb is None else rgb[group].mean(axis=0)
                colour = _colour_id(name, mean, tuple(np.unique(labels_of[group])), name_map)
            canvas.paint(name, np.unique(voxel[group], axis=0), colour)
    return canvas.scene(path.name)


def import_scene(
    path,
    name_map: NameMap,
    voxel_size: float = 1.0,
    crop: Sequence[float] | None = None,
    pad: float = 0.0,
    ground: float | None = None,
    up: str | None = None,
    scale: float = 1.0,
    points: bool | None = None,
) -> Scene:
    """The `Scene` of a mesh or labelled point cloud at `path` (module docstring).

    voxel_size: metres (the simulator's 1 m by default). crop: (x0, y0, x1, y1) metres of the
    input (after `up` and `scale`) to keep (default: the mapped data's extent); pad: metres of
    ground added around it. ground: the input's ground height in metres (default: its lowest
    mapped point). up: "z" or "y" (default "y" for .glb / .gltf, "z" otherwise). scale: input
    units to metres. points: read a .ply as a labelled point cloud (default: a .ply with a
    `label` property per vertex is one). Raises SceneImportError (one line) on any problem.
    """
    path = Path(path)
    if not path.is_file():
        raise SceneImportError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix not in MESH_FORMATS + POINT_FORMATS:
        raise SceneImportError(
            f"{path}: unknown format {suffix!r}; meshes {MESH_FORMATS}, point clouds "
            f"{POINT_FORMATS}"
        )
    if not (voxel_size > 0 and math.isfinite(voxel_size) and scale > 0 and math.isfinite(scale)):
        raise SceneImportError(f"voxel_size and scale must be positive, got {voxel_size}, {scale}")
    if pad < 0 or not math.isfinite(pad):
        raise SceneImportError(f"pad must be >= 0 metres, got {pad}")
    up = up or ("y" if suffix in (".glb", ".gltf") else "z")
    if up not in ("y", "z"):
        raise SceneImportError(f"up must be 'y' or 'z', got {up!r}")
    if points is None:
        points = suffix == ".npz" or (suffix == ".ply" and _ply_has_labels(path))
    reader = _import_points if points else _import_mesh
    return reader(path, name_map, voxel_size, crop, pad, ground, up, scale)


def _ply_has_labels(path: Path) -> bool:
    """A PLY whose vertices carry a `label` property (read from the header)."""
    header = path.read_bytes()[:4096].split(b"end_header")[0]
    return b"property" in header and any(
        line.split()[-1:] == [b"label"]
        for line in header.splitlines()
        if line.startswith(b"property")
    )
