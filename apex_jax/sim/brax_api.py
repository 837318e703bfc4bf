"""brax's environment API (`brax.envs.base.Env` and `State`) without importing brax.

brax's `envs.base` imports every physics pipeline of brax and MuJoCo's MJX, which took about
4 s of each training process's start on the GPU machine and over 15 s on the 2-core CPU, for
two small classes. These are the same interface: `State` has brax's fields, `replace` and
pytree flattening (a frozen dataclass registered with JAX), `Env` brax's abstract methods and
properties. brax's wrappers and learners read environments by these names only
(`brax.envs.wrappers.training` makes no isinstance check), so they run `AerialObjectNav`
unchanged; `tests/test_env.py` runs it through brax's training wrappers.
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Any

import jax

__all__ = ["Env", "State"]


@dataclasses.dataclass(frozen=True)
class State:
    """Environment state (brax's `State`): pipeline_state (here a `sim.env.NavState`), obs (a
    dict of arrays), reward f32[], done f32[] (1 on termination or truncation), metrics and info
    (dicts of arrays)."""

    pipeline_state: Any
    obs: Any
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array] = dataclasses.field(default_factory=dict)
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    def replace(self, **changes: Any) -> State:
        """A copy with the named fields replaced (flax's `struct.dataclass.replace`)."""
        return dataclasses.replace(self, **changes)


jax.tree_util.register_dataclass(
    State, data_fields=[f.name for f in dataclasses.fields(State)], meta_fields=[]
)


class Env(abc.ABC):
    """brax's environment interface: `reset(rng) -> State`, `step(state, action) -> State`,
    and the sizes a learner builds its networks from."""

    @abc.abstractmethod
    def reset(self, rng: jax.Array) -> State:
        """The first state of an episode."""

    @abc.abstractmethod
    def step(self, state: State, action: jax.Array) -> State:
        """One environment step."""

    @property
    @abc.abstractmethod
    def observation_size(self) -> Any:
        """The observation's size (an int, or {key: shape} for dict observations)."""

    @property
    @abc.abstractmethod
    def action_size(self) -> int:
        """The action's size (here: the number of discrete actions)."""

    @property
    @abc.abstractmethod
    def backend(self) -> str:
        """The simulator's name."""

    @property
    def unwrapped(self) -> Env:
        """The environment under any wrappers: itself."""
        return self
