"""The entry points: `build_scene` lays out a style on a fresh `Builder` and paints the instance
colours (`paint_colours`), `generate_scene` returns its labels only, and `colour_table` is the
(class, instance) -> colour lookup perception uses."""

from __future__ import annotations

import numpy as np

from apex_jax.sim.scenes.builder import Builder
from apex_jax.sim.scenes.classes import CLASSES, COLOUR_PALETTES, COLOURS, class_id
from apex_jax.sim.scenes.spec import MAX_INSTANCES, Scene, SceneSpec
from apex_jax.sim.scenes.styles import MIN_EXTENT, STYLE_FNS, STYLES

__all__ = ["build_scene", "colour_table", "generate_scene", "paint_colours"]


def build_scene(seed: int, style: str, spec: SceneSpec = SceneSpec()) -> Scene:
    """Generate the scene of (seed, style, spec): labels uint8[X, Y, Z] and object centres.

    Deterministic: the same arguments give identical labels and objects. Different styles use
    different random streams even with the same seed.
    """
    if style not in STYLE_FNS:
        raise ValueError(f"unknown style {style!r}; styles: {', '.join(STYLES)}")
    if not isinstance(spec, SceneSpec):
        raise TypeError(f"spec must be a SceneSpec, got {type(spec).__name__}")
    if min(spec.extent[:2]) < MIN_EXTENT:
        raise ValueError(f"scenes need at least {MIN_EXTENT} m horizontally, got {spec.extent}")
    seed = int(seed)
    rng = np.random.default_rng([seed & 0xFFFFFFFF, seed >> 32 & 0xFFFFFFFF, STYLES.index(style)])
    b = Builder(spec, rng)
    STYLE_FNS[style](b)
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
