"""A trained policy against random actions on the training tasks: the check that a run learned
something (`train.py` prints it at the end; `benchmarks/learning_result.py` records it)."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from apex_jax.ppo import losses
from apex_jax.sim.env import AerialObjectNav

__all__ = ["compare_with_random", "format_scores", "score_episodes"]


def score_episodes(env, act, tasks, key, num_steps: int) -> dict:
    """Fly one episode per entry of `tasks` (i32[B]) with act(key, obs) -> actions; mean return,
    success, collision and out-of-bounds rates of those first episodes (later ones ignored)."""

    def run(env, tasks, key):
        key_reset, key_run = jax.random.split(key)
        state = jax.vmap(env.reset_to)(tasks, jax.random.split(key_reset, tasks.shape[0]))

        def body(carry, step_key):
            state, active, total, outcome = carry
            state = jax.vmap(env.step)(state, act(step_key, state.obs))
            total = total + jnp.where(active, state.reward, 0.0)
            ended = active & (state.done > 0)
            outcome = {
                name: value | (ended & (state.info[name] > 0)) for name, value in outcome.items()
            }
            return (state, active & ~ended, total, outcome), None

        zeros = jnp.zeros(tasks.shape[0], bool)
        outcome = {name: zeros for name in ("success", "collision", "out_of_bounds")}
        carry = (state, ~zeros, jnp.zeros(tasks.shape[0]), outcome)
        (_, _, total, outcome), _ = jax.lax.scan(body, carry, jax.random.split(key_run, num_steps))
        return total, outcome

    total, outcome = jax.jit(run)(env, tasks, key)
    return {
        "episode_return": float(jnp.mean(total)),
        **{f"{name}_rate": float(jnp.mean(value)) for name, value in outcome.items()},
        "episodes": int(tasks.shape[0]),
    }


def compare_with_random(
    env: AerialObjectNav, policy: Callable, episodes: int, key: jax.Array
) -> dict[str, dict]:
    """`score_episodes` of random actions and of `policy` (obs -> (logits, value)), sampled and
    greedy, over `episodes` episodes of every task of `env`, each policy on the same tasks and
    keys."""
    tasks = jnp.tile(jnp.arange(env.num_tasks, dtype=jnp.int32), episodes)
    steps = env.config.max_steps
    acts = {
        "random": lambda k, obs: jax.random.randint(k, (tasks.shape[0],), 0, env.action_size),
        "trained (sampled)": lambda k, obs: losses.sample(k, policy(obs)[0]),
        "trained (greedy)": lambda k, obs: jnp.argmax(policy(obs)[0], axis=-1),
    }
    return {name: score_episodes(env, act, tasks, key, steps) for name, act in acts.items()}


def format_scores(scores: dict[str, dict]) -> str:
    """`compare_with_random`'s scores as a small text table."""
    lines = [f"{'policy':20} {'return':>9} {'success':>8} {'collision':>9} {'out':>6}"]
    for name, s in scores.items():
        lines.append(
            f"{name:20} {s['episode_return']:9.2f} {s['success_rate']:8.3f} "
            f"{s['collision_rate']:9.3f} {s['out_of_bounds_rate']:6.3f}"
        )
    return "\n".join(lines)
