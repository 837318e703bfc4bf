"""The paper's evaluation metrics (Table 1: SR, NE, OSR, SPL; Table 3: step latency, safe
distance) over per-episode records. Host-side NumPy: evaluation collects one row per episode.

Definitions (APEX evaluation, `reference/apex-code-facts.md`, "Metrics"), all in the scene frame
(metres):
- **SR** (success rate, %): the target was detected and the detected 3D point lies within
  `SUCCESS_RADIUS` (10 m, inclusive) of some instance of the target class (`is_success`).
- **NE** (navigation error, m): distance from the detected point, or from the final position when
  nothing was detected, to the nearest target instance; averaged over all episodes.
- **OSR** (oracle success rate, %): the UAV came within 10 m of a target instance at some step.
  After a detection the UAV flies to the detected point, so a success ends there: success
  implies oracle success, and OSR >= SR. A record violating this is rejected.
- **SPL** (%, Anderson et al. 2018): mean of S * L_geo / max(L_geo, L_path), L_geo the geodesic
  start-to-goal distance (`sim.tasks.geodesic_distance`), L_path the metres flown including the
  flight to the detected point. An episode with L_geo = L_path = 0 scores S.
- **Collision rate** (%): episodes that ended in a collision.
- **Safe distance** (m, paper Table 3, "a measure of collision-free exploration capability"):
  metres flown before the episode's first collision (the whole path when there is none),
  averaged over episodes. So 0 <= safe_distance <= path_length per episode.
- **Step latency** (s): wall-clock time per action decision (APEX: obstacle update + crop +
  policy forward; image capture and flight excluded), averaged over all decisions of the
  selected episodes (each episode's mean weighted by its number of decisions).

Groups: APEX's 120 evaluation tasks are "seen" (scenes used in training) and "unseen" (held-out
scenes); `summarize_groups` reports both and the overall numbers, `markdown_table` renders
Table 1's layout and `markdown_safety_table` the collision / safe-distance / latency table.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from apex_jax.core.checks import bad_indices, check_array, check_finite
from apex_jax.sim.geodesic import SUCCESS_RADIUS

__all__ = [
    "GROUPS",
    "TABLE1_METRICS",
    "check_record",
    "episode_values",
    "EpisodeRecord",
    "format_cell",
    "interval",
    "is_success",
    "markdown_grid",
    "markdown_safety_table",
    "markdown_table",
    "navigation_error",
    "spl",
    "summarize",
    "summarize_groups",
    "summarize_seeds",
]

GROUPS: tuple[str, ...] = ("seen", "unseen", "overall")
TABLE1_METRICS: tuple[str, ...] = ("SR", "NE", "OSR", "SPL")


class EpisodeRecord(NamedTuple):
    """Per-episode results of N evaluation episodes (NumPy arrays, leading axis N).

    success: bool[N], detected and the detected point within SUCCESS_RADIUS of a target
        (`is_success`). detected: bool[N], the grounding module accepted a detection.
    final_point: f[N, 3], the detected point if detected, else the UAV's final position (m).
    targets: f[N, M, 3], the target class's instance positions (m); rows with any non-finite
        coordinate are padding (an episode needs at least one real row).
    oracle: bool[N], the UAV came within SUCCESS_RADIUS of a target at some step.
    path_length: f[N], metres flown, including the flight to the detected point.
    geodesic: f[N], metres, shortest free-space path from the start to the goal region.
    collided: bool[N], the episode ended in a collision.
    safe_distance: f[N], metres flown before the first collision (path_length when none).
    steps: int[N], action decisions taken. latency_s: f[N], their mean wall-clock time (s).
    """

    success: np.ndarray
    detected: np.ndarray
    final_point: np.ndarray
    targets: np.ndarray
    oracle: np.ndarray
    path_length: np.ndarray
    geodesic: np.ndarray
    collided: np.ndarray
    safe_distance: np.ndarray
    steps: np.ndarray
    latency_s: np.ndarray


def _points(name: str, x, n: int | None = None) -> np.ndarray:
    x = np.asarray(x)
    check_array(name, x, (n, 3), "n")
    check_finite(name, x, what="episodes")
    return x.astype(np.float64)


def _targets(targets, n: int) -> np.ndarray:
    targets = np.asarray(targets)
    check_array("targets", targets, (n, None, 3), "n")
    targets = targets.astype(np.float64)
    missing = ~np.any(np.all(np.isfinite(targets), axis=2), axis=1)
    if missing.any():
        raise ValueError(f"targets: episodes {bad_indices(missing)} have no finite target row")
    return targets


def _vector(name: str, x, n: int | None, kind: str) -> np.ndarray:
    """A [N] array: kind 'b' bool, 'f' finite non-negative float, 'i' non-negative integer."""
    x = np.asarray(x)
    check_array(name, x, (n,), {"b": "b", "i": "i", "f": "n"}[kind])
    if kind == "b":
        return x
    check_finite(name, x, low=0.0, what="episodes")
    return x.astype(np.int64 if kind == "i" else np.float64)


def navigation_error(final_point, targets) -> np.ndarray:
    """NE per episode, f64[N] metres: distance from final_point f[N, 3] to the nearest target
    instance of targets f[N, M, 3] (non-finite rows are padding and ignored)."""
    final_point = _points("final_point", final_point)
    targets = _targets(targets, final_point.shape[0])
    real = np.all(np.isfinite(targets), axis=2)
    distance = np.linalg.norm(
        np.where(real[..., None], targets, 0.0) - final_point[:, None], axis=2
    )
    return np.min(np.where(real, distance, np.inf), axis=1)


def is_success(final_point, targets, detected, radius: float = SUCCESS_RADIUS) -> np.ndarray:
    """Success per episode, bool[N]: detected (bool[N]) and navigation_error(final_point f[N, 3],
    targets f[N, M, 3]) <= radius (metres; inclusive, as the environment's success check)."""
    error = navigation_error(final_point, targets)
    detected = _vector("detected", detected, error.shape[0], "b")
    return detected & (error <= radius)


def spl(success, geodesic, path_length) -> np.ndarray:
    """Success weighted by path length per episode, f64[N] in [0, 1] (Anderson et al. 2018):
    S * L_geo / max(L_geo, L_path), with S = success bool[N], geodesic and path_length f[N]
    metres (finite, >= 0). Where L_geo = L_path = 0 the ratio is taken as 1."""
    success = _vector("success", success, None, "b")
    n = success.shape[0]
    geodesic = _vector("geodesic", geodesic, n, "f")
    path_length = _vector("path_length", path_length, n, "f")
    longest = np.maximum(geodesic, path_length)
    ratio = np.where(longest > 0, geodesic / np.where(longest > 0, longest, 1.0), 1.0)
    return np.where(success, ratio, 0.0)


def check_record(record: EpisodeRecord) -> EpisodeRecord:
    """Validate a record and return it as float64 / int64 / bool NumPy arrays.

    Raises ValueError (naming the field and the offending episode indices) on mismatched
    lengths, wrong dtypes, non-finite or negative values, success without detection, success
    without oracle success, and safe_distance > path_length.
    """
    if not isinstance(record, EpisodeRecord):
        raise ValueError(f"record must be an EpisodeRecord, got {type(record).__name__}")
    success = _vector("success", record.success, None, "b")
    n = success.shape[0]
    out = EpisodeRecord(
        success=success,
        detected=_vector("detected", record.detected, n, "b"),
        final_point=_points("final_point", record.final_point, n),
        targets=_targets(record.targets, n),
        oracle=_vector("oracle", record.oracle, n, "b"),
        path_length=_vector("path_length", record.path_length, n, "f"),
        geodesic=_vector("geodesic", record.geodesic, n, "f"),
        collided=_vector("collided", record.collided, n, "b"),
        safe_distance=_vector("safe_distance", record.safe_distance, n, "f"),
        steps=_vector("steps", record.steps, n, "i"),
        latency_s=_vector("latency_s", record.latency_s, n, "f"),
    )
    for name, bad in (
        ("success without detected", out.success & ~out.detected),
        ("success without oracle (OSR must be >= SR)", out.success & ~out.oracle),
        # Relative slack: the two distances are summed along the path in different orders.
        ("safe_distance > path_length", out.safe_distance > out.path_length * (1 + 1e-9) + 1e-9),
    ):
        if bad.any():
            raise ValueError(f"inconsistent record, {name}: episodes {bad_indices(bad)}")
    return out


def summarize(record: EpisodeRecord, mask=None) -> dict[str, float]:
    """Aggregate metrics of the episodes selected by mask (bool[N]; None = all).

    Returns {"SR", "OSR", "SPL", "collision_rate"} in percent, {"NE", "path_length",
    "safe_distance"} in metres (means over episodes), "latency_s" (mean over all decisions, s)
    and "episodes" (count). An empty selection gives NaN metrics and episodes 0.
    """
    record = check_record(record)
    n = record.success.shape[0]
    mask = np.ones(n, bool) if mask is None else _vector("mask", mask, n, "b")
    r = EpisodeRecord(*(field[mask] for field in record))
    count = int(mask.sum())
    if count == 0:
        empty = dict.fromkeys(
            TABLE1_METRICS + ("collision_rate", "path_length", "safe_distance", "latency_s"),
            math.nan,
        )
        return {**empty, "episodes": 0}
    decisions = int(r.steps.sum())
    return {
        "SR": 100.0 * float(r.success.mean()),
        "NE": float(navigation_error(r.final_point, r.targets).mean()),
        "OSR": 100.0 * float(r.oracle.mean()),
        "SPL": 100.0 * float(spl(r.success, r.geodesic, r.path_length).mean()),
        "collision_rate": 100.0 * float(r.collided.mean()),
        "path_length": float(r.path_length.mean()),
        "safe_distance": float(r.safe_distance.mean()),
        "latency_s": float((r.latency_s * r.steps).sum() / decisions) if decisions else math.nan,
        "episodes": count,
    }


def summarize_groups(record: EpisodeRecord, seen_mask) -> dict[str, dict[str, float]]:
    """`summarize` for the seen episodes (seen_mask bool[N]), the unseen ones and all of them:
    {"seen": ..., "unseen": ..., "overall": ...} (Table 1's column groups)."""
    record = check_record(record)
    seen = _vector("seen_mask", seen_mask, record.success.shape[0], "b")
    return {
        "seen": summarize(record, seen),
        "unseen": summarize(record, ~seen),
        "overall": summarize(record),
    }


def episode_values(record: EpisodeRecord) -> dict[str, np.ndarray]:
    """Per-episode values f64[N] whose means are `summarize`'s: SR, OSR, SPL and
    collision_rate in percent (100 or 0 per episode, SPL 100 x its ratio), NE, path_length and
    safe_distance in metres."""
    r = check_record(record)
    return {
        "SR": 100.0 * r.success,
        "NE": navigation_error(r.final_point, r.targets),
        "OSR": 100.0 * r.oracle,
        "SPL": 100.0 * spl(r.success, r.geodesic, r.path_length),
        "collision_rate": 100.0 * r.collided,
        "path_length": r.path_length,
        "safe_distance": r.safe_distance,
    }


def interval(
    values, level: float = 0.95, reps: int = 4000, seed: int = 0
) -> tuple[float, float, float]:
    """(mean, low, high) of values f[S, N] (S seeds x N tasks, e.g. per-episode SR) with a
    two-level bootstrap interval: each replicate resamples the seeds with replacement and,
    independently, the tasks, and takes the mean of the resampled [S, N] block; low and high are
    the replicates' (1 - level) / 2 and (1 + level) / 2 quantiles. S = 1 gives the usual
    bootstrap over tasks. Deterministic in `seed`."""
    values = np.asarray(values, np.float64)
    if values.ndim != 2 or values.size == 0:
        raise ValueError(f"values must be a non-empty [seeds, tasks] array, got {values.shape}")
    seeds, tasks = values.shape
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, seeds, (reps, seeds))
    cols = rng.integers(0, tasks, (reps, tasks))
    # mean of values[rows][:, cols] without the reps x S x N block: how often each replicate
    # drew each task, times the values, is every seed's mean over the resampled tasks
    drawn = np.arange(reps)[:, None] * tasks + cols
    counts = np.bincount(drawn.ravel(), minlength=reps * tasks).reshape(reps, tasks)
    per_seed = counts @ values.T / tasks  # [reps, S]
    means = np.take_along_axis(per_seed, rows, axis=1).mean(axis=1)
    low, high = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(values.mean()), float(low), float(high)


