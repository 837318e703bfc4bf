"""Train APEX's action policy with PPO on the batched simulator (two-stage curriculum).

    python train.py --num-envs 64                        # small CPU default (minutes)
    python train.py --num-envs 4096 --total-steps 1000000 --out runs/paper   # on a GPU

Writes config.json, checkpoint.npz, policy.npz, metrics.jsonl/.csv, tb/ and learning_curve.png
under --out; --resume continues a run exactly (or, with a larger --total-steps, extends it). The
dataset (APEX's splits and offline attraction maps) is built under --dataset on first use.
Every flag but the last four is a field of `experiments.training.TrainConfig`'s tree, its help
and default read from there (`experiments.cli`).
"""

from __future__ import annotations

from apex_jax.experiments.cli import parse_train_args, user_error
from apex_jax.experiments.training import train


def main(argv=None) -> None:
    config, args = parse_train_args(argv, (__doc__ or "").splitlines()[0])
    try:
        _, rows = train(
            config,
            args.out,
            args.dataset,
            resume=args.resume,
            progress=not args.no_progress,
            overwrite=args.overwrite,
        )
    except (FileExistsError, FileNotFoundError, ValueError) as error:
        raise SystemExit(f"train.py: error: {user_error(error)}") from None
    last = rows[-1]
    print(
        f"{last['env_steps']} env steps in {last['wall_s']:.0f} s: return "
        f"{last['episode_return']:.2f}, success {last['success_rate']:.2f} -> {args.out}"
    )


if __name__ == "__main__":
    main()
