"""Train APEX's action policy with PPO on the batched simulator (two-stage curriculum).

    python train.py --num-envs 64                        # small CPU default (minutes)
    python train.py --num-envs 4096 --total-steps 1000000 --paper-reward --out runs/paper  # GPU

Writes config.json, checkpoint.npz, policy.npz, metrics.jsonl/.csv, tb/ and learning_curve.png
under --out; --resume continues a run exactly (or, with a larger --total-steps, extends it). A
--dataset other than the shipped data/apex is built there on first use. One run at a time
uses an --out (a second is refused); a fault (a corrupt file, a full disk, a learner gone NaN)
ends the run with one error line and exit status 1, its last checkpoint kept
(docs/reliability.md).
JAX's persistent compilation cache is on (`--compile-cache`, `--no-compile-cache`). Every flag
but the last ones is a field of `experiments.training.TrainConfig`'s tree, its help
and default read from there (`experiments.flags`).
"""

from __future__ import annotations

import jax

from apex_jax.agent.policy import load_policy
from apex_jax.core.config import doc_summary
from apex_jax.core.files import InUseError
from apex_jax.experiments.flags import parse_train_args, user_error
from apex_jax.experiments.scoring import compare_with_random, format_scores
from apex_jax.experiments.training import TrainingError, train
from apex_jax.sim.splits import open_env

__all__ = ["main"]


def main(argv=None) -> None:
    config, args = parse_train_args(argv, doc_summary(__doc__), compile_cache=True)
    try:
        _, rows = train(
            config,
            args.out,
            args.dataset,
            resume=args.resume,
            progress=not args.no_progress,
            overwrite=args.overwrite,
            devices=args.devices or None,
        )
    except (OSError, ValueError, TrainingError, InUseError) as error:
        # a refused directory, a missing or corrupt file, a full disk, a diverged learner: one
        # line (exit status 1), what is on disk is kept
        raise SystemExit(f"train.py: error: {user_error(error)}") from None
    last = rows[-1]
    print(
        f"{last['env_steps']} env steps in {last['wall_s']:.0f} s: return "
        f"{last['episode_return']:.2f}, success {last['success_rate']:.2f} -> {args.out}"
    )
    if args.compare_episodes and jax.process_index() == 0:
        print(
            f"\nthe trained policy and random actions, {args.compare_episodes} episodes per "
            "training task (full reward, 100 steps):",
            flush=True,
        )
        env = open_env(args.dataset, "train", config.env)
        policy, _ = load_policy(args.out)
        key = jax.random.PRNGKey(config.seed + 1)
        print(format_scores(compare_with_random(env, policy, args.compare_episodes, key)))


if __name__ == "__main__":
    main()
