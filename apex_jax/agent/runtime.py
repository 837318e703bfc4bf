"""The APEX agent as a runtime: mapping, action decision and target grounding as three workers
(paper sec. 3.6, appendix A algorithm 1), or all three in sequence ("stop-and-think").

    runtime = Runtime(world, perception, policy, goal, env_config, RuntimeConfig(mode="async"))
    episode = runtime.run()

Workers (threads; the heavy parts are JAX calls and model calls, which release the GIL):

- mapping: newest mapping frame -> `describe` (CAP) -> `segment` (SEG) -> `maps.update` of the
  attraction and exploration maps -> publish a new version (`exchange.Latest`, one writer).
  As fast as its backend allows; frames that arrive meanwhile are skipped, as in the paper.
- action decision: newest mapping frame -> `maps.update_obstacles` (its own obstacle map,
  every frame) -> the latest published attraction / exploration maps -> the policy -> `act`.
  When grounding has handed it a target it flies there and the episode ends.
- target grounding: newest grounding frame -> `detect` (GD) -> RP (`perception.box_point`, or
  the backend's own point) -> the target, handed to the action worker.

A model call that raises is logged (`Episode.errors`) and retried after `retry_s`; one that
hangs stalls only its own worker: the UAV keeps flying on stale maps with a fresh obstacle map.
When the episode ends, `stop` closes the perception backend (its `close()`, when it has one),
which cuts its calls in flight short; each call so cut, and each still running after
`stop_timeout_s`, is an error of the episode too, so a model that hung all episode long shows.
With a backend whose `close()` ends its calls (`OraclePerception`, `OpenAIPerception`) no worker
outlives `run()` (`RuntimeConfig` gives the bound).
In "sync" mode one loop runs mapping, grounding and the decision in that order on every frame:
with `perception.OraclePerception` at zero latency it is the agent `eval.py` flies
(`experiments.evaluation.run_episodes`, detector grounding), step for step.

The policy reads `sim.env.policy_observation` of the runtime's own maps, in the map frame
centred on the first pose, exactly as in training and evaluation: the map crops, or, for a
policy trained on the "images" observation (the "w/o 3D map" ablation), the newest mapping
frame's depth and attraction images, each pixel's attraction from the newest published
attraction map.
"""

from __future__ import annotations

import dataclasses
import functools
import threading
import time
from collections.abc import Callable
from typing import NamedTuple, TypeVar

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.agent.exchange import Latest
from apex_jax.agent.perception import Box, Frame, Goal, Perception, box_point
from apex_jax.agent.world import World
from apex_jax.core import maps
from apex_jax.core.checks import check_choice
from apex_jax.core.geometry import make_pose
from apex_jax.sim.env import EnvConfig, policy_observation
from apex_jax.sim.perception.detector import DEFAULT_DETECTOR, DetectorParams

__all__ = ["MODES", "Episode", "Runtime", "RuntimeConfig"]

MODES = ("async", "sync")

_T = TypeVar("_T")


@dataclasses.dataclass(frozen=True)
class RuntimeConfig:
    """mode: "async" (three workers, the paper's framework) or "sync" (stop-and-think).
    max_steps: decisions per episode (200, APEX's evaluation). greedy: argmax actions (else
    sampled with `seed`). detector: the acceptance rule for boxes from backends that do not
    decide themselves (box and text thresholds, smallest box side; the oracle's boxes are
    already accepted). retry_s: pause after a failed model call (0.5 s). idle_s: poll interval
    of a worker waiting for a new frame (2 ms). stop_timeout_s: how long `stop` waits for the
    workers after closing the backend (5 s). seed: PRNG seed of sampled actions.

    The stop bound: a worker ends once its model call returns. Left alone, a call to a server
    that hangs returns after (retries + 1) * timeout_s + backoff_s * (2**retries - 1) seconds
    (`OpenAIConfig`'s defaults: 3 * 30 + 0.5 + 1 = 91.5 s), far past any stop wait; so `stop`
    first closes the backend, which ends the call within moments (a shut-down socket, a woken
    backoff or latency sleep). What is left to wait for is the rest of the worker's cycle, a
    segment call and one map update (about 15 ms on the 2-core CPU at the 256 x 256 evaluation
    frame): 5 s covers it many times over. Only a host-name lookup in progress outlasts a
    close (an IP address in base_url has none); a worker still running then is logged, its
    call counted as an error."""

    mode: str = "async"
    max_steps: int = 200
    greedy: bool = True
    detector: DetectorParams = DEFAULT_DETECTOR
    retry_s: float = 0.5
    idle_s: float = 0.002
    stop_timeout_s: float = 5.0
    seed: int = 0

    def __post_init__(self):
        check_choice("mode", self.mode, MODES)
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if not (self.retry_s >= 0 and self.idle_s > 0 and self.stop_timeout_s > 0):
            raise ValueError("retry_s must be >= 0, idle_s and stop_timeout_s > 0")


