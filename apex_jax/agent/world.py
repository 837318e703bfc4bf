"""The world protocol of the APEX agent: what the UAV sees, and its moves taking flight time.

`World` is what the runtime (`agent.runtime`) flies: `observe()` returns the newest frames
(the mapping camera's and the grounding camera's), `act(action)` performs one discrete action
and returns when the move is done, `fly_to(point)` flies straight to a grounded target. A real
UAV implements it over its autopilot; `SimWorld` implements it over one episode of an
`AerialObjectNav` built for evaluation (`experiments.evaluation.eval_env_config`), with the
env's own moves, collision checks and frames, so that the runtime and `eval.py` fly the same
physics. `FlightModel` says how long moves take (forward 10 m at 3 m/s, turns at 45 deg/s,
climbs at 3 m/s); its `clock` scales the waiting so that tests run fast.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable
from typing import NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.agent.perception import Frame
from apex_jax.core.checks import check_fields
from apex_jax.sim.env import AerialObjectNav, NavState
from apex_jax.sim.motion import ACTION_SETS
from apex_jax.sim.picture import frame_rgb

__all__ = ["FlightModel", "Outcome", "SimWorld", "World"]


@dataclasses.dataclass(frozen=True)
class FlightModel:
    """How long a move takes. speed_mps: translation speed, forward and vertical (3 m/s).
    yaw_rate_dps: turn rate (45 deg/s: a 90 deg turn in 2 s). clock: the factor between
    modelled and waited seconds (1: real time; 0.01: a hundred times faster, for tests; 0: no
    waiting)."""

    speed_mps: float = 3.0
    yaw_rate_dps: float = 45.0
    clock: float = 1.0

    def __post_init__(self):
        if not (self.speed_mps > 0 and self.yaw_rate_dps > 0):
            raise ValueError("speed_mps and yaw_rate_dps must be > 0")
        check_fields(self, ("clock",))

    def seconds(self, metres: float, turn_rad: float = 0.0) -> float:
        """Modelled seconds of a move of `metres` and a turn of `turn_rad` (done together)."""
        return max(metres / self.speed_mps, abs(math.degrees(turn_rad)) / self.yaw_rate_dps)


class Outcome(NamedTuple):
    """What a move did. position f32[3] (scene frame, m) and yaw (rad) after it; collided /
    out_of_bounds: it swept through an obstacle / left the map (the episode is over);
    metres: flown; seconds: modelled flight time."""

    position: np.ndarray
    yaw: float
    collided: bool
    out_of_bounds: bool
    metres: float
    seconds: float


@runtime_checkable
class World(Protocol):
    """A UAV and its camera. `observe` must be cheap and callable from any thread; `act` and
    `fly_to` are called by one thread (the action decision module) and block for the move."""

    def observe(self) -> tuple[Frame, Frame]: ...

    def act(self, action: int) -> Outcome: ...

    def fly_to(self, point: np.ndarray) -> Outcome: ...


_step = jax.jit(lambda env, state, action: env.step(state, action))
_reset = jax.jit(lambda env, task, key: env.reset_to(task, key))
_fly = jax.jit(
    lambda env, task, start, goal, samples: env.fly_straight(task, start, goal, samples),
    static_argnames="samples",
)


@jax.jit
def _frames(env: AerialObjectNav, state):
    nav: NavState = state.pipeline_state  # pyright: ignore[reportAssignmentType]  # see NavState
    return env.render_frame(nav, env.config.camera)


class SimWorld:
    """`World` over one episode of task `task` of `env` (built with
    `experiments.evaluation.eval_env_config`: frames exposed, no proximity termination).

    The grounding frame is the env's exposed frame (its detector camera); the mapping frame is
    rendered with env.config.camera at the current pose (what the env maps), or is the same
    frame when the env has no detector camera; both carry
    labels and instances for `perception.OraclePerception`, and an RGB picture
    (`sim.picture.frame_rgb`). key: the episode's reset key (as `run_episodes` draws it).
    flight_samples: samples of the straight flight to a target (`EvalConfig.flight_samples`).
    sleep: time.sleep, or a test's fake.
    """

    def __init__(
        self,
        env: AerialObjectNav,
        task: int,
        key: jax.Array,
        flight: FlightModel = FlightModel(),
        flight_samples: int = 128,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if not env.config.expose_frame:
            raise ValueError("SimWorld needs an env built with eval_env_config (expose_frame)")
        self.env = env
        self.task = int(task)
        self.flight = flight
        self.flight_samples = int(flight_samples)
        self._sleep = sleep
        self._moves = ACTION_SETS[env.config.action_set][1]
        self._colours = np.asarray(env.arrays.colours[env.arrays.tasks.scene[self.task]])
        self._lock = threading.Lock()  # one move at a time
        self._count = 0
        self.finished = False  # a move ended the episode (collision, out of bounds, max_steps)
        state = _reset(env, jnp.int32(self.task), key)
        # What only the simulator knows, for scoring: the closest approach to the goal
        # instance (m) and the env's reward summed over the moves.
        self.closest = float(state.metrics["closest_to_target"])
        self.episode_return = 0.0
        self._set_state(state)
        # Compile the move and the flight now, so that the first action is not timed with it.
        jax.block_until_ready(_step(env, state, jnp.int32(0)))
        position = state.pipeline_state.position
        jax.block_until_ready(_fly(env, jnp.int32(self.task), position, position, flight_samples))

    def _set_state(self, state) -> None:
        nav: NavState = state.pipeline_state  # pyright: ignore[reportAssignmentType]
        position, yaw = np.asarray(nav.position), float(nav.yaw)
        cfg = self.env.config
        info = state.info
        depth, labels, instances = (np.asarray(info[k]) for k in ("depth", "labels", "instances"))
        camera = cfg.detector_camera or cfg.camera
        ground = self._frame(depth, labels, instances, position, yaw, camera)
        mapping = ground  # the env exposes its mapping frame when grounding reads no other
        if cfg.detector_camera is not None:
            depth, labels, instances = (np.asarray(x) for x in _frames(self.env, state))
            mapping = self._frame(depth, labels, instances, position, yaw, cfg.camera)
        self.state = state
        self._frames = (mapping, ground)  # one reference: observers see both or neither
        self._count += 1

    def _frame(self, depth, labels, instances, position, yaw, camera) -> Frame:
        rgb = frame_rgb(labels, instances, self._colours)
        return Frame(rgb, depth, position, yaw, camera, self._count, labels, instances)

    def observe(self) -> tuple[Frame, Frame]:
        """(mapping frame, grounding frame) at the current pose; `Frame.index` counts poses."""
        return self._frames

    def act(self, action: int) -> Outcome:
        """One action of the env's action set: the env's move and collision check, then the
        flight time (scaled by flight.clock) before it returns."""
        with self._lock:
            before = self.state
            state = _step(self.env, before, jnp.int32(action))
            forward, left, up, turn = self._moves[int(action)]
            metres = math.sqrt(forward * forward + left * left + up * up)
            info = state.info
            self._sleep(self.flight.clock * self.flight.seconds(metres, turn))
            position = np.asarray(info["position"])
            self.closest = float(state.metrics["closest_to_target"])
            self.episode_return += float(state.reward)
            ended = bool(state.done > 0)
            yaw = float(before.pipeline_state.yaw if ended else state.pipeline_state.yaw)
            if ended:  # the env has reset to another task: keep the last frames of this one
                self.state, self.finished = state, True
            else:
                self._set_state(state)
            return Outcome(
                position,
                yaw,
                bool(info["collision"] > 0),
                bool(info["out_of_bounds"] > 0),
                metres,
                self.flight.seconds(metres, turn),
            )

    def fly_to(self, point: np.ndarray) -> Outcome:
        """Straight to `point` (scene frame), stopping short of the first obstacle
        (`AerialObjectNav.fly_straight`), in the flight time of that distance."""
        with self._lock:
            start = self.state.pipeline_state.position
            end, flown = _fly(
                self.env,
                jnp.int32(self.task),
                start,
                jnp.asarray(point, jnp.float32),
                self.flight_samples,
            )
            metres = float(flown)
            reached = float(self.env.goal_distance(end, jnp.int32(self.task)))
            self.closest = min(self.closest, reached)
            self._sleep(self.flight.clock * self.flight.seconds(metres))
            return Outcome(
                np.asarray(end),
                float(self.state.pipeline_state.yaw),
                False,
                False,
                metres,
                self.flight.seconds(metres),
            )
