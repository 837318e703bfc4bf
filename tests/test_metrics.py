"""Evaluation metrics (`experiments.metrics`) on hand-computed episodes, against the episode loop of
`reference_metrics.py` on random consistent records, and on inconsistent or malformed records."""

from __future__ import annotations

import math

import numpy as np
import pytest
import reference_metrics as ref

from apex_jax.experiments.metrics import (
    EpisodeRecord,
    check_record,
    is_success,
    markdown_safety_table,
    markdown_table,
    navigation_error,
    spl,
    summarize,
    summarize_groups,
)

NAN3 = [math.nan] * 3
INF3 = [math.inf, 0.0, 0.0]


def _record(**fields) -> EpisodeRecord:
    """Four hand-made episodes (targets padded to M = 2 with NaN / inf rows):
    0: success, detected 5 m from the target, geodesic 30 m, flown 45 m, no collision.
    1: no detection, final position 8 m from the nearer of two instances, oracle, 60 m flown.
    2: false detection 13 m away (a failure), collided after 20 of 25 m.
    3: success exactly on the target, geodesic 40 = path, 4 decisions only.
    """
    base = dict(
        success=np.array([True, False, False, True]),
        detected=np.array([True, False, True, True]),
        final_point=np.array(
            [[3.0, 4.0, 0.0], [0.0, 0.0, 12.0], [5.0, 12.0, 0.0], [7.0, 7.0, 7.0]]
        ),
        targets=np.array(
            [
                [[0.0, 0.0, 0.0], NAN3],
                [[0.0, 0.0, 0.0], [0.0, 0.0, 20.0]],
                [INF3, [0.0, 0.0, 0.0]],
                [[7.0, 7.0, 7.0], NAN3],
            ]
        ),
        oracle=np.array([True, True, False, True]),
        path_length=np.array([45.0, 60.0, 25.0, 40.0]),
        geodesic=np.array([30.0, 50.0, 35.0, 40.0]),
        collided=np.array([False, False, True, False]),
        safe_distance=np.array([45.0, 60.0, 20.0, 40.0]),
        steps=np.array([10, 20, 6, 4]),
        latency_s=np.array([0.1, 0.2, 0.3, 0.5]),
    )
    base.update(fields)
    return EpisodeRecord(**base)


def test_success_boundary_at_10_m():
    targets = np.array([[[0.0, 0.0, 0.0], NAN3]] * 4)
    final = np.array([[9.99, 0.0, 0.0], [10.01, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 1.0]])
    detected = np.array([True, True, True, False])
    assert is_success(final, targets, detected).tolist() == [True, False, True, False]
    assert is_success(final, targets, detected, radius=20.0).tolist() == [True, True, True, False]


def test_navigation_error_nearest_instance_ignores_padding():
    r = _record()
    np.testing.assert_allclose(navigation_error(r.final_point, r.targets), [5.0, 8.0, 13.0, 0.0])


def test_spl_detour_and_guards():
    got = spl(
        np.array([True, True, False, True, True, True]),
        np.array([30.0, 40.0, 30.0, 0.0, 0.0, 50.0]),
        np.array([45.0, 40.0, 30.0, 0.0, 5.0, 20.0]),
    )
    # Detour 30 / 45; optimal path 1; failure 0; no distance at all 1; L_geo = 0 but moved 0;
    # a path shorter than the geodesic (impossible in the simulator) is capped at 1.
    np.testing.assert_allclose(got, [2.0 / 3.0, 1.0, 0.0, 1.0, 0.0, 1.0])


def test_summarize_hand_computed():
    s = summarize(_record())
    assert s["episodes"] == 4
    assert s["SR"] == pytest.approx(50.0)
    assert s["OSR"] == pytest.approx(75.0)
    assert s["OSR"] >= s["SR"]
    assert s["NE"] == pytest.approx((5.0 + 8.0 + 13.0 + 0.0) / 4)  # with and without detection
    assert s["SPL"] == pytest.approx(100.0 * (2.0 / 3.0 + 1.0) / 4)
    assert s["collision_rate"] == pytest.approx(25.0)
    assert s["path_length"] == pytest.approx(170.0 / 4)
    assert s["safe_distance"] == pytest.approx((45.0 + 60.0 + 20.0 + 40.0) / 4)
    assert s["latency_s"] == pytest.approx((1.0 + 4.0 + 1.8 + 2.0) / 40)  # per decision