class Episode(NamedTuple):
    """One flight. detected: a target was grounded (then `point` holds it, scene frame, m).
    position f32[3]: where the UAV ended. path: metres flown (the flight to the target
    included); safe: metres before the first collision. collided, out_of_bounds: how a failed
    move ended it. steps: decisions taken. action_times: wall seconds (from the start) of each
    decision's action; flight_s: the world's modelled seconds of each move. timings: per
    worker, the seconds of each of its cycles. errors: (worker, wall seconds, message) of each
    failed model call. wall_s: the episode's wall time."""

    detected: bool
    point: np.ndarray | None
    position: np.ndarray
    path: float
    safe: float
    collided: bool
    out_of_bounds: bool
    steps: int
    action_times: list[float]
    flight_s: list[float]
    timings: dict[str, list[float]]
    errors: list[tuple[str, float, str]]
    wall_s: float

    def step_latency_s(self) -> float:
        """Mean wall seconds between consecutive actions, the first counted from the start of
        the episode (the paper's Table 3 step latency); 0 for an episode without actions."""
        if not self.action_times:
            return 0.0
        return float(np.mean(np.diff([0.0, *self.action_times])))

    def rates_hz(self) -> dict[str, float]:
        """Cycles per wall second of each worker."""
        return {name: len(times) / self.wall_s for name, times in self.timings.items()}


def _pad(captions_masks: np.ndarray, scores: np.ndarray, count: int, shape):
    """(masks bool[count, H, W], scores f32[count]): the first `count` captions, padded with
    empty masks (score 0.1, the VLM's floor) as the simulator's perception pads."""
    masks = np.zeros((count, *shape), bool)
    padded = np.full(count, 0.1, np.float32)
    n = min(count, len(scores))
    masks[:n], padded[:n] = captions_masks[:n], scores[:n]
    return masks, padded


@functools.partial(jax.jit, static_argnames=("config", "greedy"))
def _decide(
    policy, state, depth, position, origin, yaw, steps, key, config: EnvConfig, greedy: bool
):
    """The policy's action on `state` and the newest frame's depth (one env; jitted once per
    process and config, so every episode's runtime shares it)."""
    obs = policy_observation(state, position, origin, yaw, steps, config, depth)
    logits = policy(jax.tree.map(lambda x: x[None], obs))[0][0]
    if greedy:
        return jnp.argmax(logits)
    return jax.random.categorical(key, logits)


