"""Stable-Baselines3 on the batched `ApexVectorEnv`: `sb3_vec_env` wraps it as an SB3 `VecEnv`,
so that SB3 steps all environments in one jitted `jax.vmap` call instead of one env at a time
(`make_vec_env`'s `DummyVecEnv`).

    from stable_baselines3 import PPO
    from apex_jax.sim.gym import make_vector_env
    from apex_jax.sim.sb3 import sb3_vec_env

    venv = sb3_vec_env(make_vector_env(4, dataset_dir="data/apex"))
    PPO("MultiInputPolicy", venv).learn(total_timesteps=16384)

SB3 is not a dependency of the package: it is imported on the first call. The adapter follows
`DummyVecEnv`'s conventions: `seed(s)` seeds sub-env i with s + i (the same first states as
`make_vec_env`'s sub-envs), a finished sub-env restarts in the step that ends it, and its info
holds `terminal_observation`, `TimeLimit.truncated` and `is_success` (SB3's `success_rate`).
Per-env info: `success`, `collision`, `out_of_bounds` (bool), `task` (int) of the episode the step
belongs to. `VecMonitor` (on by default) adds SB3's episode statistics.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from apex_jax.sim.gym import ApexVectorEnv

__all__ = ["sb3_vec_env"]

_FLAGS = ("success", "collision", "out_of_bounds")


@functools.cache
def _adapter_class() -> type:
    """The SB3 `VecEnv` subclass (built on first use: SB3 is imported here)."""
    from stable_baselines3.common.vec_env import VecEnv  # pyright: ignore[reportMissingImports]

    class ApexSB3VecEnv(VecEnv):
        """SB3's VecEnv API over one `ApexVectorEnv` (`envs`): sub-envs share its batched
        state, so attributes and methods are those of `envs`, the same for every index."""

        def __init__(self, envs: ApexVectorEnv):
            self.envs = envs
            self._actions = None
            super().__init__(envs.num_envs, envs.single_observation_space, envs.single_action_space)

        def reset(self):
            if any(self._options):
                raise ValueError(
                    "per-env reset options are not supported; pass batched options to "
                    "envs.reset(options=...) (see ApexVectorEnv.reset)"
                )
            seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
            obs, infos = self.envs.reset(seed=seeds)
            self.reset_infos = [{"task": int(task)} for task in infos["task"]]
            self._reset_seeds()
            self._reset_options()
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions)

        def step_wait(self):
            obs, rewards, terminated, truncated, infos = self.envs.step(self._actions)
            done = terminated | truncated
            per_env: list[dict[str, Any]] = []
            for i in range(self.num_envs):
                # the top-level infos of a finished sub-env hold its next episode's reset info
                source = infos["final_info"] if done[i] else infos
                info: dict[str, Any] = {name: bool(source[name][i]) for name in _FLAGS}
                info["task"] = int(source["task"][i])
                info["TimeLimit.truncated"] = bool(truncated[i])
                if done[i]:
                    info["terminal_observation"] = infos["final_obs"][i]
                    info["is_success"] = info["success"]
                per_env.append(info)
            return obs, rewards.astype(np.float32), done, per_env

        def close(self) -> None:
            self.envs.close()

        def get_images(self) -> list:
            frames = self.envs.render()  # None unless render_mode="rgb_array", as in DummyVecEnv
            return [None] * self.num_envs if frames is None else list(frames)

        def get_attr(self, attr_name: str, indices=None) -> list:
            return [getattr(self.envs, attr_name)] * len(list(self._get_indices(indices)))

        def set_attr(self, attr_name: str, value, indices=None) -> None:
            setattr(self.envs, attr_name, value)

        def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
            raise NotImplementedError(
                "the sub-envs share one batched ApexVectorEnv: call its methods on .envs"
            )

        def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
            return [False] * len(list(self._get_indices(indices)))

    return ApexSB3VecEnv


def sb3_vec_env(envs: ApexVectorEnv, monitor: bool = True):
    """A Stable-Baselines3 `VecEnv` stepping `envs` (module docstring), wrapped in SB3's
    `VecMonitor` (episode return, length and time in `info["episode"]`) unless monitor=False.
    Observations are `envs`' dicts of float32 arrays (num_envs, ...); rewards f32[num_envs];
    dones bool[num_envs]."""
    from stable_baselines3.common.vec_env import VecMonitor  # pyright: ignore[reportMissingImports]

    venv = _adapter_class()(envs)
    return VecMonitor(venv) if monitor else venv
