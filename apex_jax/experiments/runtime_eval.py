"""One task of the suite flown by the agent runtime (`agent.runtime`) in the simulator, scored
as `eval.py` scores its episodes: the shared part of `python -m apex_jax.cli.run` and
`benchmarks/async_bench.py`."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.agent.perception import Frame, Goal, Latency, OraclePerception
from apex_jax.agent.runtime import Episode, Runtime, RuntimeConfig
from apex_jax.agent.world import FlightModel, SimWorld
from apex_jax.core.maps import MapState
from apex_jax.experiments import evaluation
from apex_jax.sim.env import AerialObjectNav
from apex_jax.sim.perception.detector import suite_detector
from apex_jax.sim.splits import Split

__all__ = ["fly_task"]


def fly_task(
    env: AerialObjectNav,
    data: Split,
    task: int,
    policy: Callable,
    config: evaluation.EvalConfig,
    runtime: RuntimeConfig,
    latency: Latency = Latency(),
    clock: float = 1.0,
    log: Callable[[str], None] | None = None,
    on_decision: Callable[[Frame, MapState], None] | None = None,
) -> tuple[dict, Episode]:
    """Fly task `task` of `data`'s split (env: its evaluation env, `eval_env_config(config)`)
    with `runtime.mode` and the oracle backend at `latency` (modelled seconds), every
    modelled second taking `clock` wall seconds (flights and model calls alike). Perception
    noise and sampled actions draw from runtime.seed. log, on_decision: the `Runtime`'s.

    Returns (the episode's row in eval.py's episodes.jsonl format, method "runtime-<mode>",
    with latency_s the modelled step latency (the wall one for clock 0); the runtime's
    `Episode`)."""
    tasks = env.arrays.tasks
    goal = Goal(
        data.dataset.descriptions(data.name)[task], int(tasks.target[task]), int(tasks.colour[task])
    )
    scaled = Latency(
        clock * latency.describe_s, clock * latency.segment_s, clock * latency.detect_s
    )
    perception = OraclePerception(
        np.asarray(env.arrays.colours[int(tasks.scene[task])]),
        env.config.num_masks,
        env.config.perception,
        suite_detector(config.detector, env.task_config.confirm_box),
        scaled,
        seed=runtime.seed,
    )
    key = jax.random.PRNGKey(runtime.seed)
    world = SimWorld(env, task, key, FlightModel(clock=clock), config.flight_samples)
    episode = Runtime(world, perception, policy, goal, env.config, runtime, log, on_decision).run()
    point = episode.point if episode.point is not None else episode.position
    rollout = evaluation.Rollout(
        *(
            jnp.asarray([value])
            for value in (
                episode.detected,
                point,
                episode.position,
                world.closest,
                episode.path,
                episode.safe,
                episode.collided,
                episode.out_of_bounds,
                episode.steps,
                world.episode_return,
            )
        )
    )
    latency_s = episode.step_latency_s() / clock if clock > 0 else episode.step_latency_s()
    record = evaluation.to_record(env, jnp.asarray([task]), rollout, latency_s)
    seen = np.asarray(tasks.seen)[[task]]
    method = f"runtime-{runtime.mode}"
    return evaluation.episode_rows(method, runtime.seed, [task], record, rollout, seen)[0], episode