def summarize_seeds(
    records: list[EpisodeRecord], seen_mask, level: float = 0.95
) -> dict[str, dict[str, object]]:
    """Table 1's groups over several runs of the same tasks (one `EpisodeRecord` per seed, the
    same N tasks in the same order): {group: {metric: (mean, low, high)}} with `interval`'s
    bootstrap over seeds and tasks, plus "latency_s" (the seeds' mean), "episodes" (tasks x
    seeds) and "seeds"."""
    if not records:
        raise ValueError("summarize_seeds needs at least one record")
    values = [episode_values(r) for r in records]
    n = values[0]["SR"].shape[0]
    if any(v["SR"].shape[0] != n for v in values):
        raise ValueError("every record must hold the same tasks")
    seen = _vector("seen_mask", seen_mask, n, "b")
    out = {}
    for group, mask in (("seen", seen), ("unseen", ~seen), ("overall", np.ones(n, bool))):
        stats: dict[str, object] = {
            "episodes": int(mask.sum()) * len(records),
            "seeds": len(records),
        }
        for name in values[0]:
            block = np.stack([v[name][mask] for v in values])
            stats[name] = interval(block, level) if mask.any() else (math.nan,) * 3
        stats["latency_s"] = float(np.mean([summarize(r, mask)["latency_s"] for r in records]))
        out[group] = stats
    return out