class Runtime:
    """One episode of the APEX agent (module docstring).

    world: a `World`; perception: a `Perception`; policy: `agent.policy.load_policy`'s act
    (obs -> (logits, value), batched); goal: what to find; env_config: the grid, camera,
    crop spec, map parameters, K masks (num_masks) and step_scale the policy was trained and
    is evaluated with (`experiments.evaluation.eval_env_config`'s); log: called with one
    line per event (None: quiet); on_decision: called by the action decision module with the
    mapping frame and the maps (`maps.MapState`, map frame) its policy reads at each decision,
    and once when the episode has ended with the newest mapping frame and maps (what a video of
    the flight shows, `experiments.video`; None: nothing).
    """

    def __init__(
        self,
        world: World,
        perception: Perception,
        policy: Callable,
        goal: Goal,
        env_config: EnvConfig,
        config: RuntimeConfig = RuntimeConfig(),
        log: Callable[[str], None] | None = None,
        on_decision: Callable[[Frame, maps.MapState], None] | None = None,
    ):
        self.world, self.perception, self.goal = world, perception, goal
        self.policy, self.env_config, self.config = policy, env_config, config
        self._log = log or (lambda line: None)
        self._on_decision = on_decision or (lambda frame, state: None)
        self._stop = threading.Event()
        self._target: np.ndarray | None = None  # the grounded point, scene frame
        self._threads: list[threading.Thread] = []
        self._timings: dict[str, list[float]] = {"mapping": [], "action": [], "grounding": []}
        self._errors: list[tuple[str, float, str]] = []
        self._calls: dict[str, tuple[str, float]] = {}  # worker -> (role, start) in flight
        self._start = 0.0
        first, _ = world.observe()
        self.origin = jnp.asarray(first.position, jnp.float32)
        empty = maps.init(env_config.grid, env_config.map_dtype)
        self._semantic: Latest[maps.MapState] = Latest(empty, stamp=-1)
        self._obst = empty.obst

    # --- pieces shared by both modes --------------------------------------------------------
    def _local_pose(self, frame: Frame):
        return make_pose(jnp.asarray(frame.position, jnp.float32) - self.origin, frame.yaw)

    def _model(self, worker: str, role: str, call: Callable[[], _T]) -> _T:
        """call(), recorded as `worker`'s model call `role` while it runs (`stop` counts one
        that outlives the episode)."""
        self._calls[worker] = (role, time.perf_counter())
        try:
            return call()
        finally:
            self._calls.pop(worker, None)

    def _map_frame(self, state: maps.MapState, frame: Frame) -> maps.MapState:
        """describe -> segment -> maps.update (all three maps; the caller keeps what it owns)."""
        captions = self._model(
            "mapping", "describe", lambda: self.perception.describe(frame, self.goal)
        )
        masks = np.asarray(
            self._model("mapping", "segment", lambda: self.perception.segment(frame, captions)),
            bool,
        )
        scores = np.array([c.score for c in captions], np.float32)
        return self._fold(state, frame, masks, scores)

    def _fold(self, state: maps.MapState, frame: Frame, masks, scores) -> maps.MapState:
        """`maps.update` with the captions' masks and scores, padded to K as in the env."""
        masks, scores = _pad(masks, scores, self.env_config.num_masks, frame.depth.shape)
        cfg = self.env_config
        updated, _ = maps.update(
            state,
            jnp.asarray(frame.depth, jnp.float32),
            self._local_pose(frame),
            cfg.camera,
            cfg.grid,
            cfg.map_params,
            masks=jnp.asarray(masks),
            scores=jnp.asarray(scores),
        )
        return updated

    def _obstacles(self, obst: jax.Array, frame: Frame) -> jax.Array:
        """`maps.update_obstacles` with the newest depth (the action decision module's map)."""
        cfg = self.env_config
        depth = jnp.asarray(frame.depth, jnp.float32)
        return maps.update_obstacles(obst, depth, self._local_pose(frame), cfg.camera, cfg.grid)

    def _ground_frame(self, frame: Frame) -> np.ndarray | None:
        """detect -> the target point of the best accepted box, or None."""
        boxes = self._model("grounding", "detect", lambda: self.perception.detect(frame, self.goal))
        accepted = [box for box in boxes if self._accepts(box, frame)]
        if not accepted:
            return None
        best = max(accepted, key=lambda box: box.confidence)
        if best.point is not None:
            return np.asarray(best.point, np.float32)
        return box_point(frame, best.bounds)

    def _accepts(self, box: Box, frame: Frame) -> bool:
        if box.point is not None:  # the backend applied its own acceptance (the oracle's GD)
            return True
        rule, side = self.config.detector, self.config.detector.min_box_side(frame.camera.width)
        r0, c0, r1, c1 = box.bounds
        return (
            box.confidence >= rule.box_threshold
            and box.text_score >= rule.text_threshold
            and min(r1 - r0 + 1, c1 - c0 + 1) >= side
        )

    def _act(self, state: maps.MapState, frame: Frame, steps: int):
        key = jax.random.fold_in(jax.random.PRNGKey(self.config.seed), steps)
        # only an image policy reads the frame (no copy of it to the device otherwise)
        images = self.env_config.observation == "images"
        action = _decide(
            self.policy,
            state,
            jnp.asarray(frame.depth, jnp.float32) if images else None,
            jnp.asarray(frame.position, jnp.float32),
            self.origin,
            jnp.float32(frame.yaw),
            jnp.int32(steps),
            key,
            config=self.env_config,
            greedy=self.config.greedy,
        )
        return int(action)

    def _error(self, worker: str, error: Exception) -> None:
        message = f"{type(error).__name__}: {error}"
        self._errors.append((worker, time.perf_counter() - self._start, message))
        self._log(f"{worker}: {message}")

    # --- the episode -------------------------------------------------------------------------
    def run(self) -> Episode:
        """Fly one episode (blocking) and return it."""
        self._prepare()
        self._start = time.perf_counter()
        self._stop.clear()
        try:
            if self.config.mode == "sync":
                flight = self._run_sync()
            else:
                self._threads = [
                    threading.Thread(target=self._mapping_loop, name="apex-mapping", daemon=True),
                    threading.Thread(
                        target=self._grounding_loop, name="apex-grounding", daemon=True
                    ),
                ]
                for thread in self._threads:
                    thread.start()
                flight = self._action_loop()
        finally:
            self.stop()
        self._on_decision(self.world.observe()[0], self._held_maps())
        return Episode(
            **flight,
            timings={k: list(v) for k, v in self._timings.items()},
            errors=list(self._errors),
            wall_s=time.perf_counter() - self._start,
        )

    def _prepare(self) -> None:
        """Compile what the workers run on the first frame (results dropped), so that compile
        time is not counted as step latency; a backend with `prepare(mapping, grounding, goal)`
        compiles its own models then."""
        mapping, grounding = self.world.observe()
        prepare = getattr(self.perception, "prepare", None)
        if callable(prepare):
            prepare(mapping, grounding, self.goal)
        state = maps.init(self.env_config.grid, self.env_config.map_dtype)
        no_captions = np.zeros((0, *mapping.depth.shape), bool)
        self._fold(state, mapping, no_captions, np.zeros(0, np.float32))
        self._obstacles(state.obst, mapping)
        self._act(state, mapping, 0)

    def _held_maps(self) -> maps.MapState:
        """The maps the agent holds now: the newest published attraction and exploration maps
        with the action decision module's obstacle map (map frame, centred on the first pose)."""
        return self._semantic.latest().value._replace(obst=self._obst)

    def stop(self) -> None:
        """Stop the workers and wait for them (at most `stop_timeout_s`); a backend with a
        `close()` is closed first so that a call in flight returns (as an error, which the
        worker logs). A worker still running then is logged, with its call in flight counted
        as an error of the episode."""
        self._stop.set()
        close = getattr(self.perception, "close", None)
        if callable(close):
            close()
        deadline = time.perf_counter() + self.config.stop_timeout_s
        for thread in self._threads:
            thread.join(max(0.0, deadline - time.perf_counter()))
        alive = [t.name for t in self._threads if t.is_alive()]
        if alive:
            self._log(f"stop: still running after {self.config.stop_timeout_s} s: {alive}")
        for worker, (role, started) in list(self._calls.items()):
            if f"apex-{worker}" in alive:
                seconds = time.perf_counter() - started
                self._error(worker, TimeoutError(f"{role} still running after {seconds:.1f} s"))

    def _flight(self) -> dict:
        return {
            "detected": False,
            "point": None,
            "position": np.asarray(self.world.observe()[0].position, np.float32),
            "path": 0.0,
            "safe": 0.0,
            "collided": False,
            "out_of_bounds": False,
            "steps": 0,
            "action_times": [],
            "flight_s": [],
        }

    def _move(self, flight: dict, action: int) -> bool:
        """Act; True when the move ended the episode (collision or leaving the map)."""
        flight["action_times"].append(time.perf_counter() - self._start)
        outcome = self.world.act(action)
        flight["flight_s"].append(outcome.seconds)
        flight["steps"] += 1
        flight["position"] = np.asarray(outcome.position, np.float32)
        if outcome.collided:
            flight["collided"] = True
        else:
            flight["safe"] += outcome.metres
        flight["path"] += outcome.metres
        flight["out_of_bounds"] = bool(outcome.out_of_bounds)
        return outcome.collided or outcome.out_of_bounds

    def _finish(self, flight: dict, point: np.ndarray) -> dict:
        outcome = self.world.fly_to(point)
        flight.update(detected=True, point=np.asarray(point, np.float32))
        flight["position"] = np.asarray(outcome.position, np.float32)
        flight["path"] += outcome.metres
        flight["safe"] += outcome.metres
        return flight

    def _run_sync(self) -> dict:
        flight, state = self._flight(), maps.init(self.env_config.grid, self.env_config.map_dtype)
        while True:
            mapping, grounding = self.world.observe()
            started = time.perf_counter()
            try:
                state = self._map_frame(state, mapping)
                self._timings["mapping"].append(time.perf_counter() - started)
                self._semantic.publish(state, stamp=mapping.index)
            except Exception as error:  # stale semantic maps, fresh obstacles: fly on
                self._error("mapping", error)
                state = state._replace(obst=self._obstacles(state.obst, mapping))
            self._obst = state.obst
            started = time.perf_counter()
            point = None
            try:
                point = self._ground_frame(grounding)
                self._timings["grounding"].append(time.perf_counter() - started)
            except Exception as error:
                self._error("grounding", error)
            if point is not None:
                return self._finish(flight, point)
            if flight["steps"] >= self.config.max_steps or self._stop.is_set():
                return flight
            started = time.perf_counter()
            action = self._act(state, mapping, flight["steps"])
            self._timings["action"].append(time.perf_counter() - started)
            self._on_decision(mapping, state)
            if self._move(flight, action):
                return flight

    def _newest(self, which: int, last: int) -> Frame | None:
        """The world's newest frame `which` (0 mapping, 1 grounding) if newer than `last`,
        after waiting for one (None once stopping)."""
        while not self._stop.is_set():
            frame = self.world.observe()[which]
            if frame.index != last:
                return frame
            self._stop.wait(self.config.idle_s)
        return None

    def _mapping_loop(self) -> None:
        state, last = self._semantic.latest().value, -1
        while (frame := self._newest(0, last)) is not None:
            last = frame.index
            started = time.perf_counter()
            try:
                state = self._map_frame(state, frame)
            except Exception as error:  # a failing model must not stop the agent
                self._error("mapping", error)
                self._stop.wait(self.config.retry_s)
                continue
            self._semantic.publish(state, stamp=frame.index)
            self._timings["mapping"].append(time.perf_counter() - started)

    def _grounding_loop(self) -> None:
        last = -1
        while self._target is None and (frame := self._newest(1, last)) is not None:
            last = frame.index
            started = time.perf_counter()
            try:
                point = self._ground_frame(frame)
            except Exception as error:  # a failing model must not stop the agent
                self._error("grounding", error)
                self._stop.wait(self.config.retry_s)
                continue
            self._timings["grounding"].append(time.perf_counter() - started)
            if point is not None:
                self._target = point
                self._log(f"grounding: target at {np.round(point, 1).tolist()}")

    def _action_loop(self) -> dict:
        flight = self._flight()
        while not self._stop.is_set():
            if self._target is not None:
                return self._finish(flight, self._target)
            if flight["steps"] >= self.config.max_steps:
                return flight
            started = time.perf_counter()
            frame = self.world.observe()[0]
            self._obst = self._obstacles(self._obst, frame)
            semantic = self._semantic.latest().value
            state = semantic._replace(obst=self._obst)
            action = self._act(state, frame, flight["steps"])
            self._timings["action"].append(time.perf_counter() - started)
            self._on_decision(frame, state)
            if self._move(flight, action):
                return flight
        return flight
