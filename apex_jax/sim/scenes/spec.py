"""A scene's size (`SceneSpec`) and voxel grid (`grid`), the generated world (`Scene`), and what
can be read off a label grid (`scene_summary`, `instances`)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from apex_jax.core.checks import check_fields
from apex_jax.core.geometry import GridSpec
from apex_jax.sim.scenes.classes import CLASSES, class_id

__all__ = ["MAX_INSTANCES", "grid", "instances", "Scene", "scene_summary", "SceneSpec"]

MAX_INSTANCES = 255
"""The generator places at most this many objects of one class in a scene, so that an object's
instance value (1 + its index within its class) fits the uint8 instance grid."""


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
        check_fields(self, ("voxel_size",), above=True)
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
