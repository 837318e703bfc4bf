"""Evaluation episodes: each task of a split flown once by a method, batched in one `lax.scan`.

The runner follows the paper's evaluation (and the authors' code): no proximity termination — an
episode ends when the target grounding module accepts a target estimate (then the UAV flies
straight to it and the estimate is scored), when the method stops (an estimate at its own
position), on a collision or on leaving the map, or after `max_steps` decisions. The grounding
module also sees the first frame, before any decision. Grounding modes:

    "detector"         the paper's module: `sim.perception.detector.detect` (the simulated GD
                       with its error model) on every new frame, the reset frame included.
    "attraction-peak"  the "w/o TG" ablation: no detector; the estimate is the centre of the
                       attraction map's highest voxel, taken once its score reaches
                       `peak_trigger`, or at the last decision if it never does.
    "none"             nothing is grounded; only a method's STOP declares an estimate.

A method flies an actor (`agent.actors.Act`, `act(key, state) -> i32[B]` on the batched env
state: an action id of the env, `STOP` or `HOLD`); `agent.methods` registers the methods, each
with its actor and grounding mode. Flights to an estimate are straight lines checked against
the scene: the UAV stops at the last clear sample before a blocked one (the estimate lies on an
object's surface, so the flight usually ends just short of it). Success, NE, OSR and SPL refer
to the task's goal instance only: an estimate at a distractor of its category is a failure.
Step latency is measured apart from the batched run: the wall-clock time of one decision for
one env.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from apex_jax.agent.actors import HOLD, STOP, Act, stop_action
from apex_jax.agent.baselines import attraction_peak
from apex_jax.agent.methods import GROUNDING
from apex_jax.agent.policy import PolicyConfig
from apex_jax.core.checks import check_choice
from apex_jax.core.geometry import DETECTOR_CAMERA, EVAL_CAMERA, Camera, make_pose
from apex_jax.experiments.metrics import EpisodeRecord, episode_values, is_success
from apex_jax.sim.brax_api import State
from apex_jax.sim.env import AerialObjectNav, EnvConfig, NavState
from apex_jax.sim.geodesic import SUCCESS_RADIUS
from apex_jax.sim.motion import ACTION_SETS
from apex_jax.sim.perception.detector import (
    DEFAULT_DETECTOR,
    DetectorParams,
    detect,
    suite_detector,
)

__all__ = [
    "PROTOCOLS",
    "decision_latency",
    "episode_rows",
    "eval_env_config",
    "EvalConfig",
    "evaluate",
    "policy_env",
    "read_episode_rows",
    "record_from_rows",
    "Rollout",
    "run_episodes",
    "step_episodes",
    "task_batches",
    "to_record",
]


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """max_steps: decisions per episode (200, APEX's evaluation). grounding: see the module
    docstring. detector: the simulated GD's thresholds and error model (raised to the suite's
    box rule, `TaskConfig.confirm_box`, by `sim.perception.detector.suite_detector`).
    peak_trigger: attraction score at which the "w/o TG" rule commits to the map's peak (0.9,
    the authors' key-object score). flight_samples: samples of the straight flight to an
    estimate, checked against the scene. camera: the mapping frame (APEX evaluates on 256 x 256
    depth); detector_camera: the frame grounding reads (512 x 512), None for the mapping frame.
    action_set, success_radius: the env's ("apex" and 10 m, APEX's protocol;
    `PROTOCOLS["uav-on"]`: UAV-ON's action set with its stop action, 20 m, 150 decisions)."""

    max_steps: int = 200
    grounding: str = "detector"
    detector: DetectorParams = DEFAULT_DETECTOR
    peak_trigger: float = 0.9
    flight_samples: int = 128
    camera: Camera = EVAL_CAMERA
    detector_camera: Camera | None = DETECTOR_CAMERA
    action_set: str = "apex"
    success_radius: float = SUCCESS_RADIUS

    def __post_init__(self):
        if self.grounding not in GROUNDING:
            raise ValueError(f"grounding must be one of {GROUNDING}, got {self.grounding!r}")
        if self.max_steps < 1 or self.flight_samples < 2:
            raise ValueError("max_steps must be >= 1 and flight_samples >= 2")
        check_choice("action_set", self.action_set, ACTION_SETS)


