"""Slow, independent reference of the evaluation metrics (`experiments.metrics`): one Python loop
over episodes, plain floats and `math`, no `apex_jax` import. Input: lists of per-episode dicts
with the `EpisodeRecord` field names."""

from __future__ import annotations

import math


def nearest_target_distance(point, targets) -> float:
    best = math.inf
    for t in targets:
        if all(math.isfinite(c) for c in t):
            best = min(best, math.dist(point, t))
    return best


def summarize(episodes: list[dict], radius: float = 10.0) -> dict:
    """Table 1 / Table 3 metrics by definition (metrics module docstring), episode by episode."""
    n = len(episodes)
    sr = osr = spl = ne = coll = path = safe = 0.0
    latency_total, decisions = 0.0, 0
    for e in episodes:
        error = nearest_target_distance(e["final_point"], e["targets"])
        ne += error
        success = 1.0 if e["success"] else 0.0
        sr += success
        osr += 1.0 if e["oracle"] else 0.0
        longest = max(e["geodesic"], e["path_length"])
        spl += success * (e["geodesic"] / longest if longest > 0 else 1.0)
        coll += 1.0 if e["collided"] else 0.0
        path += e["path_length"]
        safe += e["safe_distance"]
        latency_total += e["latency_s"] * e["steps"]
        decisions += e["steps"]
    return {
        "SR": 100.0 * sr / n,
        "NE": ne / n,
        "OSR": 100.0 * osr / n,
        "SPL": 100.0 * spl / n,
        "collision_rate": 100.0 * coll / n,
        "path_length": path / n,
        "safe_distance": safe / n,
        "latency_s": latency_total / decisions,
        "episodes": n,
    }
