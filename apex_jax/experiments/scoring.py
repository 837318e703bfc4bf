"""A trained policy against random actions on the training tasks: the check that a run learned
something (`train.py` prints it at the end; `benchmarks/learning_result.py` records it)."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from apex_jax.ppo import losses
from apex_jax.sim.env import AerialObjectNav

__all__ = ["ACTORS", "compare_with_random", "format_scores", "score_episodes"]


ACTORS = ("random", "trained (sampled)", "trained (greedy)")
"""The actors `compare_with_random` scores, in its order (their index is the actor's mode)."""


def score_episodes(env, act, tasks, key, num_steps: int, modes: int = 1) -> list[dict]:
    """Fly one episode per entry of `tasks` (i32[B]) with act(key, obs, mode) -> actions, for
    each mode in range(modes) on the same tasks and keys (one compile for all modes, since the
    mode is data); per mode the mean return, success, collision and out-of-bounds rates of those
    first episodes (later ones ignored)."""

    def run(env, tasks, key, mode):
        key_reset, key_run = jax.random.split(key)
        state = jax.vmap(env.reset_to)(tasks, jax.random.split(key_reset, tasks.shape[0]))

        def body(carry, step_key):
            state, active, total, outcome = carry
            state = jax.vmap(env.step)(state, act(step_key, state.obs, mode))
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

    each_mode = jax.vmap(run, in_axes=(None, None, None, 0))
    total, outcome = jax.jit(each_mode)(env, tasks, key, jnp.arange(modes))
    return [
        {
            "episode_return": float(jnp.mean(total[m])),
            **{f"{name}_rate": float(jnp.mean(value[m])) for name, value in outcome.items()},
            "episodes": int(tasks.shape[0]),
        }
        for m in range(modes)
    ]


def compare_with_random(
    env: AerialObjectNav, policy: Callable, episodes: int, key: jax.Array
) -> dict[str, dict]:
    """`score_episodes` of the `ACTORS`: random actions and `policy` (obs -> (logits, value)),
    sampled and greedy, over `episodes` episodes of every task of `env`, each on the same tasks
    and keys."""
    tasks = jnp.tile(jnp.arange(env.num_tasks, dtype=jnp.int32), episodes)

    def act(k, obs, mode):
        logits = policy(obs)[0]
        uniform = jax.random.randint(k, (tasks.shape[0],), 0, env.action_size)
        choices = jnp.stack([uniform, losses.sample(k, logits), jnp.argmax(logits, axis=-1)])
        return choices[mode]

    scores = score_episodes(env, act, tasks, key, env.config.max_steps, len(ACTORS))
    return dict(zip(ACTORS, scores, strict=True))


def format_scores(scores: dict[str, dict]) -> str:
    """`compare_with_random`'s scores as a small text table."""
    lines = [f"{'policy':20} {'return':>9} {'success':>8} {'collision':>9} {'out':>6}"]
    for name, s in scores.items():
        lines.append(
            f"{name:20} {s['episode_return']:9.2f} {s['success_rate']:8.3f} "
            f"{s['collision_rate']:9.3f} {s['out_of_bounds_rate']:6.3f}"
        )
    return "\n".join(lines)