PROTOCOLS: dict[str, dict] = {
    "apex": {"max_steps": 200, "action_set": "apex", "success_radius": SUCCESS_RADIUS},
    "uav-on": {"max_steps": 150, "action_set": "uav-on", "success_radius": 20.0},
}
"""`EvalConfig` fields of each evaluation protocol: APEX's (the default: 200 decisions of its six
actions, success within 10 m), and UAV-ON's (150 decisions of its fixed-mode actions, 5 m / 2 m
/ 15 degrees with a stop action, success within 20 m; a collision ends the episode in both), so
that a number can sit beside UAV-ON's published table. The task's certified route is made of
APEX actions: the oracle flies only under APEX's protocol."""


def eval_env_config(config: EvalConfig, base: EnvConfig = EnvConfig()) -> EnvConfig:
    """`base` set up for evaluation: the evaluation cameras, online attraction (simulated CAP +
    SEG with base's perception error model), frames exposed to the grounding module, no
    proximity termination, and one spare step so that the runner, not the env's truncation, ends
    episodes at max_steps decisions (the last frame keeps its maps). The self-state's step input
    keeps base's step_scale, and the observation mode base's observation and image_side (a
    policy trained on "images" is evaluated on them, pooled from the evaluation frame), so the
    policy reads them as in training (`policy_env` sets the mode from a saved policy)."""
    return dataclasses.replace(
        base,
        action_set=config.action_set,
        success_radius=config.success_radius,
        camera=config.camera,
        detector_camera=config.detector_camera,
        attraction="online",
        expose_frame=True,
        success_ends_episode=False,
        max_steps=config.max_steps + 1,
    )


class Rollout(NamedTuple):
    """Per-episode results of `run_episodes` (arrays with leading axis B = tasks)."""

    detected: jax.Array  # bool: an estimate was declared (grounding accepted one, or STOP)
    point: jax.Array  # f32[3]: the declared estimate (scene frame, m); read it where detected
    position: jax.Array  # f32[3]: where the UAV ended (after any flight to the estimate)
    closest: jax.Array  # f32: the smallest distance to the goal instance at any time
    path: jax.Array  # f32: metres flown, the flight to the estimate included
    safe: jax.Array  # f32: metres flown before the first collision
    collided: jax.Array  # bool: ended by a collision
    out_of_bounds: jax.Array  # bool: ended by leaving the map
    steps: jax.Array  # i32: decisions taken
    episode_return: jax.Array  # f32: the env's reward summed over the decisions


def policy_env(env: AerialObjectNav, policy: PolicyConfig) -> AerialObjectNav:
    """`env` in the observation mode that `policy` reads (`AerialObjectNav.with_config`, no
    arrays copied): "images" of its image side for an image policy, else "maps". A policy of
    another action set than env's (e.g. APEX's six under UAV-ON's protocol) is a ValueError."""
    if policy.num_actions != env.action_size:
        raise ValueError(
            f"the policy chooses among {policy.num_actions} actions, the env's "
            f"{env.config.action_set!r} action set has {env.action_size}: train it on that set"
        )
    if policy.image_shape is None:
        return env.with_config(observation="maps")
    return env.with_config(observation="images", image_side=policy.image_shape[1])


