"""Slow, independent NumPy reference of the noise-free simulated detector
(`sim.perception.detector`).

Written pixel by pixel in float64 with Python dicts and lists, and it does not import
`apex_jax`: the back-projection comes from `reference.py` (built from geometric camera axes, not
from the fast rotation matrices). The look-alike table and the silhouette areas are data the
caller passes in; `camera` and `params` are read through their attributes only.
"""

from __future__ import annotations

import math

import numpy as np
import reference as ref

GOAL, DISTRACTOR, LOOKALIKE = 0, 1, 2


def _colour(colour_table, cls: int, inst: int, num_colours: int) -> int:
    c = int(colour_table[cls][inst])
    return c if 0 <= c < num_colours else 0


def candidates(
    labels,
    instances,
    depth,
    colour_table,
    goal_class: int,
    goal_colour: int,
    position,
    yaw: float,
    pitch: float,
    camera,
    params,
    lookalikes: dict,
    silhouettes,
    num_colours: int,
) -> list[dict]:
    """The candidate objects, largest first (ties: the goal category, then the look-alikes in
    table order, then the smaller instance value), at most
    params.max_candidates, each a dict: class_id, instance, colour, relation, pixels, box,
    mean_depth, point, confidence, text_score, big_enough, accepted, and `margin` (distance of
    the confidence from the box threshold, for skipping float32-ambiguous cases)."""
    labels = np.asarray(labels)
    instances = np.asarray(instances)
    depth = np.asarray(depth, np.float64)
    position = np.asarray(position, np.float64)
    num_classes = len(colour_table)
    wanted = set()
    if 1 <= goal_class < num_classes:
        wanted = {goal_class, *lookalikes.get(goal_class, ())}
    pose_ok = ref.pose_finite(position, yaw, pitch)
    objects: dict[tuple[int, int], dict] = {}
    for v in range(camera.height):
        for u in range(camera.width):
            cls, inst = int(labels[v, u]), int(instances[v, u])
            if not pose_ok or cls not in wanted or not 1 <= inst < 256:
                continue
            d = float(depth[v, u])
            if ref.classify_depth(d, camera.max_depth) != "hit":
                continue
            o = objects.setdefault(
                (cls, inst), {"rows": [], "cols": [], "depths": [], "points": []}
            )
            o["rows"].append(v)
            o["cols"].append(u)
            o["depths"].append(d)
            o["points"].append(ref.pixel_point(v, u, d, position, yaw, pitch, camera))

    rank = {goal_class: 0} | {c: j + 1 for j, c in enumerate(lookalikes.get(goal_class, ()))}
    order = sorted(objects, key=lambda k: (-len(objects[k]["rows"]), rank[k[0]], k[1]))
    order = order[: params.max_candidates]
    side = max(1, math.ceil(params.min_box_fraction * camera.width - 1e-9))
    focal = camera.width / (2.0 * math.tan(math.radians(camera.fov_deg) / 2.0))
    image = camera.width * camera.height
    out = []
    for cls, inst in order:
        o = objects[(cls, inst)]
        n = len(o["rows"])
        box = [min(o["rows"]), min(o["cols"]), max(o["rows"]), max(o["cols"])]
        big = box[2] - box[0] + 1 >= side and box[3] - box[1] + 1 >= side
        mean_depth = sum(o["depths"]) / n
        size = 1.0 - math.exp(-(n / image) / params.area_scale)
        area = float(silhouettes[cls])
        if area > 0:
            expected = area * (focal / max(mean_depth, 1e-3)) ** 2
            occlusion = min(1.0, (n / expected) / params.occlusion_full)
        else:
            occlusion = 1.0
        ranged = min(max(1.0 - mean_depth / params.max_range, 0.0), 1.0)
        confidence = size * occlusion * ranged
        colour = _colour(colour_table, cls, inst, num_colours)
        if cls != goal_class:
            relation, text = LOOKALIKE, params.text_lookalike
        elif goal_colour <= 0 or colour == 0 or colour == goal_colour:
            relation, text = GOAL, params.text_goal
        else:
            relation, text = DISTRACTOR, params.text_distractor
        accepted = big and confidence >= params.box_threshold and text >= params.text_threshold
        out.append(
            {
                "class_id": cls,
                "instance": inst,
                "colour": colour,
                "relation": relation,
                "pixels": n,
                "box": box,
                "mean_depth": mean_depth,
                "point": np.mean(np.asarray(o["points"]), axis=0),
                "confidence": confidence,
                "text_score": text,
                "big_enough": big,
                "accepted": accepted,
                "margin": abs(confidence - params.box_threshold),
            }
        )
    return out


def detect(
    labels,
    instances,
    depth,
    colour_table,
    goal_class: int,
    goal_colour: int,
    position,
    yaw: float,
    pitch: float,
    camera,
    params,
    lookalikes: dict,
    silhouettes,
    num_colours: int,
) -> dict:
    """The accepted candidate of highest confidence (first in candidate order among equals):
    a dict with found, confidence, text_score, box, pixels, point, class_id, instance (zeros and
    the camera position, non-finite coordinates as 0, when none) and `candidates`."""
    cands = candidates(
        labels,
        instances,
        depth,
        colour_table,
        goal_class,
        goal_colour,
        position,
        yaw,
        pitch,
        camera,
        params,
        lookalikes,
        silhouettes,
        num_colours,
    )
    best = None
    for c in cands:
        if c["accepted"] and (best is None or c["confidence"] > best["confidence"]):
            best = c
    if best is None:
        point = np.array([x if math.isfinite(x) else 0.0 for x in np.asarray(position, float)])
        return {
            "found": False,
            "confidence": 0.0,
            "text_score": 0.0,
            "box": [0, 0, 0, 0],
            "pixels": 0,
            "point": point,
            "class_id": 0,
            "instance": 0,
            "candidates": cands,
        }
    return {
        "found": True,
        **{
            k: best[k]
            for k in ("confidence", "text_score", "box", "pixels", "point", "class_id", "instance")
        },
        "candidates": cands,
    }
