"""Evaluation episodes: each task of a split flown once by a method, batched in one `lax.scan`.

The runner follows the paper's evaluation (facts file, "Metrics"): no stop action and no
proximity termination — an episode ends when the target grounding module accepts a target
estimate (then the UAV flies straight to it and the estimate is scored), on a collision or on
leaving the map, or after `max_steps` decisions. Grounding modes:

    "detector"         the paper's module: `agent.grounding.detect` on every new frame.
    "attraction-peak"  the "w/o TG" ablation: no detector; the estimate is the centre of the
                       attraction map's highest voxel, taken once its score reaches
                       `peak_trigger`, or at the last decision if it never does.
    "none"             nothing is ever grounded (pure exploration; SR is 0 by definition).

A method is `act(key, state) -> i32[B]` on the batched env state; `policy_actor` and
`baseline_actor` adapt a trained policy and an `apex_jax.baselines` rule. Flights to an estimate
are straight lines checked against the scene: the UAV stops at the last clear sample before a
blocked one (the estimate lies on an object's surface, so the flight usually ends just short of
it). Step latency is measured apart from the batched run: the wall-clock time of one decision
for one env (the method's `act`; the obstacle update runs inside the simulator's step).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from apex_jax.agent.grounding import DEFAULT_DETECTOR, DetectorParams, detect
from apex_jax.baselines import attraction_peak
from apex_jax.env import AerialObjectNav, EnvConfig
from apex_jax.geometry import make_pose
from apex_jax.metrics import EpisodeRecord, is_success
from apex_jax.ppo import losses

GROUNDING = ("detector", "attraction-peak", "none")
Act = Callable[[jax.Array, State], jax.Array]


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """max_steps: decisions per episode (200, APEX's evaluation). grounding: see the module
    docstring. detector: the simulated GD's thresholds. peak_trigger: attraction score at which
    the "w/o TG" rule commits to the map's peak (0.9, the authors' key-object score).
    flight_samples: samples of the straight flight to an estimate, checked against the scene.
    score_noise: standard deviation of the noise on the simulated CAP scores (0.1: a VLM's
    relevance scores are not exact, so the attraction peak is not always the target)."""

    max_steps: int = 200
    grounding: str = "detector"
    detector: DetectorParams = DEFAULT_DETECTOR
    peak_trigger: float = 0.9
    flight_samples: int = 128
    score_noise: float = 0.1

    def __post_init__(self):
        if self.grounding not in GROUNDING:
            raise ValueError(f"grounding must be one of {GROUNDING}, got {self.grounding!r}")
        if self.max_steps < 1 or self.flight_samples < 2:
            raise ValueError("max_steps must be >= 1 and flight_samples >= 2")


def eval_env_config(config: EvalConfig, base: EnvConfig = EnvConfig()) -> EnvConfig:
    """`base` set up for evaluation: online attraction (simulated CAP + SEG, with the config's
    score noise), frames exposed to the grounding module, no proximity termination, and one
    spare step so that the runner, not the env's truncation, ends episodes at max_steps
    decisions (the last frame keeps its maps)."""
    return dataclasses.replace(base, attraction="online", expose_frame=True,
                               success_ends_episode=False, max_steps=config.max_steps + 1,
                               score_noise=config.score_noise)


class Rollout(NamedTuple):
    """Per-episode results of `run_episodes` (arrays with leading axis B = tasks)."""

    detected: jax.Array  # bool: the grounding module accepted an estimate
    point: jax.Array  # f32[3]: the accepted estimate (scene frame, m); read it where detected
    position: jax.Array  # f32[3]: where the UAV ended (after any flight to the estimate)
    closest: jax.Array  # f32: the smallest distance to a target instance at any time
    path: jax.Array  # f32: metres flown, the flight to the estimate included
    safe: jax.Array  # f32: metres flown before the first collision
    collided: jax.Array  # bool: ended by a collision
    out_of_bounds: jax.Array  # bool: ended by leaving the map
    steps: jax.Array  # i32: decisions taken
    episode_return: jax.Array  # f32: the env's reward summed over the decisions


def policy_actor(policy: Callable, greedy: bool = False) -> Act:
    """A trained policy (`training.load_policy`'s act: obs -> (logits, value)) as a method:
    the argmax action if greedy, else a sample (as in training)."""

    def act(key, state):
        logits, _ = policy(state.obs)
        return jnp.argmax(logits, axis=-1) if greedy else losses.sample(key, logits)

    return act


def baseline_actor(env: AerialObjectNav, rule: Callable) -> Act:
    """An `apex_jax.baselines` rule act(env, key, state_of_one_env) as a batched method."""

    def act(key, state):
        keys = jax.random.split(key, state.done.shape[0])
        return jax.vmap(rule, in_axes=(None, 0, 0))(env, keys, state)

    return act


def _ground(env: AerialObjectNav, state: State, last: jax.Array, config: EvalConfig):
    """(accept bool[B], estimate f32[B, 3] scene frame) of the grounding module on `state`."""
    nav = state.pipeline_state
    if config.grounding == "detector":
        target = env.arrays.tasks.target[nav.task]
        found = jax.vmap(lambda labels, depth, cls, position, yaw: detect(
            labels, depth, cls, make_pose(position, yaw), env.config.camera, config.detector))(
            state.info["labels"], state.info["depth"], target, nav.position, nav.yaw)
        return found.found, found.point
    if config.grounding == "attraction-peak":
        peak, score = jax.vmap(lambda m: attraction_peak(m, env.config.grid))(nav.maps)
        accept = (score >= config.peak_trigger) | (last & (score > 0))
        return accept, peak + nav.origin
    return jnp.zeros(state.done.shape, bool), nav.position


def _fly(env: AerialObjectNav, task, start, goal, samples: int):
    """Straight flight start -> goal stopping before the first blocked sample: (end point, m)."""
    clear = env.swept_clear(task, start, goal, samples)
    blocked = jnp.argmin(clear)  # first blocked sample (0 if none: then all are clear)
    stop = jnp.where(jnp.all(clear), samples - 1, jnp.maximum(blocked - 1, 0))
    fraction = stop / (samples - 1)
    return start + fraction * (goal - start), fraction * jnp.linalg.norm(goal - start)


def run_episodes(env: AerialObjectNav, act: Act, tasks: jax.Array, key: jax.Array,
                 config: EvalConfig = EvalConfig()) -> tuple[Rollout, jax.Array]:
    """Fly task `tasks[b]` (i32[B], indices into env's split) once per batch entry with `act`.

    env must be built with `eval_env_config(config)`. Pure and jittable (env as an argument:
    `jax.jit(run_episodes, static_argnames=("act", "config"))` with act hashable, or close
    over act and config). Returns the `Rollout` and the trajectories f32[B, max_steps, 3] (the
    UAV's position after each decision; it stays put once the episode is over).
    """
    if not (env.config.expose_frame and not env.config.success_ends_episode
            and env.config.max_steps > config.max_steps):
        raise ValueError("run_episodes needs an env built with eval_env_config(config)")
    key_reset, key_run = jax.random.split(key)
    state = jax.vmap(env.reset_to)(tasks, jax.random.split(key_reset, tasks.shape[0]))
    batch = tasks.shape[0]
    zeros = jnp.zeros(batch)
    start_position = state.pipeline_state.position
    record = Rollout(
        detected=jnp.zeros(batch, bool), point=start_position, position=start_position,
        closest=state.metrics["closest_to_target"], path=zeros, safe=zeros,
        collided=jnp.zeros(batch, bool), out_of_bounds=jnp.zeros(batch, bool),
        steps=jnp.zeros(batch, jnp.int32), episode_return=zeros)
    active = jnp.ones(batch, bool)

    def body(carry, inputs):
        state, record, active = carry
        step_key, index = inputs
        action = act(step_key, state)
        state = jax.vmap(env.step)(state, action)
        done = state.done > 0
        collision = active & (state.info["collision"] > 0)
        position = state.info["position"]
        path = jnp.where(active, state.metrics["path_length"], record.path)
        record = record._replace(
            position=jnp.where(active[:, None], position, record.position),
            closest=jnp.where(active, state.metrics["closest_to_target"], record.closest),
            safe=jnp.where(active, jnp.where(collision, record.path, path), record.safe),
            path=path, collided=record.collided | collision,
            out_of_bounds=record.out_of_bounds | (active & (state.info["out_of_bounds"] > 0)),
            steps=record.steps + active, episode_return=record.episode_return
            + jnp.where(active, state.reward, 0.0))
        accept, estimate = _ground(env, state, index == config.max_steps - 1, config)
        accept = accept & active & ~done
        task = state.pipeline_state.task
        end, flown = jax.vmap(lambda t, p, g: _fly(env, t, p, g, config.flight_samples))(
            task, position, estimate)
        reached = jax.vmap(env.target_distance)(end, task)
        record = record._replace(
            detected=record.detected | accept,
            point=jnp.where(accept[:, None], estimate, record.point),
            position=jnp.where(accept[:, None], end, record.position),
            closest=jnp.where(accept, jnp.minimum(record.closest, reached), record.closest),
            path=record.path + jnp.where(accept, flown, 0.0),
            safe=record.safe + jnp.where(accept, flown, 0.0))
        active = active & ~done & ~accept
        return (state, record, active), record.position

    (_, record, _), trajectory = jax.lax.scan(
        body, (state, record, active),
        (jax.random.split(key_run, config.max_steps), jnp.arange(config.max_steps)))
    return record, jnp.swapaxes(trajectory, 0, 1)


def decision_latency(act: Act, state: State, key: jax.Array, repeats: int = 20) -> float:
    """Median wall-clock seconds of one decision for one env (the first of `state`'s batch),
    jitted, compile excluded."""
    one = jax.tree.map(lambda x: x[:1], state)
    run = jax.jit(act)
    jax.block_until_ready(run(key, one))
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(jax.random.fold_in(key, i), one))
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def to_record(env: AerialObjectNav, tasks, rollout: Rollout, latency_s: float) -> EpisodeRecord:
    """The `metrics.EpisodeRecord` of a rollout of `tasks` (host NumPy). Success is the paper's:
    detected and the estimate within SUCCESS_RADIUS of a target; OSR counts the closest approach
    and, for a correct estimate, the flight to it (success implies oracle success)."""
    tasks = np.asarray(tasks)
    data = jax.tree.map(np.asarray, rollout)
    targets = np.asarray(env.arrays.tasks.targets)[tasks]
    final_point = np.where(data.detected[:, None], data.point, data.position)
    success = is_success(final_point, targets, data.detected)
    oracle = (data.closest <= env.config.success_radius) | success
    return EpisodeRecord(
        success=success, detected=data.detected, final_point=final_point, targets=targets,
        oracle=oracle, path_length=data.path, geodesic=np.asarray(env.arrays.tasks.geodesic)[tasks],
        collided=data.collided, safe_distance=np.minimum(data.safe, data.path),
        steps=data.steps, latency_s=np.full(tasks.shape, latency_s))


# Methods of the paper's Tables 1 and 4: (actions, grounding). "heuristic" is also the paper's
# "w/o RL-AD" ablation; "no-tg" is "w/o TG" (the policy, grounded at the attraction peak).
METHODS = {
    "apex": ("policy", "detector"),
    "random": ("random", "detector"),
    "fbe": ("fbe", "detector"),
    "heuristic": ("heuristic", "detector"),
    "no-tg": ("policy", "attraction-peak"),
}


def method_actor(name: str, env: AerialObjectNav, policy: Callable | None = None,
                 greedy: bool = False) -> tuple[Act, str]:
    """(act, grounding mode) of method `name` (see METHODS); policy: `training.load_policy`'s
    act, needed by the methods that use the trained policy."""
    from apex_jax import baselines

    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choose from {tuple(METHODS)}")
    actions, grounding = METHODS[name]
    if actions == "policy":
        if policy is None:
            raise ValueError(f"method {name!r} needs a trained policy (--checkpoint)")
        return policy_actor(policy, greedy), grounding
    return baseline_actor(env, baselines.make(actions)), grounding


def evaluate(env: AerialObjectNav, act: Act, tasks, key: jax.Array, config: EvalConfig,
             batch_size: int | None = None, on_chunk: Callable[[int], None] | None = None):
    """Run `run_episodes` over `tasks` (host ints) in chunks of `batch_size` (the last one padded,
    so each method compiles once); returns (EpisodeRecord, Rollout and trajectories as NumPy).
    on_chunk(done) is called after each chunk with the number of tasks finished."""
    tasks = np.asarray(tasks, np.int32)
    batch_size = min(batch_size or len(tasks), len(tasks))
    run = jax.jit(lambda env, chunk, key: run_episodes(env, act, chunk, key, config))
    parts, paths = [], []
    for start in range(0, len(tasks), batch_size):
        chunk = tasks[start:start + batch_size]
        padded = np.resize(chunk, batch_size)
        rollout, trajectory = run(env, jnp.asarray(padded), jax.random.fold_in(key, start))
        count = len(chunk)
        parts.append(jax.tree.map(lambda x, n=count: np.asarray(x)[:n], rollout))
        paths.append(np.asarray(trajectory)[:count])
        if on_chunk is not None:
            on_chunk(start + len(chunk))
    rollout = jax.tree.map(lambda *x: np.concatenate(x), *parts)
    first = jax.vmap(env.reset_to)(jnp.asarray(tasks[:1]), jax.random.split(key, 1))
    latency = decision_latency(act, first, key)
    return to_record(env, tasks, rollout, latency), rollout, np.concatenate(paths)