def _ground(
    env: AerialObjectNav, state: State, last: jax.Array, key: jax.Array, config: EvalConfig
):
    """(accept bool[B], estimate f32[B, 3] scene frame) of the grounding module on `state`."""
    nav: NavState = state.pipeline_state  # pyright: ignore[reportAssignmentType]  # see NavState
    if config.grounding == "detector":
        tasks = env.arrays.tasks
        camera = env.config.detector_camera or env.config.camera
        detector = suite_detector(config.detector, env.task_config.confirm_box)
        keys = jax.random.split(key, nav.task.shape[0])
        found = jax.vmap(
            lambda labels, inst, depth, task, position, yaw, k, ident: detect(
                labels,
                inst,
                depth,
                env.arrays.colours[tasks.scene[task]],
                tasks.target[task],
                tasks.colour[task],
                make_pose(position, yaw),
                camera,
                k,
                detector,
                identity_key=ident,
            )
        )(
            state.info["labels"],
            state.info["instances"],
            state.info["depth"],
            nav.task,
            nav.position,
            nav.yaw,
            keys,
            nav.episode_key,
        )
        return found.found, found.point
    if config.grounding == "attraction-peak":
        peak, score = jax.vmap(lambda m: attraction_peak(m, env.config.grid))(nav.maps)
        accept = (score >= config.peak_trigger) | (last & (score > 0))
        return accept, peak + nav.origin
    return jnp.zeros(state.done.shape, bool), nav.position


def _select(mask: jax.Array, new, old):
    """Per env (leading axis), `new` where mask else `old`, for any pytree."""

    def pick(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)

    return jax.tree.map(pick, new, old)


class _Carry(NamedTuple):
    """The runner's loop state: the batched env state, the rollout so far, which episodes are
    still running, the decision index and the trajectories f32[B, max_steps, 3]."""

    state: State
    record: Rollout
    active: jax.Array
    index: jax.Array
    trajectory: jax.Array


def _declare(env: AerialObjectNav, config: EvalConfig, state, record, active, accept, estimate):
    """Episodes in `accept` end with `estimate`: fly there, score it; returns (record, active)."""
    accept = accept & active
    position = state.pipeline_state.position
    task = state.pipeline_state.task
    end, flown = jax.vmap(lambda t, p, g: env.fly_straight(t, p, g, config.flight_samples))(
        task, position, estimate
    )
    reached = jax.vmap(env.goal_distance)(end, task)
    record = record._replace(
        detected=record.detected | accept,
        point=jnp.where(accept[:, None], estimate, record.point),
        position=jnp.where(accept[:, None], end, record.position),
        closest=jnp.where(accept, jnp.minimum(record.closest, reached), record.closest),
        path=record.path + jnp.where(accept, flown, 0.0),
        safe=record.safe + jnp.where(accept, flown, 0.0),
    )
    return record, active & ~accept


def _begin(
    env: AerialObjectNav, tasks: jax.Array, key: jax.Array, config: EvalConfig
) -> tuple[_Carry, jax.Array]:
    """The episodes of `tasks` reset and grounded on their first frame: (carry, the key of the
    decisions)."""
    if not (
        env.config.expose_frame
        and not env.config.success_ends_episode
        and env.config.max_steps > config.max_steps
    ):
        raise ValueError("run_episodes needs an env built with eval_env_config(config)")
    key_reset, key_first, key_run = jax.random.split(key, 3)
    state = jax.vmap(env.reset_to)(tasks, jax.random.split(key_reset, tasks.shape[0]))
    batch = tasks.shape[0]
    zeros = jnp.zeros(batch)
    nav: NavState = state.pipeline_state  # pyright: ignore[reportAssignmentType]  # see NavState
    record = Rollout(
        detected=jnp.zeros(batch, bool),
        point=nav.position,
        position=nav.position,
        closest=state.metrics["closest_to_target"],
        path=zeros,
        safe=zeros,
        collided=jnp.zeros(batch, bool),
        out_of_bounds=jnp.zeros(batch, bool),
        steps=jnp.zeros(batch, jnp.int32),
        episode_return=zeros,
    )
    # The grounding module reads the reset frame before the first decision.
    accept, estimate = _ground(env, state, jnp.asarray(False), key_first, config)
    record, active = _declare(env, config, state, record, jnp.ones(batch, bool), accept, estimate)
    trajectory = jnp.broadcast_to(record.position[:, None], (batch, config.max_steps, 3))
    return _Carry(state, record, active, jnp.int32(0), trajectory), key_run


