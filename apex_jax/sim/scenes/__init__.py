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

Modules, each importing only those above it: `classes` (the class table, colours and palettes,
object templates), `spec` (`SceneSpec`, `grid`, `Scene`, label-grid queries), `builder` (the
package's internal drawing tool, `Builder`), `styles` (the styles and their shared street
furniture), `generate` (`build_scene`, `paint_colours`, `colour_table`, `generate_scene`) and
`importer` (`import_scene`: a scene from a user's mesh or labelled point cloud, the same
arrays). This package re-exports the public names of all but the importer.
"""

from apex_jax.sim.scenes.classes import (
    AIR,
    CLASSES,
    COLOUR_PALETTES,
    COLOUR_RGB,
    COLOURS,
    GROUND_CLASSES,
    TARGETS,
    TEMPLATES,
    class_id,
    class_name,
)
from apex_jax.sim.scenes.generate import build_scene, colour_table, generate_scene, paint_colours
from apex_jax.sim.scenes.spec import (
    MAX_INSTANCES,
    Scene,
    SceneSpec,
    grid,
    instances,
    scene_summary,
)
from apex_jax.sim.scenes.styles import MIN_EXTENT, STYLE_CLASSES, STYLES

__all__ = [
    "AIR",
    "CLASSES",
    "COLOUR_PALETTES",
    "COLOUR_RGB",
    "COLOURS",
    "GROUND_CLASSES",
    "MAX_INSTANCES",
    "MIN_EXTENT",
    "STYLE_CLASSES",
    "STYLES",
    "TARGETS",
    "TEMPLATES",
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
