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

__all__ = ["describable_goals", "describe", "Goal"]


class Goal(NamedTuple):
    """A describable goal instance of a scene: class id, instance value, colour id, centre."""

    target: int
    instance: int
    colour: int
    centre: np.ndarray


def describable_goals(scene: Scene) -> list[Goal]:
    """The instances a description identifies in `scene`: of each coloured target category, the
    instances whose colour no other instance of the category has; of each uncoloured one, the
    instance if it is the only one. Ordered by class, then instance."""
    out = []
    for name in TARGETS:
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


_CONTEXT = (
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
_CONTEXT_RADIUS = 12.0


def describe(goal: Goal, scene: Scene) -> str:
    """The goal's text: "the {colour} {category}" and, when an object of another class stands
    within 12 m, " near the {nearest one's class}" ("the red tent near the tree")."""
    name = CLASSES[goal.target]
    text = f"the {COLOURS[goal.colour]} {name}" if goal.colour else f"the {name}"
    best, best_d = None, _CONTEXT_RADIUS
    for other in _CONTEXT:
        centres = scene.objects.get(other)
        if other == name or centres is None or not len(centres):
            continue
        d = float(np.min(np.linalg.norm(centres[:, :2] - goal.centre[:2], axis=1)))
        if d < best_d:
            best, best_d = other, d
    return text if best is None else f"{text} near the {best}"