def _advance(
    env: AerialObjectNav, act: Act, key_run: jax.Array, config: EvalConfig, carry: _Carry
) -> _Carry:
    """One decision of every running episode: act, move, score, ground."""
    state, record, active, index, trajectory = carry
    stop_id = stop_action(env)
    key_act, key_ground = jax.random.split(jax.random.fold_in(key_run, index))
    action = act(key_act, state)
    if stop_id is not None:  # the action set's own stop ends the episode as STOP does
        action = jnp.where(action == stop_id, STOP, action)
    stop, still = action == STOP, (action == STOP) | (action == HOLD)
    stepped = jax.vmap(env.step)(state, jnp.maximum(action, 0))
    nav: NavState = state.pipeline_state  # pyright: ignore[reportAssignmentType]  # see NavState
    held = dataclasses.replace(state, pipeline_state=nav._replace(steps=nav.steps + 1))
    state = _select(still, held, stepped)
    moving = active & ~still
    done = moving & (state.done > 0)
    collision = moving & (state.info["collision"] > 0)
    position = jnp.where(moving[:, None], state.info["position"], record.position)
    path = jnp.where(moving, state.metrics["path_length"], record.path)
    record = record._replace(
        position=position,
        closest=jnp.where(moving, state.metrics["closest_to_target"], record.closest),
        safe=jnp.where(active, jnp.where(collision, record.path, path), record.safe),
        path=path,
        collided=record.collided | collision,
        out_of_bounds=record.out_of_bounds | (moving & (state.info["out_of_bounds"] > 0)),
        steps=record.steps + active,
        episode_return=record.episode_return + jnp.where(moving, state.reward, 0.0),
    )
    position = state.pipeline_state.position
    record, active = _declare(env, config, state, record, active, stop, position)
    active = active & ~done
    accept, estimate = _ground(env, state, index == config.max_steps - 1, key_ground, config)
    record, active = _declare(env, config, state, record, active, accept, estimate)
    trajectory = jnp.where(
        (jnp.arange(config.max_steps) >= index)[None, :, None],
        record.position[:, None],
        trajectory,
    )
    return _Carry(state, record, active, index + 1, trajectory)


def run_episodes(
    env: AerialObjectNav,
    act: Act,
    tasks: jax.Array,
    key: jax.Array,
    config: EvalConfig = EvalConfig(),
) -> tuple[Rollout, jax.Array]:
    """Fly task `tasks[b]` (i32[B], indices into env's split) once per batch entry with `act`.

    env must be built with `eval_env_config(config)`. Pure and jittable (env and a `Partial` act
    as arguments, config static: `evaluate` does so). Returns the `Rollout` and the trajectories
    f32[B, max_steps, 3] (the UAV's position after each decision; it stays put once the episode
    is over).
    """
    carry = _fly(env, act, tasks, key, config)
    return carry.record, carry.trajectory


def _fly(env: AerialObjectNav, act: Act, tasks: jax.Array, key: jax.Array, config: EvalConfig):
    """`run_episodes`' loop: the last `_Carry`."""
    carry, key_run = _begin(env, tasks, key, config)

    def running(carry: _Carry):
        return jnp.any(carry.active) & (carry.index < config.max_steps)

    # A while loop, not a scan: the batch stops as soon as every episode has ended.
    return jax.lax.while_loop(
        running, lambda carry: _advance(env, act, key_run, config, carry), carry
    )


def _run_and_keep_one(env, act, tasks, key, config: EvalConfig):
    """`run_episodes` and the first episode's last env state (batch of one): a state to time a
    decision on without compiling a reset for it."""
    carry = _fly(env, act, tasks, key, config)
    return carry.record, carry.trajectory, jax.tree.map(lambda x: x[:1], carry.state)


_begin_jit = jax.jit(_begin, static_argnames=("config",))
_advance_jit = jax.jit(_advance, static_argnames=("config",))


