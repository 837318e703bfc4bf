"""The class table: class names and ids, the target and ground classes, the colours of object
instances with their palettes, and the object templates (the shapes the generator places)."""

from __future__ import annotations

import numpy as np

__all__ = [
    "AIR",
    "CLASS_U8",
    "CLASSES",
    "COLOUR_PALETTES",
    "COLOUR_RGB",
    "COLOURS",
    "GROUND_CLASSES",
    "TARGETS",
    "TEMPLATES",
    "class_id",
    "class_name",
]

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

COLOUR_RGB: dict[str, tuple[int, int, int]] = {
    "white": (235, 235, 235),
    "black": (25, 25, 25),
    "grey": (128, 128, 128),
    "red": (200, 30, 30),
    "blue": (30, 60, 200),
    "green": (40, 160, 50),
    "yellow": (230, 210, 40),
    "orange": (240, 140, 20),
    "purple": (130, 40, 160),
    "pink": (240, 150, 190),
    "brown": (120, 75, 35),
}
"""The sRGB (0-255) each colour of `COLOURS` is drawn in, and the one an imported object's
material colour is matched to (`importer`)."""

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
"""Label of empty space (`CLASSES[0]`)."""

CLASS_U8 = {name: np.uint8(i) for i, name in enumerate(CLASSES)}
"""Class name -> its id as a uint8 label value, as the generator writes it."""

TEMPLATES: dict[str, list[tuple]] = {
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
"""Object templates: parts (class, u0, v0, z0, u1, v1, z1) in metres around the object's
footprint centre, u along the object's length, v across, z above the ground surface (`Builder.place`
draws them; `sim.perception.detector.silhouette_areas` measures their smallest views)."""
