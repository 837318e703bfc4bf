"""PPO (Schulman et al. 2017) as one pure `train(key)`, shaped like PureJaxRL.

`make_train(config, env, init_fn, apply_fn)` returns a `Learner` whose `train(key) -> (TrainState,
metrics)` runs the whole schedule.
Inside, everything is `lax.scan`: updates over rollouts of `num_steps` vectorised env steps,
then `num_epochs` passes of `num_minibatches` shuffled minibatches. Metrics come back once per
update (means over the rollout), never per step.

Environments follow the brax API (as `apex_jax.sim.env` does): `reset(key) -> State`, `step(state,
action) -> State` with auto-reset inside `step`, `done` = termination or truncation,
`info["truncation"]` and `info["final_obs"]` (the finished episode's last observation). Truncated
steps bootstrap through V(final_obs); terminated ones do not (`losses.gae`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.sharding import Mesh

from apex_jax.ppo import losses, normalize, sharding
from apex_jax.ppo.adam import (
    AdamState,
    adam_init,
    adam_update,
    clip_by_global_norm,
    linear_schedule,
)

__all__ = [
    "EPISODE_OUTCOMES",
    "Learner",
    "make_train",
    "PPOConfig",
    "state_sharding",
    "TrainState",
    "Transition",
    "truncated_values",
]


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters; defaults are the authors' (SB3's) where they apply.

    num_envs: environments stepped in parallel (SB3 ran 4). num_steps: rollout length per env
    per update (SB3: 2048; many envs want short rollouts). num_updates: rollouts per
    train(key), and the LR-annealing horizon (`experiments.training.TrainConfig` sets it to the
    run's total updates). num_epochs: passes over each rollout (10). num_minibatches: minibatches
    per epoch (minibatch = num_envs * num_steps / num_minibatches). lr: Adam learning rate
    (3e-4). anneal_lr: anneal the learning rate linearly to 0 over num_updates. gamma: discount
    (0.99). gae_lambda: GAE lambda (0.95). clip: PPO ratio clip (0.2). value_coef: value-loss
    weight (0.5). entropy_coef: entropy bonus weight (0.0). max_grad_norm: global gradient-norm
    clip (0.5). normalize_obs / normalize_reward: SB3 VecNormalize-style running normalisation
    (clip 10), as APEX trained; observation statistics are merged after each rollout.
    """

    num_envs: int = 64
    num_steps: int = 64
    num_updates: int = 10
    num_epochs: int = 10
    num_minibatches: int = 8
    lr: float = 3e-4
    anneal_lr: bool = False
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    value_coef: float = 0.5
    entropy_coef: float = 0.0
    max_grad_norm: float = 0.5
    normalize_obs: bool = True
    normalize_reward: bool = True

    def __post_init__(self):
        for name in ("num_envs", "num_steps", "num_updates", "num_epochs", "num_minibatches"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            raise ValueError(
                f"num_envs * num_steps ({self.num_envs * self.num_steps}) must be divisible by "
                f"num_minibatches ({self.num_minibatches})"
            )
        for name, low, high in (
            ("lr", 0.0, 1.0),
            ("gamma", 0.0, 1.0),
            ("gae_lambda", 0.0, 1.0),
            ("clip", 0.0, None),
            ("max_grad_norm", 0.0, None),
        ):
            value = getattr(self, name)
            if not (value > low and (high is None or value <= high)):
                bound = f"in ({low:g}, {high:g}]" if high is not None else f"> {low:g}"
                raise ValueError(f"{name} must be {bound}, got {value!r}")
        for name in ("value_coef", "entropy_coef"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")


# Per-episode flags of `info` that are reported as rates over the episodes finished per update.
EPISODE_OUTCOMES = ("success", "collision", "out_of_bounds", "truncation")


class TrainState(NamedTuple):
    """Everything `train` carries between updates (a pytree: checkpoint it as is)."""

    params: Any
    opt: AdamState
    env_state: Any
    episode_return: jax.Array  # f32[num_envs]: return so far of each running episode
    episode_length: jax.Array  # f32[num_envs]: steps so far of each running episode
    obs_stats: normalize.RunningStats  # observation normaliser
    reward_scaler: normalize.RewardScaler  # reward normaliser
    key: jax.Array
    update: jax.Array  # i32[]: updates done


def state_sharding(state: TrainState, mesh: Mesh) -> TrainState:
    """The shardings of a `TrainState` over `mesh` (`sharding`): the env states, episode
    counters and the reward normaliser's per-env returns split along their env axis, everything
    else replicated. `jax.device_put(state, state_sharding(state, mesh))` places a state (a
    loaded checkpoint, on any number of devices before) on the mesh."""
    whole, split = sharding.replicated(mesh), sharding.sharded_envs(mesh)
    placed = jax.tree.map(lambda _: whole, state)
    return placed._replace(
        env_state=jax.tree.map(lambda _: split, state.env_state),
        episode_return=split,
        episode_length=split,
        reward_scaler=placed.reward_scaler._replace(discounted=split),
    )


def truncated_values(
    apply_fn: Callable, params, final_obs, truncated: jax.Array, capacity: int
) -> jax.Array:
    """V(final_obs) f32[N] of the envs whose episode was truncated this step, 0 elsewhere.

    Only truncated steps bootstrap through the finished episode's last observation (`losses.gae`:
    terminations do not), and few envs hit `max_steps` on the same step, so the critic runs on a
    fixed-size gather of `capacity` of them; on a step where more truncate (synchronised envs),
    it runs on all N. final_obs: pytree of [N, ...] arrays as `apply_fn(params, obs) -> (logits,
    value)` takes them; truncated: [N] bool or 0/1.
    """
    is_truncated = jnp.asarray(truncated) > 0
    num_envs = is_truncated.shape[0]

    def some():
        # Fill slots repeat env 0; the scatter then writes V(final_obs[0]) to it several times.
        index = jnp.nonzero(is_truncated, size=capacity, fill_value=0)[0]
        _, value = apply_fn(params, jax.tree.map(lambda x: x[index], final_obs))
        return jnp.zeros(num_envs, value.dtype).at[index].set(value)

    def every():
        return apply_fn(params, final_obs)[1]

    values = (
        every()
        if capacity >= num_envs
        else jax.lax.cond(jnp.sum(is_truncated) <= capacity, some, every)
    )
    return jnp.where(is_truncated, values, 0.0)


class Transition(NamedTuple):
    obs: Any
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    next_value: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array


class Learner(NamedTuple):
    """`make_train`'s pure, jittable functions. init(key) -> TrainState; update_many(state,
    num_updates) -> (state, metrics per update); train(key) = update_many(init(key),
    config.num_updates)."""

    init: Callable
    update_many: Callable
    train: Callable


def make_train(
    config: PPOConfig, env, init_fn: Callable, apply_fn: Callable, mesh: Mesh | None = None
) -> Learner:
    """The learner for `env` (a brax-style env; see module docstring): a `Learner`.

    init_fn(key) -> params; apply_fn(params, obs) -> (logits f32[B, A], value f32[B]) on a batch.
    mesh: None (one device), or a 1-D mesh (`sharding.device_mesh`) the environments are split
    over, one global batch: the same update as on one device, up to reduction order
    (`sharding`); num_envs must divide by its size.
    """
    if mesh is not None:
        sharding.check_envs(config.num_envs, mesh)
    reset_envs = sharding.per_env(env.reset, mesh)
    step_envs = sharding.per_env(env.step, mesh)

    def placed(state: TrainState) -> TrainState:
        if mesh is None:
            return state
        return jax.lax.with_sharding_constraint(state, state_sharding(state, mesh))

    batch = config.num_envs * config.num_steps
    minibatch = batch // config.num_minibatches
    total = max(config.num_updates * config.num_epochs * config.num_minibatches, 1)
    truncation_capacity = max(config.num_envs // 8, 1)

    learning_rate = linear_schedule(config.lr, total) if config.anneal_lr else config.lr

    def init(key) -> TrainState:
        key_params, key_env, key_next = jax.random.split(key, 3)
        params = init_fn(key_params)
        env_state = reset_envs(jax.random.split(key_env, config.num_envs))
        obs_stats = normalize.stats_init(jax.tree.map(lambda x: x[0], env_state.obs))
        zeros = jnp.zeros(config.num_envs)
        return placed(
            TrainState(
                params,
                adam_init(params),
                env_state,
                zeros,
                zeros,
                obs_stats,
                normalize.scaler_init(config.num_envs),
                key_next,
                jnp.zeros((), jnp.int32),
            )
        )

    def prepare(obs_stats, obs):
        return normalize.normalize(obs_stats, obs) if config.normalize_obs else obs

    def env_step(carry, key):
        # The policy's output on the current observation comes from the previous step's
        # forward pass on the next observation; V(final_obs) is needed for truncations only.
        params, obs_stats, env_state, (logits, value), episode_return, episode_length, scaler = (
            carry
        )
        action = losses.sample(key, logits)
        next_state = step_envs(env_state, action)
        truncated = next_state.info["truncation"]
        done = next_state.done
        # Normalised after the gather: only the envs whose value is needed are touched.
        final_value = truncated_values(
            lambda p, obs: apply_fn(p, prepare(obs_stats, obs)),
            params,
            next_state.info["final_obs"],
            truncated,
            truncation_capacity,
        )
        next_output = apply_fn(params, prepare(obs_stats, next_state.obs))
        next_value = jnp.where(truncated > 0, final_value, next_output[1])
        reward = next_state.reward
        if config.normalize_reward:
            scaler, reward = normalize.scale_rewards(scaler, reward, done, config.gamma)
        transition = Transition(
            env_state.obs,
            action,
            losses.log_prob(logits, action),
            value,
            next_value,
            reward,
            done * (1.0 - truncated),
            truncated,
        )
        episode_return = episode_return + next_state.reward
        episode_length = episode_length + 1.0
        outcomes = {
            name: jnp.sum(next_state.info[name] * done)
            for name in EPISODE_OUTCOMES
            if name in next_state.info
        }
        finished = (
            jnp.sum(done),
            jnp.sum(episode_return * done),
            jnp.sum(episode_length * done),
            outcomes,
            next_state.metrics,
        )
        episode_return = episode_return * (1.0 - done)
        episode_length = episode_length * (1.0 - done)
        carry = (params, obs_stats, next_state, next_output, episode_return, episode_length, scaler)
        return carry, (transition, finished)

    def loss_fn(params, data: Transition, advantages, returns):
        logits, values = apply_fn(params, data.obs)  # obs stored already normalised
        return losses.ppo_loss(
            logits,
            values,
            data.action,
            data.log_prob,
            data.value,
            advantages,
            returns,
            clip=config.clip,
            value_coef=config.value_coef,
            entropy_coef=config.entropy_coef,
        )

    def minibatch_step(carry, data):
        params, opt = carry
        transitions, advantages, returns = data
        grads, metrics = jax.grad(loss_fn, has_aux=True)(params, transitions, advantages, returns)
        grads, grad_norm = clip_by_global_norm(grads, config.max_grad_norm)
        params, opt = adam_update(grads, opt, params, learning_rate)
        return (params, opt), {**metrics, "grad_norm": grad_norm}

    def update_step(state: TrainState, _):
        key, key_roll, key_shuffle = jax.random.split(state.key, 3)
        first_output = apply_fn(state.params, prepare(state.obs_stats, state.env_state.obs))
        carry = (
            state.params,
            state.obs_stats,
            state.env_state,
            first_output,
            state.episode_return,
            state.episode_length,
            state.reward_scaler,
        )
        (params, _, env_state, _, episode_return, episode_length, scaler), (traj, finished) = (
            jax.lax.scan(env_step, carry, jax.random.split(key_roll, config.num_steps))
        )
        raw_obs = traj.obs
        traj = traj._replace(obs=prepare(state.obs_stats, raw_obs))
        advantages, returns = losses.gae(
            traj.reward,
            traj.value,
            traj.next_value,
            traj.terminated,
            traj.truncated,
            config.gamma,
            config.gae_lambda,
        )

        def epoch(carry, epoch_key):
            order = jax.random.permutation(epoch_key, batch)

            def split(x):
                flat = x.reshape((batch, *x.shape[2:]))[order]
                return flat.reshape((config.num_minibatches, minibatch, *x.shape[2:]))

            data = jax.tree.map(split, (traj, advantages, returns))
            return jax.lax.scan(minibatch_step, carry, data)

        (params, opt), learn = jax.lax.scan(
            epoch, (params, state.opt), jax.random.split(key_shuffle, config.num_epochs)
        )
        count, return_sum, length_sum, outcomes, env_metrics = finished
        episodes = jnp.sum(count)
        per_episode = lambda total: jnp.sum(total) / jnp.maximum(episodes, 1.0)  # noqa: E731
        metrics = {
            "episodes": episodes,
            "episode_return": per_episode(return_sum),
            "episode_length": per_episode(length_sum),
            **{f"{name}_rate": per_episode(total) for name, total in outcomes.items()},
            "reward": jnp.mean(traj.reward),
            **{name: jnp.mean(v) for name, v in learn.items()},
            **{f"env/{name}": jnp.mean(v) for name, v in env_metrics.items()},
        }
        obs_stats = (
            normalize.stats_update(state.obs_stats, raw_obs, axes=2)
            if config.normalize_obs
            else state.obs_stats
        )
        new_state = TrainState(
            params,
            opt,
            env_state,
            episode_return,
            episode_length,
            obs_stats,
            scaler,
            key,
            state.update + 1,
        )
        return placed(new_state), metrics

    def update_many(state: TrainState, num_updates: int):
        return jax.lax.scan(update_step, state, None, length=num_updates)

    def train(key):
        return update_many(init(key), config.num_updates)

    return Learner(init, update_many, train)
