"""Offline attraction maps (`apex_jax.sim.offline`): flown in batches, in another stack of
scenes, a task's map is the one the committed suite was built with: the same voxels scored, each
score within `SCORE_BOUND` (docs/benchmark.md, "The training distribution")."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from apex_jax.sim import offline
from apex_jax.sim.tasks import TaskBatch, load_dataset

COMMITTED = Path(__file__).parents[1] / "data" / "apex-v2"
SCORE_BOUND = 1e-6
"""Scores lie in [0, 1]; a program compiled for other shapes may round their float32
arithmetic differently (seen: 339 of 48,000 voxels one unit in the last place apart, 6e-8)."""


def test_batched_flights_equal_the_committed_maps():
    """data/apex-v2's offline maps were flown all 33 at once, in the stack of its 15 scenes, by
    the code before batches; its first three training tasks (scene 0), flown here two at a time
    in a stack of scene 0 alone, score the same voxels, within SCORE_BOUND (the frame that
    scores a voxel, the closest, is the same: depths come from the renderer, which is exact)."""
    committed = load_dataset(COMMITTED)
    first = TaskBatch(*(field[:3] for field in committed.train_tasks))
    assert np.all(first.scene == 0)
    alone = dataclasses.replace(
        committed,
        labels=committed.labels[:1],
        instances=committed.instances[:1],
        colours=committed.colours[:1],
        train_tasks=first,
        train_descriptions=committed.train_descriptions[:3],
    )
    maps = offline.build_offline_maps(alone, "train", batch=2)
    expected = offline.load_offline_maps(
        COMMITTED, "train", committed.train_tasks.num_tasks, offline.CoverageConfig().grid
    )[:3]
    assert np.count_nonzero(expected) > 100  # the maps score something
    np.testing.assert_array_equal(maps > 0, expected > 0)
    np.testing.assert_allclose(maps, expected, rtol=0.0, atol=SCORE_BOUND)
    with pytest.raises(ValueError, match="batch must be a positive int"):
        offline.build_offline_maps(alone, "train", batch=0)
