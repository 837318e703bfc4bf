"""Slow, independent NumPy reference of the simulated target grounding (`agent.grounding`).

Written pixel by pixel in float64 with Python lists, and it does not import `apex_jax`: the
back-projection comes from `reference.py` (itself built from geometric camera axes, not from the
fast rotation matrices). `camera` and `params` are read through their attributes only.
"""

from __future__ import annotations

import math

import numpy as np
import reference as ref


def detect(labels, depth, target_class: int, position, yaw: float, pitch: float, camera, params):
    """Per-pixel loop. Returns a dict with found, confidence, box, pixels, point (as the fast code
    documents) and `margin`: |confidence - box_threshold|, for skipping float32-ambiguous cases."""
    labels = np.asarray(labels)
    depth = np.asarray(depth, np.float64)
    position = np.asarray(position, np.float64)
    pose_ok = ref.pose_finite(position, yaw, pitch)
    rows, cols, depths, points = [], [], [], []
    for v in range(camera.height):
        for u in range(camera.width):
            d = float(depth[v, u])
            if not pose_ok or target_class == 0 or int(labels[v, u]) != target_class:
                continue
            if ref.classify_depth(d, camera.max_depth) != "hit":
                continue
            rows.append(v)
            cols.append(u)
            depths.append(d)
            points.append(ref.pixel_point(v, u, d, position, yaw, pitch, camera))

    n = len(rows)
    if n == 0:
        box = [0, 0, 0, 0]
        confidence = 0.0
        big = False
    else:
        box = [min(rows), min(cols), max(rows), max(cols)]
        side = math.ceil(params.min_box_fraction * camera.width - 1e-9)
        side = max(side, 1)
        big = (box[2] - box[0] + 1) >= side and (box[3] - box[1] + 1) >= side
        mean_depth = sum(depths) / n
        scale = params.area_scale * camera.width * camera.height
        size_term = 1.0 - math.exp(-n / scale)
        range_term = min(max(1.0 - mean_depth / params.max_range, 0.0), 1.0)
        confidence = size_term * range_term
    found = n > 0 and big and confidence >= params.box_threshold
    if found:
        point = np.mean(np.asarray(points), axis=0)
    else:
        point = np.array([c if math.isfinite(c) else 0.0 for c in position])
    return {
        "found": found,
        "confidence": confidence,
        "box": box,
        "pixels": n,
        "point": point,
        "margin": abs(confidence - params.box_threshold),
    }
