"""`AerialObjectNav`: APEX's aerial object-goal navigation as a batched brax environment.

One environment is a UAV in a procedural scene (`sim.scenes`) looking for a target class. Each
step moves the UAV by a discrete action, checks the swept move for collisions, renders planar
depth + labels and marks the frame in the map grid in one march of its rays
(`sim.observe.render_and_mark`), folds it into the three maps (`maps.fold`, as `maps.update`,
in the episode's map frame centred on the start), and computes the paper's reward (eq. 5-7). The
observation is the policy's egocentric crops plus a self-state vector, or, in the "images"
observation mode (the paper's "w/o 3D map" ablation, Table 4), the frame's depth and attraction
images plus the self state (`frame_image`). Everything is a pure function of arrays: batch with
`jax.vmap`, run under `jax.jit`.

The task names one goal instance (`sim.tasks`): success is coming within `success_radius` of
that instance's centre (never of a distractor of its category), and a move that sweeps through
an obstacle or leaves the map is a failure even when it ends near the goal.

Done-handling follows brax: `state.done` is 1 on termination or truncation; `info["truncation"]`
is 1 when the episode hit `max_steps` without terminating (the learner bootstraps through it).
Unlike brax's AutoResetWrapper, a finished environment resets itself inside `step` to a *new*
task drawn from the split (gymnax-style), `info["final_obs"]` holds the finished episode's
last observation and `info["position"]` the UAV's position after the move (scene frame, m; for
a finished episode, where it ended). Whether a step ends the episode is known from the move
alone (collision, out of bounds, target distance, step count), so each step renders once: at
the new pose, or, for an environment that just finished, at its next task's start. The final
step of an episode therefore earns only the sparse reward, and its `final_obs` shows the maps
before that last move's frame.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core import geometry, maps, rewards
from apex_jax.core.checks import check_choice
from apex_jax.core.files import write_atomic
from apex_jax.core.geometry import (
    MAP_GRID,
    TRAIN_CAMERA,
    Camera,
    GridSpec,
    make_pose,
    world_to_grid,
)
from apex_jax.core.raycast import BACKENDS, DEFAULT_BACKEND
from apex_jax.sim import motion, observe, render, scenes
from apex_jax.sim.brax_api import Env, State
from apex_jax.sim.geodesic import SUCCESS_RADIUS
from apex_jax.sim.motion import ACTION_SETS
from apex_jax.sim.perception import captions
from apex_jax.sim.tasks import Dataset, TaskBatch
from apex_jax.sim.tasks.dataset import grid_digest

__all__ = [
    "OBSERVATIONS",
    "SELF_STATE_SIZE",
    "TRAIN_STEPS",
    "AerialObjectNav",
    "EnvConfig",
    "NavState",
    "SceneArrays",
    "frame_image",
    "map_frame_image",
    "policy_observation",
    "keep_scene_accel",
    "scene_accel",
]

SELF_STATE_SIZE = 6
OBSERVATIONS = ("maps", "images")
"""`EnvConfig.observation`'s modes: APEX's map crops, or the "w/o 3D map" ablation's images."""
TRAIN_STEPS = 100
"""APEX's training episode length (steps); also the scale of the self-state's step count."""


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static environment configuration; defaults are APEX's training setting.

    camera: 64 x 64 planar depth, FOV 90, 100 m range (beyond: no return). grid: the episode map
    (40 x 40 x 10 voxels of 5 m centred on the start). action_set: "apex" (6 actions, no stop)
    or "uav-on" (8 actions with stop; success then also needs stop). max_steps: 100 (training;
    APEX evaluates with 200). step_scale: the self-state's step input is steps / step_scale, the
    same in training and evaluation whatever max_steps is (100, the training episode: 1.0 at its
    end). map_period: attraction and exploration maps (and the dense rewards, which read them)
    refresh every k steps, the obstacle map every step — the paper's asynchrony. success_radius:
    10 m to the goal instance. drone_radius: metres; the UAV is a cube of this half-size.
    sweep_step: metres between the checks along a move. attraction: "offline" (training:
    observed voxels copy the task's precomputed map) or "online" (the simulated CAP + SEG of
    `sim.perception.captions.perceive` with the error model `perception`). num_masks: objects the
    simulated CAP reports per frame (online attraction). expose_frame: also return the frame
    rendered this step as info["depth"] (f32[H, W], planar metres, max_depth = no return),
    info["labels"] and info["instances"] (u8[H, W]) for evaluation-time target grounding; off in
    training, where nothing reads it. detector_camera: with expose_frame, the exposed frame is
    rendered with this camera instead (APEX grounds on 512 x 512 RGB while mapping from 256 x
    256 depth); None exposes the mapping frame. success_ends_episode: coming within
    success_radius is a success that ends the episode (APEX training); evaluation turns it off,
    since there the grounding module ends episodes and proximity only counts for OSR. backend:
    kernel backend of rendering and the map update, "warp" or "jax"
    (`core.raycast.DEFAULT_BACKEND`: Warp where installed); it sets render_params.backend and
    map_params.backend. observation: what the policy sees, "maps" (APEX: the egocentric crops
    of the three maps, `policy_observation`) or "images" (the paper's "w/o 3D map" ablation:
    {"image": f32[2, image_side, image_side], "state": f32[6]}, this step's frame as depth and
    attraction images, `frame_image`; the policy keeps no memory of earlier frames, while the
    env still keeps the maps, which the rewards read). image_side: the images' side in pixels
    (32: the 64 x 64 training frame average-pooled over 2 x 2 blocks, APEX's 256 x 256
    evaluation frame over 8 x 8; in "images" mode the camera's width and height must be
    multiples of it). map_dtype: storage of the attraction, attraction-depth and exploration
    maps, "float32" (default), "float16" or "bfloat16" (`maps.init`: the map state's bytes a
    voxel go from 13 to 7; `maps.update` computes in float32 and rounds, with the error bound of
    `core.maps`' "Storage"). map_params, reward_params, render_params, crop_spec, perception:
    the kernels' constants (their classes' defaults, the paper's).
    """

    camera: Camera = TRAIN_CAMERA
    grid: GridSpec = MAP_GRID
    map_params: maps.MapParams = maps.MapParams()
    reward_params: rewards.RewardParams = rewards.RewardParams()
    render_params: render.RenderParams = render.RenderParams()
    crop_spec: maps.CropSpec = maps.CropSpec()
    action_set: str = "apex"
    max_steps: int = TRAIN_STEPS
    step_scale: int = TRAIN_STEPS
    map_period: int = 1
    success_radius: float = SUCCESS_RADIUS
    drone_radius: float = motion.DRONE_RADIUS
    sweep_step: float = motion.SWEEP_STEP
    attraction: str = "offline"
    num_masks: int = 8
    perception: captions.PerceptionParams = captions.PerceptionParams()
    expose_frame: bool = False
    detector_camera: Camera | None = None
    success_ends_episode: bool = True
    backend: str = DEFAULT_BACKEND
    observation: str = "maps"
    image_side: int = 32
    map_dtype: str = "float32"

    def __post_init__(self):
        check_choice("map_dtype", self.map_dtype, maps.STORAGE_DTYPES)
        check_choice("backend", self.backend, BACKENDS)
        check_choice("action_set", self.action_set, ACTION_SETS)
        check_choice("attraction", self.attraction, ("offline", "online"))
        check_choice("observation", self.observation, OBSERVATIONS)
        camera = (self.camera.height, self.camera.width)
        if self.observation == "images" and (
            self.image_side < 1 or any(n % self.image_side for n in camera)
        ):
            raise ValueError(
                f"observation 'images' pools the {camera[1]} x {camera[0]} frame to image_side "
                f"{self.image_side}: the camera's width and height must be multiples of it"
            )
        # One backend for both kernels: the nested params follow this field.
        object.__setattr__(
            self, "render_params", dataclasses.replace(self.render_params, backend=self.backend)
        )
        object.__setattr__(
            self, "map_params", dataclasses.replace(self.map_params, backend=self.backend)
        )
        if self.map_period < 1 or self.max_steps < 1 or self.step_scale < 1:
            raise ValueError("map_period, max_steps and step_scale must be >= 1")

    @property
    def image_shape(self) -> tuple[int, ...]:
        """Shape of `NavState.image`: (2, image_side, image_side) in "images" mode, (0,) in
        "maps" mode (no image kept)."""
        if self.observation == "images":
            return (2, self.image_side, self.image_side)
        return (0,)


class NavState(NamedTuple):
    """Per-environment simulator state (brax's `pipeline_state`).

    brax annotates `State.pipeline_state` as its own physics state, with no way to say that it
    holds a NavState here: code that reads it declares `nav: NavState = state.pipeline_state`,
    and code that builds a `State` passes it, under a `# pyright: ignore` of that one rule.

    maps: MapState in the episode's map frame. position f32[3] (scene frame, m), yaw f32[].
    origin f32[3]: scene position of the map frame's origin (the episode start). task i32[]:
    index into the split's tasks. steps i32[]: steps taken this episode. path f32[]: metres flown.
    closest f32[]: smallest distance to the goal instance so far (for OSR). key: PRNG key for
    resets and per-frame perception noise (it changes every step). episode_key: fixed for the
    episode: the persistent part of perception errors (the same object misread the same way).
    image: f32[EnvConfig.image_shape], the last frame's `frame_image` in "images" mode (zeros
    before the first frame), f32[0] in "maps" mode.
    """

    maps: maps.MapState
    position: jax.Array
    yaw: jax.Array
    origin: jax.Array
    task: jax.Array
    steps: jax.Array
    path: jax.Array
    closest: jax.Array
    key: jax.Array
    episode_key: jax.Array
    image: jax.Array


class SceneArrays(NamedTuple):
    """Device arrays shared by all environments: the scene stack and the split's tasks."""

    labels: jax.Array  # u8[S, X, Y, Z]
    accel: jax.Array  # u8[S, X, Y, Z, 4] (render.build_accel)
    instances: jax.Array  # u8[S, X, Y, Z] instance values (scenes.Scene.instance_ids)
    colours: jax.Array  # u8[S, C, 256] colour tables (Dataset.colour_tables)
    tasks: TaskBatch  # stacked task arrays
    offline_attr: jax.Array  # f32[T, *grid.shape]: per task (zeros if none were built)


_ACCEL: dict[str, jax.Array] = {}  # content digest of a scene stack -> its accel
_ACCEL_DIR: list[Path] = []  # where `scene_accel` keeps its files (`keep_scene_accel`)


def keep_scene_accel(folder: Path | None) -> None:
    """Keep the structures `scene_accel` builds as files in `folder` (None: in memory only,
    the default), so that later processes load them instead of building them. train.py and
    eval.py turn this on beside JAX's compilation cache (`experiments.flags.use_compile_cache`)."""
    _ACCEL_DIR[:] = [] if folder is None else [Path(folder)]


def scene_accel(labels: np.ndarray) -> jax.Array:
    """`render.build_accel` of a scene stack u8[S, X, Y, Z] as a device array, kept for the
    stack last asked for: a process that builds several envs of one dataset (train.py's
    training and its closing comparison; the curriculum's stages share arrays anyway) builds
    the structure once (about 1 s a scene on one core, a thread per core), and with
    `keep_scene_accel` a later process reads it from a file. Keyed by a digest of the labels'
    bytes, so another stack is built anew."""
    labels = np.asarray(labels)
    key = grid_digest(labels)
    if key not in _ACCEL:
        _ACCEL.clear()  # one stack at a time: it is hundreds of MB
        _ACCEL[key] = jnp.asarray(_built_or_read(labels, key))
    return _ACCEL[key]


def _built_or_read(labels: np.ndarray, key: str) -> np.ndarray:
    if not _ACCEL_DIR:
        return render.build_accel(labels)
    path = _ACCEL_DIR[0] / f"accel-{key}.npy"
    if path.is_file():
        return np.load(path)
    accel = render.build_accel(labels)
    write_atomic(path, lambda handle: np.save(handle, accel))  # processes may share the folder
    return accel


def policy_observation(
    map_state: maps.MapState,
    position: jax.Array,
    origin: jax.Array,
    yaw: jax.Array,
    steps: jax.Array,
    config: EnvConfig,
    depth: jax.Array | None = None,
) -> dict:
    """The policy's input (paper sec. 3.4): the egocentric crops of the three maps rotated to
    the heading (`maps.crop` with config.crop_spec) and the self state f32[6] = (position -
    origin) / half the map extent, cos yaw, sin yaw, steps / config.step_scale.

    map_state: the maps in the episode's map frame; position, origin f32[3] scene frame (m);
    yaw f32[] radians; steps i32[] decisions so far. Returns {"attr", "expl", "obst", "state"}.
    In config.observation "images" mode it needs depth, the newest frame f32[H, W] at this pose,
    and returns {"image": `map_frame_image` of it on map_state.attr, "state"}. The env and the
    agent runtime (`agent.runtime`) both build observations here (the env keeps its image
    from the step's frame)."""
    map_pose = make_pose(position - origin, yaw)
    state = _self_state(position, origin, yaw, steps, config)
    if config.observation == "images":
        if depth is None:
            raise ValueError('observation "images" needs the newest frame\'s depth')
        return {"image": map_frame_image(depth, map_state.attr, map_pose, config), "state": state}
    crops = maps.crop(map_state, map_pose, config.grid, config.crop_spec)
    return {"attr": crops.attr, "expl": crops.expl, "obst": crops.obst, "state": state}


def _self_state(position, origin, yaw, steps, config: EnvConfig) -> jax.Array:
    """f32[6]: the self state of `policy_observation` (both observation modes)."""
    half = 0.5 * jnp.asarray(config.grid.extent)
    return jnp.concatenate(
        [
            (position - origin) / half,
            jnp.stack([jnp.cos(yaw), jnp.sin(yaw), steps / config.step_scale]),
        ]
    ).astype(jnp.float32)


def frame_image(depth: jax.Array, attraction: jax.Array, camera: Camera, side: int) -> jax.Array:
    """The "images" observation of one frame (the "w/o 3D map" ablation): f32[2, side, side].

    depth: f32[H, W] planar metres (camera.height x camera.width; `render`'s frame, max_depth =
    no return). attraction: f32[H, W], per pixel the attraction score of the voxel its depth
    point lies in (the env reads it from the attraction map just updated with this frame, eq.
    8). Channel 0: depth / camera.max_depth for a return (`geometry.valid_depth`'s hit), 1 for
    no return (and for an invalid pixel); channel 1: attraction for a return, 0 otherwise. Both
    are averaged over blocks of (H / side) x (W / side) pixels (H, W multiples of side); row 0
    is the top of the image, column 0 its left, as in the frame. Values in [0, 1] for scores in
    [0, 1].
    """
    hit, _ = geometry.valid_depth(depth, camera)
    image = jnp.stack(
        [jnp.where(hit, depth / camera.max_depth, 1.0), jnp.where(hit, attraction, 0.0)]
    ).astype(jnp.float32)
    rows, cols = camera.height // side, camera.width // side
    return image.reshape(2, side, rows, side, cols).mean(axis=(2, 4))


def map_frame_image(
    depth: jax.Array, attr: jax.Array, map_pose: geometry.Pose, config: EnvConfig
) -> jax.Array:
    """`frame_image` of one frame (config.camera, config.image_side) with each pixel's
    attraction read from the attraction map attr f32[*config.grid.shape] at the voxel of its
    depth point (`maps.pixel_voxels`; 0 for a pixel without one). map_pose: the camera in the
    map frame. The env passes the map just updated with this frame (eq. 8); the agent runtime
    its newest published one."""
    voxel = maps.pixel_voxels(depth, map_pose, config.camera, config.grid)
    # voxel num_voxels (no depth point in the grid) reads 0, without copying the map
    attraction = attr.ravel().at[voxel].get(mode="fill", fill_value=0.0)
    return frame_image(depth, attraction, config.camera, config.image_side)


@jax.tree_util.register_pytree_node_class
class AerialObjectNav(Env):
    """Batched aerial ObjectNav (brax `Env`): `reset(rng) -> State`, `step(state, action) -> State`.

    The env is also a pytree whose leaves are its scene and task arrays: jit functions that take
    it as an argument (`jax.jit(lambda env, s, a: env.step(s, a))`) instead of closing over it,
    so that hundreds of MB of scenes are not compiled in as constants (on this CPU: 5 s instead
    of 21 s to compile a step).

    dataset: a `sim.tasks.Dataset`; split: "train" or "eval"; offline_attr: f32[T, X, Y, Z], one
    attraction map per task of the split (`sim.offline`), required for attraction="offline"
    unless you want an empty attraction channel (then pass None explicitly with
    allow_empty_attraction=True). The env keeps the dataset's `TaskConfig` as `task_config`
    (the suite's rules an evaluation reads, e.g. its detector's box: `TaskConfig.confirm_box`).
    """

    def __init__(
        self,
        dataset: Dataset,
        split: str = "train",
        config: EnvConfig = EnvConfig(),
        offline_attr=None,
        allow_empty_attraction: bool = False,
    ):
        if split not in ("train", "eval"):
            raise ValueError(f"split must be 'train' or 'eval', got {split!r}")
        tasks = dataset.tasks(split)
        if config.attraction == "offline" and offline_attr is None and not allow_empty_attraction:
            raise ValueError("attraction='offline' needs offline_attr (see apex_jax.sim.offline)")
        if offline_attr is None:
            offline_attr = np.zeros((tasks.num_tasks, *config.grid.shape), np.float32)
        offline_attr = np.asarray(offline_attr, np.float32)
        if offline_attr.shape != (tasks.num_tasks, *config.grid.shape):
            raise ValueError(
                f"offline_attr must have shape {(tasks.num_tasks, *config.grid.shape)}"
                f", got {offline_attr.shape}"
            )
        self.config = config
        self.split = split
        self.scene_grid = scenes.grid(dataset.spec)
        self.descriptions = dataset.descriptions(split)
        self.task_config = dataset.config
        self.arrays = SceneArrays(
            labels=jnp.asarray(dataset.labels),
            accel=scene_accel(dataset.labels),
            instances=jnp.asarray(dataset.instances),
            colours=jnp.asarray(dataset.colour_tables),
            tasks=jax.tree.map(jnp.asarray, tasks),
            offline_attr=jnp.asarray(offline_attr),
        )
        self.reward_scale = jnp.ones(3, jnp.float32)
        self.action_names, self._moves = ACTION_SETS[config.action_set]

    def tree_flatten(self):
        static = (self.config, self.split, self.scene_grid, self.descriptions, self.task_config)
        return (self.arrays, self.reward_scale), static

    @classmethod
    def tree_unflatten(cls, static, children):
        env = object.__new__(cls)
        env.config, env.split, env.scene_grid, env.descriptions, env.task_config = static
        env.arrays, env.reward_scale = children
        env.action_names, env._moves = ACTION_SETS[env.config.action_set]
        return env

    def with_reward_scale(self, attraction: float, success: float, progress: float):
        """The same env with the attraction (eq. 5), success and goal-progress terms of
        config.reward_params multiplied by these factors. They are array leaves, not static
        configuration, so envs that differ only here share one compiled step (the curriculum's
        two stages: `experiments.curriculum.stage_env`)."""
        scale = jnp.asarray([attraction, success, progress], jnp.float32)
        return AerialObjectNav.tree_unflatten(self.tree_flatten()[1], (self.arrays, scale))

    def with_config(self, **changes) -> AerialObjectNav:
        """The same scenes and tasks under an `EnvConfig` with `changes` (no arrays copied), e.g.
        another reward or map period. Shape-changing fields (camera, grid) are not allowed."""
        if {"camera", "grid", "crop_spec"} & set(changes):
            raise ValueError("with_config cannot change camera, grid or crop_spec")
        static = (dataclasses.replace(self.config, **changes), *self.tree_flatten()[1][1:])
        return AerialObjectNav.tree_unflatten(static, (self.arrays, self.reward_scale))

    # --- brax Env interface -------------------------------------------------------------------
    @property
    def observation_size(self):
        """{key: shape} of one env's observation dict (the config's observation mode)."""
        if self.config.observation == "images":
            return {"image": self.config.image_shape, "state": (SELF_STATE_SIZE,)}
        spec = self.config.crop_spec
        return {
            "attr": (spec.attr_levels, spec.attr_side, spec.attr_side),
            "expl": (spec.attr_levels, spec.attr_side, spec.attr_side),
            "obst": (spec.obst_levels, spec.obst_side, spec.obst_side),
            "state": (SELF_STATE_SIZE,),
        }

    @property
    def action_size(self) -> int:
        return len(self.action_names)

    @property
    def backend(self) -> str:
        return "apex_jax"

    @property
    def num_tasks(self) -> int:
        return int(self.arrays.tasks.scene.shape[0])

    def reset(self, rng: jax.Array) -> State:
        """Start an episode on a task drawn uniformly from the split (first frame included)."""
        key_task, key_next = jax.random.split(rng)
        return self.reset_to(jax.random.randint(key_task, (), 0, self.num_tasks), key_next)

    def reset_to(self, task: jax.Array, key: jax.Array) -> State:
        """Start an episode on task index `task` (i32[]) of the split (first frame included)."""
        nav, observed, frame = self._observe(self._fresh(task, key), refresh=jnp.bool_(True))
        zero = jnp.zeros(())
        obs = self._obs(nav)
        info = {
            "truncation": zero,
            "success": zero,
            "collision": zero,
            "out_of_bounds": zero,
            "task": nav.task,
            "final_obs": obs,
            "position": nav.position,
            **self._frame_info(frame),
        }
        return State(
            pipeline_state=nav,  # pyright: ignore[reportArgumentType]  # see NavState
            obs=obs,
            reward=zero,
            done=zero,
            metrics=self._metrics(nav, observed),
            info=info,
        )

    def _fresh(self, task: jax.Array, key: jax.Array) -> NavState:
        """A new episode of task `task` at its start, maps empty, no frame folded in yet."""
        tasks = self.arrays.tasks
        task = jnp.asarray(task, jnp.int32)
        start = tasks.start[task]
        key, episode_key = jax.random.split(key)
        return NavState(
            maps=maps.init(self.config.grid, self.config.map_dtype),
            position=start,
            yaw=tasks.yaw[task],
            origin=start,
            task=task,
            steps=jnp.zeros((), jnp.int32),
            path=jnp.zeros(()),
            closest=self.goal_distance(start, task),
            key=key,
            episode_key=episode_key,
            image=jnp.zeros(self.config.image_shape, jnp.float32),
        )

    def step(self, state: State, action: jax.Array) -> State:
        """Apply `action` (i32[], in [0, action_size)); a finished episode restarts on a new task.
        Out-of-range actions are clipped inside jit; `check_action` rejects them on the host."""
        cfg = self.config
        # a NavState (see there)
        nav: NavState = state.pipeline_state  # pyright: ignore[reportAssignmentType]
        action = jnp.clip(jnp.asarray(action, jnp.int32), 0, self.action_size - 1)
        position, yaw, moved = self._move(nav, action)
        collided = self._collides(nav.task, nav.position, position)
        local = world_to_grid(position - nav.origin, cfg.grid)
        out = ~jnp.all((local >= 0) & (local < jnp.asarray(cfg.grid.shape)))
        distance = self.goal_distance(position, nav.task)
        near = distance <= cfg.success_radius
        if cfg.action_set == "uav-on":  # UAV-ON counts success only when the agent stops
            near &= action == self.action_size - 1
        # A move that crashes or leaves the map fails, wherever it ends.
        failure = collided | out
        success = near & cfg.success_ends_episode & ~failure
        terminated = success | failure
        steps = nav.steps + 1
        truncated = ~terminated & (steps >= cfg.max_steps)
        done = terminated | truncated

        moved_nav = nav._replace(
            position=position,
            yaw=yaw,
            steps=steps,
            path=nav.path + moved,
            closest=jnp.minimum(nav.closest, distance),
        )
        key_task, key_fresh, key_keep = jax.random.split(nav.key, 3)
        fresh = self._fresh(jax.random.randint(key_task, (), 0, self.num_tasks), key_fresh)
        next_nav = jax.tree.map(
            lambda new, old: jnp.where(done, new, old), fresh, moved_nav._replace(key=key_keep)
        )
        refresh = done | (steps % cfg.map_period == 0)
        next_nav, observed, frame = self._observe(next_nav, refresh)

        params = cfg.reward_params
        scale = self.reward_scale  # (attraction, success, progress): the curriculum's stage
        r_attr = scale[0] * rewards.attraction_reward(
            next_nav.maps.attr, observed, params, attr_before=moved_nav.maps.attr
        )
        r_expl = rewards.exploration_reward(moved_nav.maps.expl, observed, params)
        dense = rewards.total_reward(r_attr, r_expl, 0.0, params)
        dense = jnp.where(refresh & ~done, dense, 0.0)
        progress = scale[2] * rewards.progress_reward(
            self.goal_distance(nav.position, nav.task), distance, params
        )
        sparse = rewards.sparse_reward(success, failure, params, success_scale=scale[1])
        reward = dense + progress + sparse
        flag = lambda x: x.astype(jnp.float32)  # noqa: E731
        info = {
            "truncation": flag(truncated),
            "success": flag(success),
            "collision": flag(collided),
            "out_of_bounds": flag(out),
            "task": nav.task,
            "final_obs": self._obs(moved_nav),
            "position": position,
            **self._frame_info(frame),
        }
        metrics = self._metrics(moved_nav, observed)
        # this step's frame belongs to the next episode when one just finished
        metrics["visible_voxels"] = jnp.where(done, 0.0, metrics["visible_voxels"])
        return State(
            pipeline_state=next_nav,  # pyright: ignore[reportArgumentType]  # see NavState
            obs=self._obs(next_nav),
            reward=reward,
            done=flag(done),
            metrics=metrics,
            # Keys a wrapper keeps in info (brax's episode and auto-reset wrappers) pass through.
            info={**state.info, **info},
        )

    # --- pieces -------------------------------------------------------------------------------
    def check_action(self, action) -> None:
        """Raise ValueError unless every action id lies in [0, action_size) (host-side check)."""
        action = np.asarray(action)
        if not np.issubdtype(action.dtype, np.integer):
            raise ValueError(f"action must be integer ids, got dtype {action.dtype}")
        if action.size and (action.min() < 0 or action.max() >= self.action_size):
            raise ValueError(f"action ids must be in [0, {self.action_size}), got {action}")

    def candidate_moves(self, nav: NavState) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Where every action would take the UAV from `nav` (one env; vmap for a batch), without
        checking collisions: positions f32[A, 3] (scene frame, m), yaws f32[A] (rad, in
        (-pi, pi]) and metres flown f32[A]. Planners (`apex_jax.agent.baselines`) rank these."""
        return jax.vmap(lambda a: self._move(nav, a))(jnp.arange(self.action_size))

    def _move(self, nav: NavState, action: jax.Array):
        return motion.apply_move(jnp.asarray(self._moves)[action], nav.position, nav.yaw)

    def _frame_info(self, frame) -> dict:
        if not self.config.expose_frame:
            return {}
        return dict(zip(("depth", "labels", "instances"), frame, strict=True))

    def _collides(self, task, start, end) -> jax.Array:
        count = motion.sweep_samples(self.config.action_set, self.config.sweep_step)
        return ~jnp.all(self.swept_clear(task, start, end, count))

    def swept_clear(self, task, start, end, count: int) -> jax.Array:
        """bool[count]: `motion.swept_clear` of the segment start -> end (scene frame, m) in task
        `task`'s scene with the config's drone radius. A move collides when any sample of its
        sweep (every sweep_step metres of the longest move) is blocked."""
        return motion.swept_clear(
            self.arrays.accel,
            self.arrays.tasks.scene[task],
            self.scene_grid,
            start,
            end,
            count,
            self.config.drone_radius,
        )

    def fly_straight(self, task, start, goal, samples: int) -> tuple[jax.Array, jax.Array]:
        """(end f32[3], metres flown) of a straight flight start -> goal (scene frame) in task
        `task`'s scene that stops at the last clear one of `samples` evenly spaced samples
        before the first blocked one: the flight to a grounded target (the target lies on an
        object's surface, so the flight usually ends just short of it)."""
        clear = self.swept_clear(task, start, goal, samples)
        blocked = jnp.argmin(clear)  # first blocked sample (0 if none: then all are clear)
        stop = jnp.where(jnp.all(clear), samples - 1, jnp.maximum(blocked - 1, 0))
        fraction = stop / (samples - 1)
        return start + fraction * (goal - start), fraction * jnp.linalg.norm(goal - start)

    def goal_distance(self, position, task) -> jax.Array:
        """f32[]: metres from `position` (scene frame) to the centre of task `task`'s goal
        instance (distractors of its category do not count)."""
        return jnp.linalg.norm(self.arrays.tasks.goal[task] - position)

    def render_frame(self, nav: NavState, camera: Camera):
        """(depth f32[H, W], labels u8[H, W], instances u8[H, W]) of `camera` at nav's pose: the
        frames the env maps and grounds from (`agent.world.SimWorld` observes through it)."""
        return self._render(nav, camera, True)

    def _render(self, nav: NavState, camera: Camera, instances: bool):
        """(depth, labels[, instances]) of the UAV's level camera `camera` at its pose."""
        scene_instances = self.arrays.instances if instances else None
        return render.render_indexed(
            self.arrays.labels,
            self.arrays.accel,
            self.arrays.tasks.scene[nav.task],
            make_pose(nav.position, nav.yaw),
            camera,
            self.scene_grid,
            self.config.render_params,
            scene_instances,
        )

    def _observe(self, nav: NavState, refresh: jax.Array):
        """Render at the pose and update the maps (attraction and exploration only if refresh);
        in "images" mode also keep the frame's `frame_image` (every frame, whatever refresh:
        each pixel's attraction is the updated map's at its depth point's voxel, i.e. the
        offline map's value there in offline mode, the closest-first mask score in online
        mode). Returns (nav, UpdateInfo, the frame grounding sees: () unless expose_frame)."""
        cfg = self.config
        tasks = self.arrays.tasks
        online = cfg.attraction == "online"
        # One march of the camera's rays renders the frame and marks it in the map grid.
        frame, marks = observe.render_and_mark(
            self.arrays.labels,
            self.arrays.accel,
            self.arrays.instances if online or cfg.expose_frame else None,
            tasks.scene[nav.task],
            make_pose(nav.position, nav.yaw),
            nav.origin,
            cfg.camera,
            self.scene_grid,
            cfg.grid,
            cfg.render_params,
            cfg.map_params,
        )
        depth = frame[0]
        map_pose = make_pose(nav.position - nav.origin, nav.yaw)
        if online:
            task = nav.task
            masks, scores = captions.perceive(
                frame[1],
                frame[2],
                depth,
                self.arrays.colours[tasks.scene[task]],
                tasks.target[task],
                tasks.colour[task],
                jax.random.fold_in(nav.key, 1),
                cfg.num_masks,
                cfg.perception,
                identity_key=nav.episode_key,
            )
            kwargs = {"masks": masks, "scores": scores}
        else:
            kwargs = {"offline_attr": self.arrays.offline_attr[nav.task]}
        updated, observed = maps.fold(
            nav.maps, marks, depth, map_pose, cfg.grid, cfg.map_params, **kwargs
        )
        merged = maps.MapState(
            attr=jnp.where(refresh, updated.attr, nav.maps.attr),
            attr_depth=jnp.where(refresh, updated.attr_depth, nav.maps.attr_depth),
            expl=jnp.where(refresh, updated.expl, nav.maps.expl),
            obst=updated.obst,
        )
        image = nav.image
        if cfg.observation == "images":
            image = map_frame_image(depth, updated.attr, map_pose, cfg)
        if not cfg.expose_frame:
            frame = ()
        elif cfg.detector_camera is not None:
            frame = self._render(nav, cfg.detector_camera, True)
        return nav._replace(maps=merged, image=image), observed, frame

    def _obs(self, nav: NavState) -> dict:
        cfg = self.config
        if cfg.observation == "images":
            state = _self_state(nav.position, nav.origin, nav.yaw, nav.steps, cfg)
            return {"image": nav.image, "state": state}
        return policy_observation(nav.maps, nav.position, nav.origin, nav.yaw, nav.steps, cfg)

    def _metrics(self, nav, observed) -> dict:
        # Per-step measurements only: the episode outcomes (success, collision, out of bounds,
        # truncation) are info flags, which the learner reports once, per finished episode.
        distance = self.goal_distance(nav.position, nav.task)
        return {
            "distance_to_target": distance,
            "closest_to_target": nav.closest,
            "visible_voxels": jnp.sum(observed.visible).astype(jnp.float32),
            "path_length": nav.path,
        }
