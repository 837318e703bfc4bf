"""Stable-Baselines3 PPO (its defaults) on `ApexAerialNav-v0`: wall time, SB3's episode
statistics and the success rate of the episodes that ended during training.

    python -m benchmarks.sb3_bench --dataset data/apex --vec make_vec_env  # SB3's DummyVecEnv
    python -m benchmarks.sb3_bench --dataset data/apex --vec apex          # sim.sb3.sb3_vec_env

Needs stable-baselines3 and torch (not dependencies of the package). Prints the provenance
header (JSON), SB3's own log, then one summary line per quantity.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium
import numpy as np

from apex_jax.experiments.benchmarking import provenance


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="SB3 PPO on ApexAerialNav-v0")
    parser.add_argument("--dataset", default="data/apex")
    parser.add_argument("--vec", choices=("make_vec_env", "apex"), default="make_vec_env")
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--timesteps", type=int, default=16384)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    import stable_baselines3
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    from apex_jax.sim.gym import make_vector_env
    from apex_jax.sim.sb3 import sb3_vec_env

    versions = {
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "gymnasium": gymnasium.__version__,
    }
    print(json.dumps(provenance(vars(args), versions=versions)))

    class EpisodeEnds(BaseCallback):
        """The `success` flag of every episode that ends during training (both envs' infos),
        and the seconds spent collecting rollouts (env steps and the policy's actions)."""

        def __init__(self):
            super().__init__()
            self.successes: list[bool] = []
            self.rollout_s = 0.0
            self._since = 0.0

        def _on_rollout_start(self) -> None:
            self._since = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.rollout_s += time.perf_counter() - self._since

        def _on_step(self) -> bool:
            for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
                if done:
                    self.successes.append(bool(info["success"]))
            return True

    start = time.perf_counter()
    if args.vec == "make_vec_env":
        venv = make_vec_env(
            "ApexAerialNav-v0", n_envs=args.n_envs, env_kwargs=dict(dataset_dir=args.dataset)
        )
    else:
        venv = sb3_vec_env(make_vector_env(args.n_envs, dataset_dir=args.dataset))
    built = time.perf_counter()
    model = PPO("MultiInputPolicy", venv, verbose=1, seed=args.seed)
    ends = EpisodeEnds()
    model.learn(total_timesteps=args.timesteps, callback=ends)
    done = time.perf_counter()

    episodes = list(model.ep_info_buffer)  # SB3's window: the last 100 episodes
    successes = np.asarray(ends.successes, float)
    print(f"vec: {args.vec}, n_envs {args.n_envs}, timesteps {model.num_timesteps}")
    ppo_s = done - built
    print(f"wall time: {done - start:.1f} s (envs built {built - start:.1f} s, PPO {ppo_s:.1f} s)")
    print(f"env steps/s over PPO: {model.num_timesteps / ppo_s:.1f}")
    print(
        f"rollouts (env steps + policy actions): {ends.rollout_s:.1f} s "
        f"({model.num_timesteps / ends.rollout_s:.1f} steps/s); updates and the rest: "
        f"{ppo_s - ends.rollout_s:.1f} s"
    )
    print(f"episodes ended: {len(successes)}")
    print(f"success rate, all episodes: {successes.mean() if len(successes) else float('nan'):.3f}")
    last = successes[-100:]
    print(
        f"success rate, last {len(last)} episodes: {last.mean() if len(last) else float('nan'):.3f}"
    )
    print(f"ep_rew_mean (SB3, last {len(episodes)}): {np.mean([e['r'] for e in episodes]):.3f}")
    print(f"ep_len_mean (SB3, last {len(episodes)}): {np.mean([e['l'] for e in episodes]):.1f}")
    venv.close()


if __name__ == "__main__":
    main()