def step_episodes(
    env: AerialObjectNav, act: Act, tasks: jax.Array, key: jax.Array, config: EvalConfig
) -> Iterator[tuple[State, Rollout, jax.Array]]:
    """The episodes of `run_episodes(env, act, tasks, key, config)` decision by decision: the
    same keys and steps, so the same outcomes, one jitted decision per iteration (a `Partial`
    act). Yields (env state, rollout so far, active bool[B]: episodes still running) after the
    reset frame's grounding, then after each decision until every episode has ended or
    max_steps decisions are taken. An episode ended by a move (collision, leaving the map) has
    an env state that has already reset to another task: read its end in the rollout."""
    act = act if isinstance(act, Partial) else Partial(act)
    carry, key_run = _begin_jit(env, jnp.asarray(tasks, jnp.int32), key, config)
    yield carry.state, carry.record, carry.active
    while bool(jnp.any(carry.active)) and int(carry.index) < config.max_steps:
        carry = _advance_jit(env, act, key_run, carry=carry, config=config)
        yield carry.state, carry.record, carry.active


_act_jit = jax.jit(lambda act, key, state: act(key, state))
"""Compiled once per network: the act (a `Partial`) is an argument, so another seed's policy
reuses it."""


def decision_latency(act: Act, state: State, key: jax.Array, repeats: int = 20) -> float:
    """Median wall-clock seconds of one decision for one env (the first of `state`'s batch),
    jitted, compile excluded."""
    act = act if isinstance(act, Partial) else Partial(act)
    one = jax.tree.map(lambda x: x[:1], state)
    jax.block_until_ready(_act_jit(act, key, one))
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(_act_jit(act, jax.random.fold_in(key, i), one))
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def to_record(env: AerialObjectNav, tasks, rollout: Rollout, latency_s: float) -> EpisodeRecord:
    """The `EpisodeRecord` of a rollout of `tasks` (host NumPy). Success is the paper's:
    an estimate declared within the env's success radius of the goal instance; OSR counts the
    closest approach to the goal and, for a correct estimate, the flight to it (success implies
    oracle success)."""
    tasks = np.asarray(tasks)
    data = jax.tree.map(np.asarray, rollout)
    goal = np.asarray(env.arrays.tasks.goal)[tasks][:, None]
    radius = env.config.success_radius
    final_point = np.where(data.detected[:, None], data.point, data.position)
    success = is_success(final_point, goal, data.detected, radius)
    oracle = (data.closest <= radius) | success
    return EpisodeRecord(
        success=success,
        detected=data.detected,
        final_point=final_point,
        targets=goal,
        oracle=oracle,
        path_length=data.path,
        geodesic=np.asarray(env.arrays.tasks.geodesic)[tasks],
        collided=data.collided,
        safe_distance=np.minimum(data.safe, data.path),
        steps=data.steps,
        latency_s=np.full(tasks.shape, latency_s),
    )


_run_jit = jax.jit(_run_and_keep_one, static_argnames=("config",))


def task_batches(
    tasks, key: jax.Array, batch_size: int | None = None
) -> Iterator[tuple[np.ndarray, np.ndarray, jax.Array]]:
    """The batches `evaluate` flies `tasks` (host ints) in: yields (chunk i32[n], the chunk
    padded to batch_size by repeating it, the chunk's key) in order, batch_size at most
    len(tasks) (None: one batch)."""
    tasks = np.asarray(tasks, np.int32)
    batch_size = min(batch_size or len(tasks), len(tasks))
    for start in range(0, len(tasks), batch_size):
        chunk = tasks[start : start + batch_size]
        yield chunk, np.resize(chunk, batch_size), jax.random.fold_in(key, start)


