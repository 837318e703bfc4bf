"""Goal instances a description can name, and their text ("the red tent near a tree")."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from apex_jax.sim.scenes import (
    CLASSES,
    COLOUR_PALETTES,
    COLOURS,
    TARGETS,
    Scene,
    class_id,
)

__all__ = [
    "context_of",
    "CONTEXT_CLASSES",
    "CONTEXT_RADIUS",
    "describable_goals",
    "describe",
    "Goal",
]


class Goal(NamedTuple):
    """A describable goal instance of a scene: class id, instance value, colour id, centre."""

    target: int
    instance: int
    colour: int
    centre: np.ndarray


def describable_goals(scene: Scene, categories: tuple[str, ...] = ()) -> list[Goal]:
    """The instances a description identifies in `scene`: of each coloured target category, the
    instances whose colour no other instance of the category has; of each uncoloured one, the
    instance if it is the only one. Ordered by class, then instance. categories: only these
    target categories (empty: every one of `scenes.TARGETS`)."""
    out = []
    for name in categories or TARGETS:
        centres = scene.objects.get(name)
        if centres is None or not len(centres):
            continue
        if name in COLOUR_PALETTES:
            colours = scene.colours[name]
            counts = np.bincount(colours, minlength=len(COLOURS))
            picks = [i for i in range(len(centres)) if counts[colours[i]] == 1]
        else:
            colours = np.zeros(len(centres), np.uint8)
            picks = [0] if len(centres) == 1 else []
        out += [
            Goal(class_id(name), i + 1, int(colours[i]), centres[i].astype(np.float64))
            for i in picks
        ]
    return out


CONTEXT_CLASSES: tuple[str, ...] = (
    "tree",
    "house",
    "building",
    "fountain",
    "bus",
    "car",
    "tent",
    "umbrella",
    "boat",
    "pier",
    "playground",
    "sandbox",
    "bench",
    "picnic table",
    "campfire",
    "lamp post",
    "beach chair",
)
"""Classes a description may name as the goal's surroundings ("near the tree"), by default."""
CONTEXT_RADIUS = 12.0
"""Metres (horizontal) within which the nearest object of a context class is named."""


def context_of(
    goal: Goal,
    scene: Scene,
    classes: tuple[str, ...] = CONTEXT_CLASSES,
    radius: float = CONTEXT_RADIUS,
) -> tuple[str, int] | None:
    """(class name, index into scene.objects[name]) of the object of another class in `classes`
    whose centre is horizontally nearest the goal's, within `radius` metres; None if none is."""
    name = CLASSES[goal.target]
    best, best_d = None, radius
    for other in classes:
        centres = scene.objects.get(other)
        if other == name or centres is None or not len(centres):
            continue
        gaps = np.linalg.norm(centres[:, :2] - goal.centre[:2], axis=1)
        index = int(np.argmin(gaps))
        if gaps[index] < best_d:
            best, best_d = (other, index), float(gaps[index])
    return best


def describe(goal: Goal, scene: Scene, context: tuple[str, int] | None = None) -> str:
    """The goal's text: "the {colour} {category}" and, for a context object (`context_of`'s,
    computed with its defaults when None), " near the {its class}" ("the red tent near the
    tree")."""
    name = CLASSES[goal.target]
    text = f"the {COLOURS[goal.colour]} {name}" if goal.colour else f"the {name}"
    if context is None:
        context = context_of(goal, scene)
    return text if context is None else f"{text} near the {context[0]}"
