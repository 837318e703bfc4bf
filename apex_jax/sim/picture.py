"""Pictures of the simulator for people, rasterised in NumPy alone (no matplotlib on this path,
so they are fast and need no display).

`class_colors` and `top_down` colour a scene from above by class (`experiments.viz` draws its
figures with them).
"""

from __future__ import annotations

import numpy as np

from apex_jax.sim import scenes

__all__ = ["class_colors", "top_down"]

_PALETTE = {
    "air": (1, 1, 1),
    "grass": (0.55, 0.78, 0.45),
    "road": (0.35, 0.35, 0.38),
    "sidewalk": (0.7, 0.7, 0.7),
    "sand": (0.93, 0.85, 0.6),
    "water": (0.35, 0.6, 0.9),
    "plaza": (0.8, 0.75, 0.7),
    "dirt": (0.6, 0.48, 0.33),
    "driveway": (0.5, 0.5, 0.5),
    "building": (0.55, 0.45, 0.5),
    "house": (0.8, 0.5, 0.4),
    "roof": (0.65, 0.3, 0.25),
    "fence": (0.45, 0.35, 0.25),
    "pier": (0.5, 0.4, 0.3),
    "tree": (0.15, 0.45, 0.15),
}

# Matplotlib's "tab20" table (8-bit), written out so that the colours need no matplotlib.
_OBJECT_COLORS = (
    (31, 119, 180), (174, 199, 232), (255, 127, 14), (255, 187, 120), (44, 160, 44),
    (152, 223, 138), (214, 39, 40), (255, 152, 150), (148, 103, 189), (197, 176, 213),
    (140, 86, 75), (196, 156, 148), (227, 119, 194), (247, 182, 210), (127, 127, 127),
    (199, 199, 199), (188, 189, 34), (219, 219, 141), (23, 190, 207), (158, 218, 229),
)  # fmt: skip


def class_colors() -> np.ndarray:
    """f32[len(CLASSES), 3] RGB in [0, 1] per class id; objects get distinct saturated colours."""
    colors = np.zeros((len(scenes.CLASSES), 3), np.float32)
    objects = 0
    for i, name in enumerate(scenes.CLASSES):
        if name in _PALETTE:
            colors[i] = _PALETTE[name]
        else:
            colors[i] = np.asarray(_OBJECT_COLORS[objects % len(_OBJECT_COLORS)]) / 255
            objects += 1
    return colors


def top_down(labels: np.ndarray) -> np.ndarray:
    """RGB image f32[Y, X, 3] in [0, 1] of the highest solid voxel of each column of labels
    u8[X, Y, Z] (row 0 = north edge), shaded by its height so that buildings and trees stand
    out."""
    labels = np.asarray(labels)
    solid = labels > 0
    height = np.where(solid.any(axis=2), labels.shape[2] - 1 - np.argmax(solid[:, :, ::-1], 2), 0)
    top = np.take_along_axis(labels, height[..., None], axis=2)[..., 0]
    shade = 0.6 + 0.4 * height / max(labels.shape[2] - 1, 1)
    rgb = class_colors()[top] * shade[..., None]
    return np.transpose(rgb, (1, 0, 2))[::-1]
