"""`python -m apex_jax.cli.offline DATASET`: build the offline attraction maps of a dataset's
splits (`sim.offline`)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from apex_jax.core import maps
from apex_jax.core.raycast import BACKENDS, DEFAULT_BACKEND
from apex_jax.sim import render
from apex_jax.sim.offline import CoverageConfig, build_offline_maps, save_offline_maps
from apex_jax.sim.tasks import load_dataset

__all__ = ["main"]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Build offline attraction maps for a dataset")
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--splits", nargs="+", default=["train", "eval"])
    parser.add_argument("--backend", default=DEFAULT_BACKEND, choices=BACKENDS)
    args = parser.parse_args(argv)
    dataset = load_dataset(args.dataset)
    config = CoverageConfig()
    for split in args.splits:
        start = time.perf_counter()
        attr = build_offline_maps(
            dataset,
            split,
            config,
            render.RenderParams(backend=args.backend),
            maps.MapParams(backend=args.backend),
        )
        path = save_offline_maps(args.dataset, split, attr, config)
        print(
            f"{split}: {attr.shape[0]} maps, {np.mean(attr > 0):.1%} voxels scored, "
            f"{time.perf_counter() - start:.1f} s -> {path}"
        )


if __name__ == "__main__":
    main()
