"""Actors: what a method does at each decision of a batch of episodes, for the evaluation runner
(`experiments.evaluation.run_episodes`).

An `Act` is `act(key, state) -> i32[B]` on the batched env state (a brax `State` whose
`pipeline_state` is a batch of `NavState`s): per env an action id of the env's action set, or
`STOP` (end the episode with an estimate at the UAV's position, the paper's random agent's stop
action), or `HOLD` (hover: the UAV keeps its pose and looks the same way; the env is not
stepped). The env's own stop action (UAV-ON's set, `stop_action`) is read as STOP.

The actors: a trained policy (`policy_actor`), an `agent.baselines` action rule batched over the
envs (`baseline_actor`), the paper's Random Exploration (`random_stop_actor`), a UAV that never
moves (`hover_actor`) and one that flies the task's certified route (`oracle_actor`). Which
method flies which actor, and with what grounding: `agent.methods`.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax.tree_util import Partial

from apex_jax.ppo import losses
from apex_jax.sim.brax_api import State
from apex_jax.sim.env import AerialObjectNav
from apex_jax.sim.motion import ACTION_SETS

__all__ = [
    "HOLD",
    "STOP",
    "Act",
    "baseline_actor",
    "hover_actor",
    "oracle_actor",
    "policy_actor",
    "random_stop_actor",
    "stop_action",
]

STOP = -1
"""Action id a method returns to end its episode with an estimate at the UAV's position."""
HOLD = -2
"""Action id a method returns to hover: the UAV keeps its pose (the env is not stepped)."""
Act = Callable[[jax.Array, State], jax.Array]


def stop_action(env: AerialObjectNav) -> int | None:
    """Id of the env's stop action (UAV-ON's set), None when its action set has none (APEX's);
    `run_episodes` treats it as STOP."""
    names = ACTION_SETS[env.config.action_set][0]
    return names.index("stop") if "stop" in names else None


def _policy_sample(policy, key, state):
    return losses.sample(key, policy(state.obs)[0])


def _policy_greedy(policy, key, state):
    del key
    return jnp.argmax(policy(state.obs)[0], axis=-1)


def policy_actor(policy: Callable, greedy: bool = False) -> Act:
    """A trained policy (`agent.policy.load_policy`'s act: obs -> (logits, value)) as a method:
    the argmax action if greedy, else a sample (as in training). A `Partial` over the policy,
    so policies of one network evaluate with one compiled runner."""
    return Partial(_policy_greedy if greedy else _policy_sample, policy)


def baseline_actor(env: AerialObjectNav, rule: Callable) -> Act:
    """An `apex_jax.agent.baselines` rule act(env, key, state_of_one_env) as a batched method."""

    def act(key, state):
        keys = jax.random.split(key, state.done.shape[0])
        return jax.vmap(rule, in_axes=(None, 0, 0))(env, keys, state)

    return act


def random_stop_actor(env: AerialObjectNav) -> Act:
    """The paper's Random Exploration: each decision is uniform over the env's actions and a stop
    action (APEX's set has none, so one is added; UAV-ON's has its own), until it stops (STOP):
    1 / (A + 1) a step with APEX's set, 1 / A with UAV-ON's."""
    stop = stop_action(env)
    choices = env.action_size + (stop is None)
    stop_id = env.action_size if stop is None else stop

    def act(key, state):
        choice = jax.random.randint(key, state.done.shape, 0, choices)
        return jnp.where(choice == stop_id, STOP, choice).astype(jnp.int32)

    return act


def hover_actor() -> Act:
    """A policy that never moves: HOLD at every decision (the detector keeps reading the start
    frame, with fresh per-frame noise)."""

    def act(key, state):
        del key
        return jnp.full(state.done.shape, HOLD, jnp.int32)

    return act


def oracle_actor(env: AerialObjectNav) -> Act:
    """An agent that knows the goal: it flies the task's certified route (`sim.tasks`, a
    shortest collision-free action sequence to a pose that sees the goal), then hovers there
    while the grounding module looks. Upper bound on what search can add."""
    if env.config.action_set != "apex":
        raise ValueError("the oracle flies certified routes of APEX actions: action_set 'apex'")
    tasks = env.arrays.tasks

    def act(key, state):
        del key
        nav = state.pipeline_state
        step = jnp.minimum(nav.steps, tasks.route.shape[1] - 1)
        action = tasks.route[nav.task, step]
        return jnp.where(nav.steps < tasks.route_length[nav.task], action, HOLD)

    return act