def _random_record(rng, n):
    m = 3
    targets = rng.uniform(-50, 50, (n, m, 3))
    targets[rng.random((n, m)) < 0.3] = np.nan
    targets[:, 0] = rng.uniform(-50, 50, (n, 3))  # at least one real instance
    detected = rng.random(n) < 0.5
    near = rng.random(n) < 0.5
    final = np.where(
        near[:, None], targets[:, 0] + rng.uniform(-5, 5, (n, 3)), rng.uniform(-60, 60, (n, 3))
    )
    success = is_success(final, targets, detected)
    path = rng.uniform(0, 200, n)
    collided = rng.random(n) < 0.3
    return EpisodeRecord(
        success=success,
        detected=detected,
        final_point=final,
        targets=targets,
        oracle=success | (rng.random(n) < 0.3),
        path_length=path,
        geodesic=rng.uniform(0, 150, n),
        collided=collided,
        safe_distance=np.where(collided, path * rng.random(n), path),
        steps=rng.integers(1, 200, n),
        latency_s=rng.uniform(0.01, 2.0, n),
    )


def test_summarize_matches_episode_loop():
    rng = np.random.default_rng(0)
    record = _random_record(rng, 50)
    mask = rng.random(50) < 0.6
    episodes = [
        dict(zip(EpisodeRecord._fields, [f[i].tolist() for f in record], strict=True))
        for i in range(50)
    ]
    for selection in (None, mask):
        chosen = [e for e, keep in zip(episodes, mask, strict=True) if keep or selection is None]
        got, want = summarize(record, selection), ref.summarize(chosen)
        assert got.keys() == want.keys()
        for key in want:
            assert got[key] == pytest.approx(want[key], rel=1e-12), key


def test_groups_split_and_empty_group():
    r = _record()
    seen = np.array([True, True, False, False])
    groups = summarize_groups(r, seen)
    assert list(groups) == ["seen", "unseen", "overall"]
    assert groups["seen"]["SR"] == pytest.approx(50.0) and groups["seen"]["episodes"] == 2
    assert groups["seen"]["NE"] == pytest.approx(6.5)
    assert groups["unseen"]["SR"] == pytest.approx(50.0)
    assert groups["unseen"]["OSR"] == pytest.approx(50.0)
    assert groups["unseen"]["collision_rate"] == pytest.approx(50.0)
    assert groups["overall"] == summarize(r)
    empty = summarize_groups(r, np.ones(4, bool))["unseen"]
    assert empty["episodes"] == 0 and math.isnan(empty["SR"]) and math.isnan(empty["latency_s"])


def test_markdown_tables():
    r = _record()
    results = {
        "APEX (ours)": summarize_groups(r, np.array([True, True, False, False])),
        "Random": summarize_groups(_record(success=np.zeros(4, bool)), np.ones(4, bool)),
    }
    table = markdown_table(results)
    lines = table.strip().splitlines()
    assert len(lines) == 4
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header[:5] == ["Method", "Seen SR", "Seen NE", "Seen OSR", "Seen SPL"]
    assert header[-4:] == ["Overall SR", "Overall NE", "Overall OSR", "Overall SPL"]
    apex = [c.strip() for c in lines[2].strip("|").split("|")]
    assert apex[0] == "APEX (ours)"
    # seen: SR 50, NE 6.5, OSR 100, SPL 100 * (2/3) / 2; overall SPL 100 * (5/3) / 4.
    assert apex[1:5] == ["50.00", "6.50", "100.00", "33.33"]
    assert apex[9:13] == ["50.00", "6.50", "75.00", "41.67"]
    random_row = [c.strip() for c in lines[3].strip("|").split("|")]
    assert random_row[0] == "Random" and random_row[5:9] == ["n/a"] * 4  # no unseen episodes
    assert random_row[9] == "0.00"

    safety = markdown_safety_table(results).strip().splitlines()
    assert "Safe Dist. (m)" in safety[0] and "Step Latency (ms)" in safety[0]
    row = [c.strip() for c in safety[2].strip("|").split("|")]
    assert row == ["APEX (ours)", "25.00", "41.25", "220.00", "4"]  # ms
    with pytest.raises(ValueError, match="no group 'test'"):
        markdown_table(results, groups=("seen", "test"))


def test_success_without_oracle_or_detection_rejected():
    with pytest.raises(ValueError, match=r"success without oracle.*episodes 0, 3"):
        summarize(_record(oracle=np.array([False, True, True, False])))
    with pytest.raises(ValueError, match=r"success without detected.*episodes 3"):
        check_record(_record(detected=np.array([True, False, True, False])))
    with pytest.raises(ValueError, match=r"safe_distance > path_length.*episodes 1"):
        check_record(_record(safe_distance=np.array([45.0, 61.0, 20.0, 40.0])))