def evaluate(
    env: AerialObjectNav,
    act: Act,
    tasks,
    key: jax.Array,
    config: EvalConfig,
    batch_size: int | None = None,
    on_chunk: Callable[[int], None] | None = None,
):
    """Run `run_episodes` over `tasks` (host ints) in chunks of `batch_size` (`task_batches`:
    the last one padded, so each method compiles once; a `Partial` act with array leaves, e.g.
    `agent.actors`' `policy_actor`, is an argument of the compiled runner, so another policy of
    the same network reuses it); returns (EpisodeRecord, Rollout and trajectories as NumPy).
    on_chunk(done) is called after each chunk with the number of tasks finished."""
    tasks = np.asarray(tasks, np.int32)
    act = act if isinstance(act, Partial) else Partial(act)
    parts, paths = [], []
    for chunk, padded, chunk_key in task_batches(tasks, key, batch_size):
        rollout, trajectory, last = _run_jit(env, act, jnp.asarray(padded), chunk_key, config)
        count = len(chunk)
        parts.append(jax.tree.map(lambda x, n=count: np.asarray(x)[:n], rollout))
        paths.append(np.asarray(trajectory)[:count])
        if on_chunk is not None:
            on_chunk(sum(len(path) for path in paths))
    rollout = jax.tree.map(lambda *x: np.concatenate(x), *parts)
    latency = decision_latency(act, last, key)  # on a state of the env's batch of one
    return to_record(env, tasks, rollout, latency), rollout, np.concatenate(paths)


def read_episode_rows(path: Path) -> list[dict]:
    """The rows of an episodes.jsonl (`episode_rows`' format, one JSON object a line); a line
    that is no episode row (no method, seed and task) is a ValueError naming the file and
    line."""
    rows = []
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        try:
            row = json.loads(line)
            if not isinstance(row, dict) or not {"method", "seed", "task"} <= row.keys():
                raise ValueError("no method, seed and task")
        except ValueError as error:  # also a JSONDecodeError
            raise ValueError(f"{path}: line {number} is not an episode row ({error})") from None
        rows.append(row)
    return rows


def episode_rows(method: str, seed: int, tasks, record: EpisodeRecord, rollout, seen) -> list:
    """JSON-ready per-episode rows of one method and seed (eval.py's episodes.jsonl, also the
    agent runtime's episode log): `seen` bool per task, `rollout` for out_of_bounds."""
    values = episode_values(record)
    return [
        {
            "method": method,
            "seed": seed,
            "task": int(task),
            "seen": bool(seen[i]),
            "success": bool(record.success[i]),
            "detected": bool(record.detected[i]),
            "oracle": bool(record.oracle[i]),
            "ne_m": float(values["NE"][i]),
            "spl": float(values["SPL"][i]) / 100.0,
            "path_m": float(record.path_length[i]),
            "geodesic_m": float(record.geodesic[i]),
            "collided": bool(record.collided[i]),
            "out_of_bounds": bool(rollout.out_of_bounds[i]),
            "safe_distance_m": float(record.safe_distance[i]),
            "steps": int(record.steps[i]),
            "latency_s": float(record.latency_s[i]),
            "final_point": record.final_point[i].tolist(),
        }
        for i, task in enumerate(tasks)
    ]


def record_from_rows(rows: list, goals, tasks) -> EpisodeRecord:
    """The `EpisodeRecord` of one method and seed back from its `episode_rows` (same tasks);
    goals: f32[T, 3], every task's goal in the split (`AerialObjectNav.arrays.tasks.goal`)."""
    by_task = {row["task"]: row for row in rows}
    rows = [by_task[int(task)] for task in tasks]

    def column(name, dtype):
        return np.array([row[name] for row in rows], dtype)

    return EpisodeRecord(
        success=column("success", bool),
        detected=column("detected", bool),
        final_point=column("final_point", np.float64),
        targets=np.asarray(goals)[tasks][:, None],
        oracle=column("oracle", bool),
        path_length=column("path_m", np.float64),
        geodesic=column("geodesic_m", np.float64),
        collided=column("collided", bool),
        safe_distance=column("safe_distance_m", np.float64),
        steps=column("steps", np.int64),
        latency_s=column("latency_s", np.float64),
    )
