"""Simulated perception (`apex_jax.sim.relevance`): the relevance table and `perceive`."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apex_jax.sim import relevance as rel
from apex_jax.sim.scenes import CLASSES, TARGETS, class_id

C = len(CLASSES)

# Jitted entry points (one compile per shape; eager JAX compiles every primitive separately).
perceive = jax.jit(rel.perceive, static_argnums=2, static_argnames="rank")
select_classes = jax.jit(rel.select_classes, static_argnums=2, static_argnames="rank")


def test_table_is_well_formed():
    assert set(rel.RELEVANCE) == set(TARGETS)
    for target, row in rel.RELEVANCE.items():
        for context, value in row.items():
            assert context in CLASSES and context != "air" and context != target
            assert 0.1 <= value <= 1.0, (target, context)


def test_matrix():
    m = rel.relevance_matrix()
    assert m.shape == (C, C) and m.dtype == np.float32
    np.testing.assert_array_equal(np.diag(m), 1.0)
    assert np.all((m >= 0.1) & (m <= 1.0))
    t = class_id("tent")
    assert m[t, class_id("tree")] == pytest.approx(0.6)
    assert m[t, class_id("grass")] == pytest.approx(0.4)
    assert m[t, class_id("campfire")] == pytest.approx(0.7)
    assert m[t, class_id("picnic table")] == pytest.approx(0.5)
    assert m[class_id("boat"), class_id("water")] == pytest.approx(0.8)
    assert m[class_id("umbrella"), class_id("sand")] == pytest.approx(0.8)
    assert m[class_id("umbrella"), class_id("beach chair")] == pytest.approx(0.7)
    assert m[class_id("umbrella"), class_id("water")] == pytest.approx(0.4)
    assert m[class_id("car"), class_id("road")] == pytest.approx(0.7)
    assert m[t, class_id("road")] == pytest.approx(0.1)  # unrelated
    # every entry is the table's (or 1.0 on the diagonal, 0.1 elsewhere)
    for i, target in enumerate(CLASSES):
        for j, context in enumerate(CLASSES):
            assert m[i, j] == pytest.approx(rel.relevance(target, context))
            assert m[i, j] == pytest.approx(rel.relevance(i, j))
    # a copy: writing to it does not change the module's table
    m[0, 0] = 5.0
    assert rel.relevance_matrix()[0, 0] == 1.0


def image(rows) -> np.ndarray:
    return np.asarray([[class_id(n) if n else 0 for n in r] for r in rows], np.int32)


IMG = image([
    ["tree", "tree", "grass", "grass", None],
    ["tree", "tent", "grass", "grass", None],
    ["road", "road", "road", "grass", "grass"],
    ["road", "road", "road", "car", "grass"],
])


def test_perceive_masks_and_scores():
    target = class_id("tent")
    masks, scores = perceive(IMG, target, 6)
    masks, scores = np.asarray(masks), np.asarray(scores)
    assert masks.shape == (6, 4, 5) and masks.dtype == bool and scores.dtype == np.float32
    # order: relevance first (tent 1.0, tree 0.6, grass 0.4), then ties by pixels (road 6 > car 1)
    expected = ["tent", "tree", "grass", "road", "car"]
    for k, name in enumerate(expected):
        np.testing.assert_array_equal(masks[k], IMG == class_id(name))
        assert scores[k] == pytest.approx(rel.relevance("tent", name))
    # padding: an empty mask with score 0.1
    assert not masks[5].any() and scores[5] == pytest.approx(0.1)
    # air never gets a mask
    assert not (masks.any(axis=0) & (IMG == 0)).any()
    ids, valid = select_classes(IMG, target, 6)
    assert [CLASSES[i] for i in np.asarray(ids)[:5]] == expected
    assert np.asarray(valid).tolist() == [True] * 5 + [False]


def test_perceive_truncates_by_relevance_or_pixels():
    target = class_id("car")
    _, scores = perceive(IMG, target, 2)
    ids, _ = select_classes(IMG, target, 2)
    assert [CLASSES[i] for i in np.asarray(ids)] == ["car", "road"]  # 1.0, 0.7
    np.testing.assert_allclose(scores, [1.0, 0.7])
    ids, _ = select_classes(IMG, target, 2, rank="pixels")
    assert [CLASSES[i] for i in np.asarray(ids)] == ["grass", "road"]  # 7 and 6 pixels


def test_perceive_empty_image_and_many_masks():
    masks, scores = perceive(np.zeros((3, 3), np.int32), class_id("boat"), 4)
    assert not np.asarray(masks).any()
    np.testing.assert_allclose(scores, 0.1)
    # more masks than classes exist
    masks, scores = perceive(IMG, class_id("boat"), C + 3)
    assert masks.shape == (C + 3, 4, 5)
    assert int(np.asarray(masks).any(axis=(1, 2)).sum()) == 5
    # labels outside the table never get a mask
    odd = IMG.copy()
    odd[0, 4] = 250
    odd[1, 4] = -3
    m, _ = perceive(odd, class_id("tent"), 8)
    assert not np.asarray(m)[:, :2, 4].any()


def test_perceive_noise():
    target = class_id("tent")
    key = jax.random.PRNGKey(0)
    _, exact = perceive(IMG, target, 6)
    _, noisy = perceive(IMG, target, 6, key=key, noise=0.2)
    _, again = perceive(IMG, target, 6, key=key, noise=0.2)
    _, zero = perceive(IMG, target, 6, key=key, noise=0.0)
    noisy = np.asarray(noisy)
    np.testing.assert_array_equal(noisy, np.asarray(again))
    np.testing.assert_allclose(zero, exact)
    assert np.all((noisy >= 0.1) & (noisy <= 1.0))
    assert not np.allclose(noisy[:5], np.asarray(exact)[:5])
    assert noisy[5] == pytest.approx(0.1)  # padding stays at 0.1
    with pytest.raises(ValueError, match="key"):
        rel.perceive(IMG, target, 6, noise=0.3)


def test_jit_and_vmap():
    rng = np.random.default_rng(0)
    imgs = rng.choice([0, class_id("tree"), class_id("tent"), class_id("road"), class_id("sand"),
                       class_id("umbrella")], size=(5, 8, 9)).astype(np.int32)
    targets = np.array([class_id(t) for t in ("tent", "umbrella", "car", "boat", "tent")])
    keys = jax.random.split(jax.random.PRNGKey(1), 5)
    fn = jax.jit(jax.vmap(lambda im, t, k: rel.perceive(im, t, 4, key=k, noise=0.1)))
    masks, scores = fn(jnp.asarray(imgs), jnp.asarray(targets), keys)
    assert masks.shape == (5, 4, 8, 9) and scores.shape == (5, 4)
    one = jax.jit(lambda im, t, k: rel.perceive(im, t, 4, key=k, noise=0.1))
    for b in range(5):
        m, s = one(imgs[b], int(targets[b]), keys[b])
        np.testing.assert_array_equal(masks[b], m)
        np.testing.assert_allclose(scores[b], s, rtol=1e-6)
    jitted = jax.jit(rel.perceive, static_argnums=2)
    m, s = jitted(jnp.asarray(IMG), class_id("tent"), 3)
    np.testing.assert_array_equal(m, rel.perceive(IMG, class_id("tent"), 3)[0])


def test_errors():
    with pytest.raises(ValueError, match="label_image"):
        rel.perceive(np.zeros((2, 3, 4), np.int32), 1, 2)
    with pytest.raises(ValueError, match="integer"):
        rel.perceive(np.zeros((2, 3), np.float32), 1, 2)
    with pytest.raises(ValueError, match="num_masks"):
        rel.perceive(IMG, 1, 0)
    with pytest.raises(ValueError, match="rank"):
        rel.perceive(IMG, 1, 2, rank="size")


@settings(max_examples=25)
@given(seed=st.integers(0, 2**31 - 1), k=st.integers(1, 8),
       target=st.sampled_from([class_id(t) for t in TARGETS]))
def test_masks_partition_selected_pixels(seed, k, target):
    rng = np.random.default_rng(seed)
    img = rng.integers(0, C, size=(6, 7)).astype(np.int32)
    img[rng.random((6, 7)) < 0.3] = 0
    masks, scores = (np.asarray(x) for x in perceive(img, target, k))
    ids, valid = (np.asarray(x) for x in select_classes(img, target, k))
    present = set(np.unique(img).tolist()) - {0}
    assert valid.sum() == min(k, len(present))
    assert masks.sum(axis=0).max() <= 1  # disjoint
    sel = set(ids[valid].tolist())
    np.testing.assert_array_equal(masks.any(axis=0), np.isin(img, list(sel)))
    m = rel.relevance_matrix()
    # the kept classes are the most relevant ones present
    dropped = present - sel
    if dropped and sel:
        assert max(m[target, list(dropped)]) <= min(m[target, list(sel)]) + 1e-6
    np.testing.assert_allclose(scores[valid], m[target, ids[valid]])
    np.testing.assert_allclose(scores[~valid], 0.1)
