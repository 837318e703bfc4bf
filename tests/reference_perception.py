"""Slow, independent NumPy reference of the noise-free simulated CAP + SEG
(`sim.perception.captions`).

Pixel-by-pixel Python loops; it does not import `apex_jax`. The relevance matrix, the
distractor score and the table sizes are data the caller passes in.
"""

from __future__ import annotations

import numpy as np


def perceive(
    labels,
    instances,
    colour_table,
    goal_class: int,
    goal_colour: int,
    num_masks: int,
    matrix,
    distractor_score: float,
    num_colours: int,
):
    """(masks bool[K, H, W], scores f64[K], captions list of (class, colour)) of the noise-free
    model: one caption per (class, colour) group of known, non-air pixels; the score is the
    matrix entry (1.0 for the goal category whose colour fits the description, distractor_score
    for a contradicting colour); ordered by round(100 score), then pixel count, then group id
    (class * num_colours + colour); padding: empty mask, score 0.1."""
    labels = np.asarray(labels)
    instances = np.asarray(instances)
    h, w = labels.shape
    num_classes = len(matrix)
    counts: dict[tuple[int, int], int] = {}
    pixel_group = {}
    for v in range(h):
        for u in range(w):
            cls = int(labels[v, u])
            if not 1 <= cls < num_classes:
                continue
            inst = int(instances[v, u])
            colour = int(colour_table[cls][inst]) if 1 <= inst < 256 else 0
            if not 0 <= colour < num_colours:
                colour = 0
            counts[(cls, colour)] = counts.get((cls, colour), 0) + 1
            pixel_group[(v, u)] = (cls, colour)

    def score(group):
        cls, colour = group
        if cls == goal_class:
            fits = goal_colour <= 0 or colour == 0 or colour == goal_colour
            return 1.0 if fits else distractor_score
        row = goal_class if 0 <= goal_class < num_classes else 0
        return float(matrix[row][cls])

    def order(group):
        return (-round(score(group) * 100.0), -counts[group], group[0] * num_colours + group[1])

    captions = sorted(counts, key=order)[:num_masks]
    masks = np.zeros((num_masks, h, w), bool)
    scores = np.full(num_masks, 0.1)
    for k, group in enumerate(captions):
        scores[k] = score(group)
        for (v, u), g in pixel_group.items():
            if g == group:
                masks[k, v, u] = True
    return masks, scores, captions
