"""Gymnasium adapters for `AerialObjectNav`: a batched vector env and a single-episode env.

`ApexVectorEnv` (a `gymnasium.vector.VectorEnv`) steps `num_envs` environments under one jitted
`jax.vmap`; the simulator state stays on the device and only observations, rewards, flags and
infos cross to NumPy. The simulator resets a finished environment inside `step`, so the vector
env declares `AutoresetMode.SAME_STEP` and reports exactly what `gymnasium.vector.SyncVectorEnv`
(autoreset_mode=SAME_STEP) would for the same sub-environments:

* the returned observation of a finished sub-env is the *new* episode's first observation;
* `infos["final_obs"]`: object array (num_envs,), the finished episode's last observation (a
  dict) where `infos["_final_obs"]` is True, else None;
* `infos["final_info"]`: the finished step's info (batched, with `_key` masks), masked by
  `infos["_final_info"]`;
* the top-level infos hold the step info of still-running sub-envs and the reset info
  (`{"task"}`) of the ones that restarted, each key with its `_key` mask.

Step info per environment: `success`, `collision`, `out_of_bounds` (bool), `task` (int: the task
of the episode the step belongs to) and `metrics` (dict of floats: the simulator's metrics of the
finished or running episode). Reset info: `task`. Rewards are float64, terminations are
`done & ~truncation`, truncations are the simulator's `info["truncation"]` (max_steps).

`ApexEnv` (a `gymnasium.Env`) is a single environment without auto-reset, for tools that want
one: when a step ends the episode it returns the simulator's `info["final_obs"]` (the pre-reset
observation) and the next `step` needs a `reset` first.

Rendering (`render_mode`, None by default): "rgb_array" makes `render()` return the picture of
`sim.picture.StatePainter`, u8[256, W, 3] (the scene from above with the map region, the goal
instance and the UAV, beside the attraction, exploration and obstacle maps); "human" shows that
picture in a matplotlib window after every reset and step (`render()` then returns None) and
needs a display: without one (`sim.picture.display_available`) construction raises ValueError,
and `metadata["render_modes"]` lists "rgb_array" only. `ApexEnv` draws a finished episode where
it ended (its last maps, the UAV after its final move) until the next reset. `ApexVectorEnv`
renders like gymnasium's vector envs: a tuple of one picture per sub-env ("human": a window of
sub-env 0), each sub-env's current episode (a finished one has restarted in the same step).

Seeding: `reset(seed=s)` uses `jax.random.PRNGKey(s)` (`s < 2**32`; larger seeds are hashed to
32 bits) for `ApexEnv` and `jax.random.split(jax.random.PRNGKey(s), num_envs)` for
`ApexVectorEnv`, i.e. the same states as `env.reset` / `jax.vmap(env.reset)` on those keys;
`reset()` without a seed draws the key from `self.np_random`.

Registration (on `import apex_jax`, `apex_jax.register_envs`): `ApexAerialNav-v0`, with entry
point `make_env` and vector entry point `make_vector_env`::

    import apex_jax  # noqa: F401  (registers the id)
    import gymnasium
    env = gymnasium.make("ApexAerialNav-v0", dataset_dir="data/apex", max_steps=200)
    envs = gymnasium.make_vec("ApexAerialNav-v0", num_envs=64, dataset=dataset)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from apex_jax import ENV_ID
from apex_jax.core.checks import check_choice, check_ids
from apex_jax.core.config import from_dict
from apex_jax.sim.env import SELF_STATE_SIZE, AerialObjectNav, EnvConfig, NavState
from apex_jax.sim.motion import ACTION_SETS
from apex_jax.sim.picture import StatePainter, Window, display_available
from apex_jax.sim.splits import open_env
from apex_jax.sim.tasks import Dataset, load_dataset

__all__ = ["ENV_ID", "ApexEnv", "ApexVectorEnv", "make_env", "make_vector_env", "observation_space"]

_FLAGS = ("success", "collision", "out_of_bounds")
_RENDER_MODES = ("rgb_array", "human")
# One picture per step; a step is one discrete move, so the rate only sets how fast a "human"
# window plays an episode.
_RENDER_FPS = 5

# Jitted with the env as an argument (it is a pytree): scenes are not baked in as constants, and
# every env of the same static configuration and array shapes shares one compilation.
_reset_one = jax.jit(lambda env, key: env.reset(key))
_reset_one_to = jax.jit(lambda env, task, key: env.reset_to(task, key))
_step_one = jax.jit(lambda env, state, action: env.step(state, action))
_reset_batch = jax.jit(lambda env, keys: jax.vmap(env.reset)(keys))
_reset_batch_to = jax.jit(lambda env, tasks, keys: jax.vmap(env.reset_to)(tasks, keys))
_step_batch = jax.jit(lambda env, state, action: jax.vmap(env.step)(state, action))


@jax.jit
def _select(mask, new, old):
    """Per environment (leading axis), `new` where mask else `old`."""

    def pick(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)

    return jax.tree.map(pick, new, old)


def observation_space(env: AerialObjectNav) -> spaces.Dict:
    """The single-environment observation space of `env` (float32 boxes).

    attr: attraction crop in [-1, 1] (-1 outside the map); expl: exploration crop in [-1, inf)
    (-1 outside the map); obst: obstacle crop in {0, 1} (1 outside the map); state: self-state
    (map-frame position / half extent, cos yaw, sin yaw, steps / max_steps), unbounded because a
    move that leaves the map reports a position beyond +-1. In the "images" observation mode:
    image (depth / max depth, attraction) in [0, 1] and the same state.
    """
    size = env.observation_size
    box = lambda low, high, key: spaces.Box(low, high, size[key], np.float32)  # noqa: E731
    state = spaces.Box(-np.inf, np.inf, (SELF_STATE_SIZE,), np.float32)
    if env.config.observation == "images":
        return spaces.Dict({"image": box(0.0, 1.0, "image"), "state": state})
    return spaces.Dict(
        {
            "attr": box(-1.0, 1.0, "attr"),
            "expl": box(-1.0, np.inf, "expl"),
            "obst": box(0.0, 1.0, "obst"),
            "state": state,
        }
    )


def _key_from_seed(seed: int | np.integer) -> jax.Array:
    """PRNGKey(seed) for 32-bit seeds; larger seeds are hashed to 32 bits first."""
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed}")
    if seed >= 2**32:
        seed = int(np.random.SeedSequence(seed).generate_state(1)[0])
    return jax.random.PRNGKey(seed)


def _draw_key(rng: np.random.Generator) -> jax.Array:
    return jax.random.PRNGKey(int(rng.integers(2**32)))


def _to_numpy(tree):
    """Device arrays -> fresh, writable NumPy arrays (one transfer per leaf)."""
    return jax.tree.map(np.array, jax.device_get(tree))


def _check_options(options: Mapping[str, Any] | None, allowed: tuple[str, ...]) -> dict:
    options = dict(options or {})
    for name in options:
        check_choice("reset option", name, allowed)
    return options


def _render_modes(render_mode: str | None) -> list[str]:
    """The render modes this machine supports ("human" needs a display); raises ValueError for
    `render_mode` outside them."""
    check_choice("render_mode", render_mode, (None, *_RENDER_MODES))
    if render_mode == "human" and not display_available():
        raise ValueError(
            "render_mode='human' needs a display, and none is available (DISPLAY and "
            "WAYLAND_DISPLAY are unset); use render_mode='rgb_array' for pictures as arrays"
        )
    return list(_RENDER_MODES) if display_available() else ["rgb_array"]


def _info_arrays(state) -> dict:
    """The step info of a (batched) state as host arrays (bool flags, int task, float metrics)."""
    raw = jax.device_get(
        {
            "flags": {name: state.info[name] for name in _FLAGS},
            "task": state.info["task"],
            "metrics": state.metrics,
        }
    )
    info: dict[str, Any] = {name: np.asarray(value) > 0 for name, value in raw["flags"].items()}
    info["task"] = np.asarray(raw["task"]).astype(np.int64)
    info["metrics"] = {k: np.asarray(v).astype(np.float64) for k, v in raw["metrics"].items()}
    return info


def _add_info(infos: dict, info: dict, mask: np.ndarray) -> dict:
    """`VectorEnv._add_info` for all environments of `mask` at once (their `info` rows).

    Each key gets the rows of the environments in `mask` (zeros elsewhere, or what earlier calls
    put there) and a boolean `_key` mask; nested dicts recurse, as in gymnasium.
    """
    for key, value in info.items():
        if isinstance(value, dict):
            infos[key] = _add_info(infos.get(key, {}), value, mask)
        else:
            base = infos.get(key)
            base = np.zeros_like(value) if base is None else base
            where = mask.reshape(mask.shape + (1,) * (value.ndim - 1))
            infos[key] = np.where(where, value, base)
        infos[f"_{key}"] = infos.get(f"_{key}", np.zeros(mask.shape, np.bool_)) | mask
    return infos


class ApexVectorEnv(gymnasium.vector.VectorEnv):
    """`num_envs` AerialObjectNav environments under one jitted `jax.vmap` (SAME_STEP autoreset).

    env: the `AerialObjectNav` to batch. Observations are dicts of float32 arrays with a leading
    `num_envs` axis (`observation_space`); actions are int ids of shape (num_envs,)
    (`action_space`, MultiDiscrete). See the module docstring for the infos. `state` is the
    batched brax `State` on the device (for JAX-side tools).

    reset(seed=None | int | list[int | None], options=None): options may hold `reset_mask`
    (bool array (num_envs,): reset only those, keeping the others' episodes, as in gymnasium) and
    `tasks` (int array (num_envs,): start those tasks of the split instead of random ones).
    """

    metadata: dict[str, Any] = {
        "autoreset_mode": AutoresetMode.SAME_STEP,
        "render_modes": list(_RENDER_MODES),
        "render_fps": _RENDER_FPS,
    }

    def __init__(self, env: AerialObjectNav, num_envs: int, render_mode: str | None = None):
        render_modes = _render_modes(render_mode)
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.env = env
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_modes": render_modes}
        self._painter = StatePainter(env)
        self._window = Window(_RENDER_FPS) if render_mode == "human" else None
        self.single_observation_space = observation_space(env)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.single_action_space = spaces.Discrete(env.action_size)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.state = None

    def _keys(self, seed) -> jax.Array:
        if seed is None:
            return jax.random.split(_draw_key(self.np_random), self.num_envs)
        if isinstance(seed, (int, np.integer)):
            return jax.random.split(_key_from_seed(seed), self.num_envs)
        seed = list(seed)
        if len(seed) != self.num_envs:
            raise ValueError(
                f"a list of seeds needs num_envs={self.num_envs} entries, got {len(seed)}"
            )
        return jnp.stack(
            [_draw_key(self.np_random) if s is None else _key_from_seed(s) for s in seed]
        )

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ):
        """Start new episodes (all, or those in `options["reset_mask"]`); returns (obs, infos)."""
        if isinstance(seed, (int, np.integer)):
            super().reset(seed=int(seed))  # seeds self.np_random
        options = _check_options(options, ("reset_mask", "tasks"))
        mask = options.get("reset_mask")
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape "
                    f"({self.num_envs},) with a True entry, got {mask!r}"
                )
            if self.state is None:
                raise gymnasium.error.ResetNeeded("reset_mask needs a full reset() first")
        keys = self._keys(seed)
        if "tasks" in options:
            tasks = check_ids("task ids", options["tasks"], self.env.num_tasks, (self.num_envs,))
            fresh = _reset_batch_to(self.env, jnp.asarray(tasks), keys)
        else:
            fresh = _reset_batch(self.env, keys)
        if mask is None:
            mask = np.ones(self.num_envs, np.bool_)
            self.state = fresh
        else:
            self.state = _select(jnp.asarray(mask), fresh, self.state)
        obs, task = _to_numpy((self.state.obs, self.state.pipeline_state.task))
        self._show()
        return obs, _add_info({}, {"task": task.astype(np.int64)}, mask)

    def step(self, actions):
        """Step every environment; finished ones restart on a new task in the same step."""
        if self.state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape != self.action_space.shape:
            raise ValueError(
                f"actions must have shape {self.action_space.shape}, got {actions.shape}"
            )
        self.env.check_action(actions)  # integer ids in [0, action_size)
        if not self.action_space.contains(actions.astype(self.action_space.dtype)):
            raise ValueError(f"actions {actions} are not in {self.action_space}")
        self.state = state = _step_batch(self.env, self.state, jnp.asarray(actions, jnp.int32))
        reward, done, truncated, new_task, obs = _to_numpy(
            (
                state.reward,
                state.done,
                state.info["truncation"],
                state.pipeline_state.task,
                state.obs,
            )
        )
        done, truncated = done > 0, truncated > 0
        step_info = _info_arrays(state)
        infos: dict[str, Any] = {}
        if done.any():
            final = _to_numpy(state.info["final_obs"])
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = {key: value[i].copy() for key, value in final.items()}
            infos["final_obs"], infos["_final_obs"] = final_obs, done.copy()
            infos["final_info"] = _add_info({}, step_info, done)
            infos["_final_info"] = done.copy()
        if not done.all():
            _add_info(infos, step_info, ~done)
        if done.any():
            _add_info(infos, {"task": new_task.astype(np.int64)}, done)
        self._show()
        return (obs, reward.astype(np.float64), done & ~truncated, truncated, infos)

    def _navs(self, count: int) -> list[NavState]:
        """The host NavStates of the first `count` sub-envs (one transfer)."""
        assert self.state is not None
        nav = jax.device_get(jax.tree.map(lambda x: x[:count], self.state.pipeline_state))
        return [jax.tree.map(lambda x, i=i: x[i], nav) for i in range(count)]

    def _show(self) -> None:
        if self._window is not None:
            self._window.show(self._painter.draw(self._navs(1)[0]))

    def render(self) -> tuple[np.ndarray, ...] | None:
        """rgb_array: a tuple of num_envs pictures u8[256, W, 3] (module docstring), one per
        sub-env; None for render_mode None or "human" (the window is drawn by reset and step)."""
        if self.render_mode != "rgb_array":
            return None
        if self.state is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        return tuple(self._painter.draw(nav) for nav in self._navs(self.num_envs))

    def close_extras(self, **kwargs):
        """Drop the device state and close the window ("human")."""
        self.state = None
        if self._window is not None:
            self._window.close()


class ApexEnv(gymnasium.Env):
    """One AerialObjectNav environment as a `gymnasium.Env` (Dict obs, Discrete actions).

    No auto-reset: a step that ends the episode returns the finished episode's last observation
    (the simulator's `info["final_obs"]`) with terminated or truncated set, and the next step
    raises `gymnasium.error.ResetNeeded` until `reset` is called. render_mode: None,
    "rgb_array" or "human" (module docstring).

    reset(seed=None, options=None): options may hold `task` (int: start that task of the split
    instead of a random one). Info: reset {"task"}; step {"success", "collision",
    "out_of_bounds", "task", "metrics"} as Python scalars.
    """

    metadata: dict[str, Any] = {"render_modes": list(_RENDER_MODES), "render_fps": _RENDER_FPS}

    def __init__(self, env: AerialObjectNav, render_mode: str | None = None):
        self.metadata = {**type(self).metadata, "render_modes": _render_modes(render_mode)}
        self.env = env
        self.render_mode = render_mode
        self.observation_space = observation_space(env)
        self.action_space = spaces.Discrete(env.action_size)
        self.state = None
        self._needs_reset = True
        self._painter = StatePainter(env)
        self._window = Window(_RENDER_FPS) if render_mode == "human" else None
        self._turns = [move[3] for move in ACTION_SETS[env.config.action_set][1]]
        self._shown: NavState | None = None  # the state render() draws

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; returns (obs, {"task": int})."""
        super().reset(seed=seed)
        options = _check_options(options, ("task",))
        key = _draw_key(self.np_random) if seed is None else _key_from_seed(seed)
        if "task" in options:
            task = check_ids("task id", options["task"], self.env.num_tasks, ())
            self.state = _reset_one_to(self.env, jnp.asarray(task), key)
        else:
            self.state = _reset_one(self.env, key)
        self._needs_reset = False
        obs, task = _to_numpy((self.state.obs, self.state.pipeline_state.task))
        self._shown = self.state.pipeline_state
        self._show()
        return obs, {"task": int(task)}

    def step(self, action):
        """Apply one action id; returns (obs, reward, terminated, truncated, info)."""
        if self._needs_reset or self.state is None:
            raise gymnasium.error.ResetNeeded(
                "the episode is over (or never started): call reset() before step()"
            )
        array = np.asarray(action)
        if array.shape != ():
            raise ValueError(f"action must be a single id, got shape {array.shape}")
        self.env.check_action(array)
        if not self.action_space.contains(int(array)):
            raise ValueError(f"action {action} is not in {self.action_space}")
        before: NavState = self.state.pipeline_state
        self.state = state = _step_one(self.env, self.state, jnp.int32(int(array)))
        reward, done, truncated = (
            float(x) for x in jax.device_get((state.reward, state.done, state.info["truncation"]))
        )
        done, truncated = done > 0, truncated > 0
        obs = _to_numpy(state.info["final_obs"] if done else state.obs)
        arrays = _info_arrays(state)
        info: dict[str, Any] = {name: bool(arrays[name]) for name in _FLAGS}
        info["task"] = int(arrays["task"])
        info["metrics"] = {k: float(v) for k, v in arrays["metrics"].items()}
        self._needs_reset = done
        # The simulator has already restarted a finished episode: show where this one ended,
        # its maps as they were before the final move (as in final_obs) and the UAV after it.
        self._shown = (
            before._replace(
                position=state.info["position"], yaw=before.yaw + self._turns[int(array)]
            )
            if done
            else state.pipeline_state
        )
        self._show()
        return obs, reward, bool(done and not truncated), bool(truncated), info

    def _show(self) -> None:
        if self._window is not None:
            assert self._shown is not None
            self._window.show(self._painter.draw(jax.device_get(self._shown)))

    def render(self) -> np.ndarray | None:
        """rgb_array: the picture u8[256, W, 3] of the current (or just finished) episode (module
        docstring); None for render_mode None or "human" (the window is drawn by reset and
        step)."""
        if self.render_mode != "rgb_array":
            return None
        if self._shown is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        return self._painter.draw(jax.device_get(self._shown))

    def close(self):
        """Drop the device state and close the window ("human")."""
        self.state = None
        self._shown = None
        self._needs_reset = True
        if self._window is not None:
            self._window.close()


def _build(
    dataset: Dataset | None,
    dataset_dir,
    split: str,
    config,
    offline_attr,
    allow_empty_attraction: bool,
    config_kwargs: dict,
) -> AerialObjectNav:
    if (dataset is None) == (dataset_dir is None):
        raise ValueError("give exactly one of dataset= or dataset_dir=")
    if config is None:
        config = EnvConfig()
    elif isinstance(config, Mapping):
        config = from_dict(EnvConfig, config, "config")
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = set(config_kwargs) - fields
    if unknown:
        raise TypeError(
            f"unknown keyword arguments {sorted(unknown)}; EnvConfig fields are {sorted(fields)}"
        )
    config = dataclasses.replace(config, **config_kwargs)
    if dataset is None and offline_attr is None:
        return open_env(dataset_dir, split, config, allow_empty_attraction=allow_empty_attraction)
    if dataset is None:
        dataset = load_dataset(dataset_dir)
    return AerialObjectNav(
        dataset,
        split,
        config,
        offline_attr=offline_attr,
        allow_empty_attraction=allow_empty_attraction,
    )


def make_env(
    dataset: Dataset | None = None,
    dataset_dir=None,
    split: str = "train",
    config: EnvConfig | Mapping | None = None,
    offline_attr=None,
    render_mode: str | None = None,
    allow_empty_attraction: bool = False,
    **kwargs,
) -> ApexEnv:
    """Build an `ApexEnv` (the `ApexAerialNav-v0` entry point).

    dataset: a `sim.tasks.Dataset`, or dataset_dir: a directory written by
    `sim.tasks.save_dataset` (its `offline_{split}.npz` maps are loaded for
    attraction="offline" unless offline_attr is given). config: an `EnvConfig` (or a dict of its
    fields); other keyword arguments override EnvConfig fields (e.g. max_steps=200).
    allow_empty_attraction: run attraction="offline" without maps (an all-zero channel).
    """
    env = _build(dataset, dataset_dir, split, config, offline_attr, allow_empty_attraction, kwargs)
    return ApexEnv(env, render_mode=render_mode)


def make_vector_env(
    num_envs: int = 1,
    dataset: Dataset | None = None,
    dataset_dir=None,
    split: str = "train",
    config: EnvConfig | Mapping | None = None,
    offline_attr=None,
    render_mode: str | None = None,
    allow_empty_attraction: bool = False,
    **kwargs,
) -> ApexVectorEnv:
    """Build an `ApexVectorEnv` of `num_envs` (the `ApexAerialNav-v0` vector entry point).

    Arguments as in `make_env`; `gymnasium.make_vec("ApexAerialNav-v0", num_envs=n, ...)` calls
    this.
    """
    env = _build(dataset, dataset_dir, split, config, offline_attr, allow_empty_attraction, kwargs)
    return ApexVectorEnv(env, num_envs, render_mode=render_mode)