def format_cell(value) -> str:
    """A number with two decimals, or (mean, low, high) as "mean [low, high]"."""
    if isinstance(value, tuple | list):
        mean, low, high = value
        return "n/a" if not math.isfinite(mean) else f"{mean:.2f} [{low:.2f}, {high:.2f}]"
    return "n/a" if not math.isfinite(value) else f"{value:.2f}"


def markdown_grid(header: list[str], rows: list[list[str]]) -> str:
    """A markdown table of string cells: a header row, a rule, the rows."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _group(results: dict, method: str, group: str) -> dict:
    if group not in results[method]:
        have = list(results[method])
        raise ValueError(f"results[{method!r}] has no group {group!r} (has {have})")
    return results[method][group]


def markdown_table(results: dict[str, dict[str, dict]], groups: tuple[str, ...] = GROUPS) -> str:
    """Table 1 of the paper as Markdown: one row per method, SR / NE / OSR / SPL columns for each
    group (default seen, unseen, overall); SR, OSR, SPL in %, NE in m, two decimals.

    results: {method name: {group: `summarize` dict}} (e.g. `summarize_groups` per method, or
    `summarize_seeds`, whose (mean, low, high) cells print as "mean [low, high]").
    """
    header = ["Method"] + [f"{g.capitalize()} {m}" for g in groups for m in TABLE1_METRICS]
    rows = [
        [method]
        + [format_cell(_group(results, method, g)[m]) for g in groups for m in TABLE1_METRICS]
        for method in results
    ]
    return markdown_grid(header, rows)


def markdown_safety_table(results: dict[str, dict[str, dict]], group: str = "overall") -> str:
    """Efficiency and safety as Markdown (paper Table 3 plus the collision rate): per method,
    collision rate (%), safe distance (m) and step latency (ms: a policy's forward pass is well
    under the paper's 0.97 s, and seconds would print 0.00) of one group, and its episodes."""
    header = ["Method", "Collision (%)", "Safe Dist. (m)", "Step Latency (ms)", "Episodes"]
    rows = []
    for method in results:
        s = _group(results, method, group)
        rows.append(
            [
                method,
                format_cell(s["collision_rate"]),
                format_cell(s["safe_distance"]),
                format_cell(s["latency_s"] * 1e3) if math.isfinite(s["latency_s"]) else "n/a",
                str(s["episodes"]),
            ]
        )
    return markdown_grid(header, rows)
