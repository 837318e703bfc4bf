"""Train APEX's action policy with PPO on the batched simulator (two-stage curriculum).

    python train.py --num-envs 64                        # small CPU default (minutes)
    python train.py --num-envs 4096 --total-steps 1000000 --out runs/paper   # on a GPU

Writes config.json, checkpoint.npz, policy.npz, metrics.jsonl/.csv, tb/ and learning_curve.png
under --out; --resume continues a run exactly. The dataset (APEX's splits and offline attraction
maps) is built under --dataset on first use.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from apex_jax.experiments.training import DEFAULT_DATASET, TrainConfig, train
from apex_jax.ppo.ppo import PPOConfig


def parse_args(argv=None) -> tuple[TrainConfig, argparse.Namespace]:
    defaults, ppo = TrainConfig(), TrainConfig().ppo
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=ppo.num_envs)
    parser.add_argument("--num-steps", type=int, default=ppo.num_steps,
                        help="rollout length per env per update")
    parser.add_argument("--total-steps", type=int, default=defaults.total_steps)
    parser.add_argument("--stage1-steps", type=int, default=None,
                        help="env steps of curriculum stage 1 (default: 60%% of the total)")
    parser.add_argument("--alpha", type=float, default=defaults.alpha)
    parser.add_argument("--saturate-expl", action="store_true",
                        help="bounded exploration reward (RewardParams.saturate_expl)")
    parser.add_argument("--epochs", type=int, default=ppo.num_epochs)
    parser.add_argument("--minibatches", type=int, default=ppo.num_minibatches)
    parser.add_argument("--lr", type=float, default=ppo.lr)
    parser.add_argument("--map-strides", type=int, nargs="+", default=defaults.map_strides,
                        help="conv strides of the attraction / exploration encoders")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--backend", default=defaults.backend, choices=("warp", "jax"))
    parser.add_argument("--checkpoint-every", type=int, default=defaults.checkpoint_every,
                        help="updates between checkpoints")
    parser.add_argument("--out", type=Path, default=Path("runs/default"))
    parser.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    config = TrainConfig(
        total_steps=args.total_steps, stage1_steps=args.stage1_steps, alpha=args.alpha,
        saturate_expl=args.saturate_expl, seed=args.seed, backend=args.backend,
        checkpoint_every=args.checkpoint_every,
        ppo=dataclasses.replace(PPOConfig(), num_envs=args.num_envs, num_steps=args.num_steps,
                                num_epochs=args.epochs, num_minibatches=args.minibatches,
                                lr=args.lr),
        map_strides=tuple(args.map_strides))
    return config, args


def main(argv=None) -> None:
    config, args = parse_args(argv)
    _, rows = train(config, args.out, args.dataset, resume=args.resume,
                    progress=not args.no_progress)
    last = rows[-1]
    print(f"{last['env_steps']} env steps in {last['wall_s']:.0f} s: return "
          f"{last['episode_return']:.2f}, success {last['success_rate']:.2f} -> {args.out}")


if __name__ == "__main__":
    main()
