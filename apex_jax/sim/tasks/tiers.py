"""Named tiers of the task suite: the sampling rules, styles and split sizes of a dataset.

- "apex-v1": the suite APEX-sized splits were first built with (9 training scenes x 4 tasks,
  12 evaluation scenes x 10 tasks, goals of every category 20-60 m away). A reactive search
  nearly matches a trained policy on it (docs/benchmark.md): goals of a few metres fill the
  detector's smallest box from about 40 m, so a few moves in any free direction reveal them.
  Shipped in `data/apex` with its committed tables.
- "apex-v2" (the default): UAV-ON's shape (docs/benchmark.md). The goal is a small object
  (bench, picnic table, beach chair, sandbox, campfire) that the detector confirms only on a
  box of 30 x 30 px of the 512 x 512 frame (`TaskConfig.confirm_box`, the certified route's
  end view; the paper's GD takes 20 x 20): from about 10-15 m. It is 60-100 m from the start,
  with at least `min_distractors` others of its category elsewhere in the map region, and named
  "near" a landmark (fountain, playground, tent, umbrella, boat, pier, bus, pool) that is in
  view from the start: following what the attraction map sees from afar pays, a random walk
  does not. The evaluation suite is fixed (`make_dataset`'s fixed_eval): 6 training scenes x 10 seen
  tasks and 6 held-out scenes x 10 unseen tasks, whatever the training split's size, which
  scales by `num_train_scenes` / `tasks_per_train_scene` (the CPU default 9 x 4; e.g. 120 x 20
  for thousands of tasks on a GPU). Downtown is left out: its small objects are on sidewalks,
  with no landmark near them.
- "apex-v2-large": apex-v2's rules, styles and evaluation suite (the same 120 tasks) with a
  training distribution a policy cannot learn by heart: 1,200 training scenes of up to 10
  tasks each (about 10,600; a scene gives fewer where its goals run out), whose first 9 scenes
  and first tasks are apex-v2's. Built on a GPU machine in minutes (docs/benchmark.md, "The
  training distribution"); `train.py --dataset data/apex-v2-large` builds it on first use.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from apex_jax.sim import render
from apex_jax.sim.scenes import STYLES, SceneSpec
from apex_jax.sim.tasks.dataset import Dataset, SplitSizes, make_dataset, save_dataset
from apex_jax.sim.tasks.episodes import DEFAULT_SPEC, TaskConfig

__all__ = [
    "DEFAULT_TIER",
    "LANDMARKS",
    "SMALL_TARGETS",
    "SPLIT_SIZES",
    "TIERS",
    "Tier",
    "build_tier",
    "tier_of_dir",
]


@dataclasses.dataclass(frozen=True)
class Tier:
    """A named suite. config: the task rules; styles: scene styles, cycled over the scenes;
    sizes: the split sizes; fixed_eval: the evaluation suite does not depend on the training
    split's size; directory: where the CLIs keep it."""

    name: str
    config: TaskConfig
    styles: tuple[str, ...]
    sizes: SplitSizes
    fixed_eval: bool
    directory: Path


SMALL_TARGETS = ("bench", "picnic table", "beach chair", "sandbox", "campfire")
"""Goal categories of apex-v2: objects of about 1-3 m that the detector confirms only up close."""
LANDMARKS = ("fountain", "playground", "tent", "umbrella", "boat", "pier", "bus", "pool")
"""What an apex-v2 description may name as the goal's surroundings: objects visible from afar."""

TIERS: dict[str, Tier] = {
    "apex-v1": Tier(
        name="apex-v1",
        config=TaskConfig(),
        styles=STYLES,
        sizes=SplitSizes(),
        fixed_eval=False,
        directory=Path("data/apex"),
    ),
    "apex-v2": Tier(
        name="apex-v2",
        config=TaskConfig(
            distance=(60.0, 100.0),
            goal_classes=SMALL_TARGETS,
            min_distractors=2,
            context_classes=LANDMARKS,
            context_radius=15.0,
            context_pixels=20,
            max_start_pixels=12,
            confirm_box=1.5 * 20.0 / 512.0,
        ),
        styles=("residential", "park", "waterfront"),
        sizes=SplitSizes(num_unseen_scenes=6, num_seen_eval_scenes=6),
        fixed_eval=True,
        directory=Path("data/apex-v2"),
    ),
}
TIERS["apex-v2-large"] = dataclasses.replace(
    TIERS["apex-v2"],
    name="apex-v2-large",
    sizes=dataclasses.replace(
        TIERS["apex-v2"].sizes, num_train_scenes=1200, tasks_per_train_scene=10
    ),
    directory=Path("data/apex-v2-large"),
)
"""The tiers by name (module docstring)."""

DEFAULT_TIER = "apex-v2"


def tier_of_dir(path) -> Tier:
    """The tier whose `directory` has the name of `path`'s last part, else the default tier."""
    name = Path(path).name
    return next((t for t in TIERS.values() if t.directory.name == name), TIERS[DEFAULT_TIER])


SPLIT_SIZES = tuple(field.name for field in dataclasses.fields(SplitSizes))
"""The `SplitSizes` fields (and `make_dataset` arguments) that size the splits."""


def build_tier(
    tier: str | Tier,
    path,
    seed: int = 0,
    spec: SceneSpec = DEFAULT_SPEC,
    workers: int = 1,
    verbose: bool = False,
    params: render.RenderParams = render.RenderParams(),
    **sizes: int | None,
) -> Dataset:
    """Build tier `tier` (a name of `TIERS` or a `Tier`) into directory `path` and return it.
    sizes: `SPLIT_SIZES` to change (None or absent: the tier's), e.g. num_train_scenes=120,
    tasks_per_train_scene=20 for a training split of thousands of tasks."""
    t = TIERS[tier] if isinstance(tier, str) else tier
    unknown = sorted(set(sizes) - set(SPLIT_SIZES))
    if unknown:
        raise ValueError(f"build_tier: unknown split sizes {unknown}; sizes are {SPLIT_SIZES}")
    chosen: dict[str, Any] = {
        k: getattr(t.sizes, k) if sizes.get(k) is None else sizes[k] for k in SPLIT_SIZES
    }
    dataset = make_dataset(
        seed,
        **chosen,
        spec=spec,
        config=t.config,
        styles=t.styles,
        verbose=verbose,
        params=params,
        fixed_eval=t.fixed_eval,
        workers=workers,
    )
    save_dataset(dataset, path, tier=t.name)
    return dataset
