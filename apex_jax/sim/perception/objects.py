"""The objects a rendered frame shows, as every simulated perception model reads them.

The renderer's label image says which class each pixel shows and the instance image which
object of that class (1 + its index; 0 = none); the scene's colour table gives each object's
colour. `instance_colours` decodes the two images into sanitised (class, instance, colour) ids,
`colour_compatible` says whether an object's colour fits the description, and the relation codes
say how a caption (CAP) or a candidate box (GD) relates to the goal description.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from apex_jax.sim.scenes import CLASSES, COLOURS

NUM_CLASSES = len(CLASSES)
NUM_COLOURS = len(COLOURS)
NUM_INSTANCE_VALUES = 256
"""Instance images are u8: values 0..255 (0 = no object)."""

GOAL, DISTRACTOR, OTHER = 0, 1, 2
"""Relation of a caption (or detector candidate) to the description: the goal category with a
compatible colour, the goal category with a contradicting colour, any other category."""


def instance_colours(
    labels: jax.Array, instances: jax.Array, colour_table: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Per-pixel (class id, instance value, colour id), each i32[H, W], sanitised.

    Labels outside [1, C) become class 0 (air: never an object); instance values outside
    [1, 256) become 0 (no object); the colour is colour_table[class, instance], forced to 0
    ("none") for instance 0 and for table entries outside [0, len(COLOURS)).
    """
    lab = labels.astype(jnp.int32)
    known = (lab >= 1) & (lab < NUM_CLASSES)
    lab = jnp.where(known, lab, 0)
    inst = instances.astype(jnp.int32)
    inst = jnp.where(known & (inst >= 1) & (inst < NUM_INSTANCE_VALUES), inst, 0)
    colour = colour_table.astype(jnp.int32)[lab, inst]
    colour = jnp.where((inst > 0) & (colour >= 0) & (colour < NUM_COLOURS), colour, 0)
    return lab, inst, colour


def colour_compatible(colour: jax.Array, goal_colour: jax.Array) -> jax.Array:
    """bool[...]: an object of colour id `colour` fits a description naming `goal_colour`.

    True when the description names no colour (goal_colour <= 0) or the object has none
    (colour 0: nothing contradicts the description), or the two are equal. A goal_colour
    >= len(COLOURS) matches only uncoloured objects.
    """
    return (goal_colour <= 0) | (colour == 0) | (colour == goal_colour)


__all__ = [
    "DISTRACTOR",
    "GOAL",
    "NUM_CLASSES",
    "NUM_COLOURS",
    "NUM_INSTANCE_VALUES",
    "OTHER",
    "colour_compatible",
    "instance_colours",
]
