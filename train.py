"""Train APEX's action policy with PPO on the batched simulator (two-stage curriculum).

    python train.py --num-envs 64                        # small CPU default (minutes)
    python train.py --num-envs 4096 --total-steps 1000000 --out runs/paper   # on a GPU

Writes config.json, checkpoint.npz, policy.npz, metrics.jsonl/.csv, tb/ and learning_curve.png
under --out; --resume continues a run exactly (or, with a larger --total-steps, extends it). The
dataset (APEX's splits and offline attraction maps) is built under --dataset on first use.
Every flag but the last four is a field of `experiments.training.TrainConfig`'s tree, its help
and default read from there.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from apex_jax.core.config import add_flags, from_flags
from apex_jax.core.raycast import BACKENDS
from apex_jax.experiments.training import DEFAULT_DATASET, TrainConfig, train

FLAGS = ("ppo.num_envs", "ppo.num_steps", "total_steps", "stage1_steps",
         "env.reward_params.alpha", "env.reward_params.saturate_expl", "ppo.num_epochs",
         "ppo.num_minibatches", "ppo.lr", "ppo.anneal_lr", "ppo.entropy_coef", "map_strides",
         "seed", "env.backend", "checkpoint_every")
"""The `TrainConfig` fields the command line sets (dotted paths; the flag is the last name)."""


def parse_args(argv=None) -> tuple[TrainConfig, argparse.Namespace]:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    add_flags(parser, TrainConfig(), FLAGS, choices={"env.backend": BACKENDS})
    parser.add_argument("--out", type=Path, default=Path("runs/default"),
                        help="run directory (default: runs/default)")
    parser.add_argument("--dataset", type=Path, default=DEFAULT_DATASET,
                        help=f"dataset directory, built there if missing (default: "
                             f"{DEFAULT_DATASET})")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its checkpoint")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    return from_flags(TrainConfig(), args, FLAGS), args


def main(argv=None) -> None:
    config, args = parse_args(argv)
    _, rows = train(config, args.out, args.dataset, resume=args.resume,
                    progress=not args.no_progress)
    last = rows[-1]
    print(f"{last['env_steps']} env steps in {last['wall_s']:.0f} s: return "
          f"{last['episode_return']:.2f}, success {last['success_rate']:.2f} -> {args.out}")


if __name__ == "__main__":
    main()