@pytest.mark.parametrize(
    "fields, match",
    [
        ({"detected": np.array([True, False, True])}, r"detected must have shape \(4,\)"),
        ({"final_point": np.zeros((3, 3))}, r"final_point must have shape \(4, 3\)"),
        ({"targets": np.zeros((4, 2, 2))}, r"targets must have shape \(4, N, 3\)"),
        ({"targets": np.full((4, 2, 3), np.nan)}, "no finite target row"),
        ({"final_point": np.full((4, 3), np.inf)}, "final_point must be finite"),
        ({"path_length": np.array([45.0, -1.0, 25.0, 40.0])}, "path_length must be finite"),
        ({"geodesic": np.array([30.0, np.nan, 35.0, 40.0])}, "geodesic must be finite"),
        ({"steps": np.array([1.0, 2.0, 3.0, 4.0])}, "steps must be an integer"),
        ({"collided": np.array([0, 0, 1, 0])}, "collided must be a bool"),
    ],
)
def test_malformed_records_raise(fields, match):
    with pytest.raises(ValueError, match=match):
        summarize(_record(**fields))


def test_bad_mask_and_record_type():
    with pytest.raises(ValueError, match=r"mask must have shape \(4,\)"):
        summarize(_record(), np.ones(5, bool))
    with pytest.raises(ValueError, match="seen_mask must be a bool"):
        summarize_groups(_record(), np.ones(4, int))
    with pytest.raises(ValueError, match="record must be an EpisodeRecord"):
        summarize({"success": np.ones(4, bool)})
    with pytest.raises(ValueError, match=r"geodesic must have shape \(2,\)"):
        spl(np.ones(2, bool), np.ones(3), np.ones(2))


def test_bootstrap_interval_over_seeds_and_tasks():
    from apex_jax.experiments.metrics import interval

    rng = np.random.default_rng(3)
    constant = np.full((3, 50), 40.0)
    assert interval(constant) == (40.0, 40.0, 40.0)
    # Bernoulli(0.3) over 400 tasks, one seed: the normal approximation's 95 % half-width
    success = 100.0 * (rng.random((1, 400)) < 0.3)
    mean, low, high = interval(success)
    assert low < mean < high and mean == pytest.approx(success.mean())
    half = 1.96 * 100 * math.sqrt(0.3 * 0.7 / 400)
    assert (high - low) / 2 == pytest.approx(half, rel=0.2)
    # seeds that disagree widen the interval beyond the task-only one
    shifted = np.concatenate([success, success * 0, success], axis=0)
    wide = interval(shifted)
    assert wide[2] - wide[1] > high - low
    assert interval(shifted, seed=1) != wide and interval(shifted) == wide  # seeded
    with pytest.raises(ValueError, match="seeds, tasks"):
        interval(np.zeros(4))


def test_bootstrap_interval_matches_a_replicate_by_replicate_reference():
    """`interval` against the two-level bootstrap written out: each replicate draws S seeds,
    then N tasks, with replacement, and averages that block."""
    from apex_jax.experiments.metrics import interval

    values = np.random.default_rng(5).normal(50.0, 20.0, (3, 17))
    reps = 500
    rng = np.random.default_rng(0)
    rows = rng.integers(0, 3, (reps, 3))
    cols = rng.integers(0, 17, (reps, 17))
    means = np.empty(reps)
    for r in range(reps):
        total = 0.0
        for i in rows[r]:
            for j in cols[r]:
                total += values[i, j]
        means[r] = total / (3 * 17)
    want = (values.mean(), *np.quantile(means, [0.025, 0.975]))
    np.testing.assert_allclose(interval(values, reps=reps), want, rtol=1e-12)


def test_summarize_seeds_means_and_groups():
    from apex_jax.experiments.metrics import episode_values, summarize_seeds

    rng = np.random.default_rng(4)
    records = [_random_record(rng, 12) for _ in range(3)]
    seen = np.arange(12) < 8
    out = summarize_seeds(records, seen)
    assert set(out) == {"seen", "unseen", "overall"}
    assert out["overall"]["episodes"] == 36 and out["overall"]["seeds"] == 3
    for name in ("SR", "NE", "OSR", "SPL", "collision_rate"):
        mean, low, high = out["overall"][name]
        want = np.mean([summarize(r)[name] for r in records])
        assert mean == pytest.approx(want) and low <= mean <= high
        seen_mean = np.mean([summarize(r, seen)[name] for r in records])
        assert out["seen"][name][0] == pytest.approx(seen_mean)
    assert episode_values(records[0])["SR"].shape == (12,)
    table = markdown_table({"m": out})
    assert " [" in table and "| m |" in table
    with pytest.raises(ValueError, match="same tasks"):
        summarize_seeds([records[0], _random_record(rng, 5)], seen)
