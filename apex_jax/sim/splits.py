"""The one door from disk to an environment: a dataset directory's split, and the env built
from it.

    env = open_env("data/apex", "train", EnvConfig(), build=True)

`load_split` reads what a split needs (scenes, its tasks and descriptions, and, for offline
attraction, the split's offline maps checked against the configured grid); with `build=True`
it first builds what is missing: the dataset (`sim.tasks.tiers.build_tier`) and
the offline maps (`sim.offline`, flown with the config's camera on its grid). `env_of` turns
it into an `AerialObjectNav`; `open_env` does both. Every CLI and the gymnasium entry point
come through here.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from apex_jax.sim import offline
from apex_jax.sim.env import AerialObjectNav, EnvConfig, scene_accel
from apex_jax.sim.tasks import Dataset, load_dataset
from apex_jax.sim.tasks.tiers import build_tier, tier_of_dir

__all__ = ["Split", "build_offline", "env_of", "load_split", "open_env"]


class Split(NamedTuple):
    """One split of a dataset directory. name: "train" or "eval". offline_attr: f32[T, X, Y, Z]
    (the config's grid) for offline attraction, None when the env does not read it."""

    dataset: Dataset
    name: str
    offline_attr: np.ndarray | None


def _quiet(*_) -> None:
    return None


def load_split(
    dataset_dir,
    split: str,
    config: EnvConfig = EnvConfig(),
    build: bool = False,
    allow_empty_attraction: bool = False,
    log: Callable = _quiet,
) -> Split:
    """The `Split` named `split` of the dataset at `dataset_dir`, as `config` reads it.

    build: build a missing dataset (the tier named like the directory, `tiers.tier_of_dir`:
    data/apex is apex-v1, any other name the default tier; seed 0) and missing offline maps
    (coverage flights with `config.camera` on `config.grid`, on `config.backend`), announcing
    each on `log`; otherwise a missing piece is a FileNotFoundError naming the command that
    builds it.
    allow_empty_attraction: with offline attraction and no offline maps on disk, run without
    them (an all-zero channel) instead of failing. Maps of another grid are a ValueError.
    """
    path = Path(dataset_dir)
    if build and not (path / "meta.json").is_file():
        tier = tier_of_dir(path)
        workers = os.cpu_count() or 1
        log(
            f"building the dataset at {path} (tier {tier.name}, seed 0: "
            f"{tier.sizes.num_train_scenes} training scenes, in {workers} processes; "
            f"benchmarks/results/README.md has the times) ..."
        )
        start = time.perf_counter()
        dataset = build_tier(tier, path, params=config.render_params, workers=workers)
        log(f"built {path} in {time.perf_counter() - start:.0f} s")
    else:
        dataset = load_dataset(path)
    if config.attraction != "offline":
        return Split(dataset, split, None)
    num_tasks = dataset.tasks(split).num_tasks
    if not offline.offline_path(path, split).is_file():
        if build:
            log(
                f"flying the coverage path for {num_tasks} offline attraction maps of the "
                f"{split} split (about 0.6 s a map on a 2-core CPU) ..."
            )
            start = time.perf_counter()
            attr = build_offline(dataset, path, split, config)
            log(f"flew {num_tasks} offline maps in {time.perf_counter() - start:.0f} s")
            return Split(dataset, split, attr)
        if allow_empty_attraction:
            return Split(dataset, split, None)
    return Split(dataset, split, offline.load_offline_maps(path, split, num_tasks, config.grid))


def build_offline(
    dataset: Dataset, dataset_dir, split: str, config: EnvConfig = EnvConfig()
) -> np.ndarray:
    """Fly the coverage path of every task of `split` (`sim.offline`, with config.camera on
    config.grid and config's backend), save the offline attraction maps beside the dataset
    (offline_{split}.npz) and return them, f32[T, *config.grid.shape]. The render structure is
    `env.scene_accel`'s, which an env made next in this process reuses."""
    coverage = offline.CoverageConfig(camera=config.camera, grid=config.grid)
    attr = offline.build_offline_maps(
        dataset,
        split,
        coverage,
        config.render_params,
        config.map_params,
        accel=scene_accel(dataset.labels),
    )
    offline.save_offline_maps(dataset_dir, split, attr, coverage)
    return attr


def env_of(
    data: Split, config: EnvConfig = EnvConfig(), allow_empty_attraction: bool = False
) -> AerialObjectNav:
    """The `AerialObjectNav` of a loaded split under `config` (the config it was loaded for)."""
    return AerialObjectNav(
        data.dataset,
        data.name,
        config,
        offline_attr=data.offline_attr,
        allow_empty_attraction=allow_empty_attraction,
    )


def open_env(
    dataset_dir,
    split: str,
    config: EnvConfig = EnvConfig(),
    build: bool = False,
    allow_empty_attraction: bool = False,
    log: Callable = _quiet,
) -> AerialObjectNav:
    """`env_of(load_split(dataset_dir, split, config, ...), config)`: the env in one call."""
    data = load_split(dataset_dir, split, config, build, allow_empty_attraction, log)
    return env_of(data, config, allow_empty_attraction)
