"""Baseline action rules: random, frontier-based exploration (FBE) and APEX's heuristic.

Every rule is an `Action`: `act(env, key, state) -> i32[]`, a pure jittable function of one
environment's brax `State` (it reads `state.pipeline_state`, a `NavState`); batch it with
`jax.vmap(act, in_axes=(None, 0, 0))` (`agent.actors.baseline_actor`). The evaluation methods
that fly them are registered in `agent.methods`; a rule with other parameters is a
`functools.partial` over `params`.

The planners know only the agent's maps, never the scene: a move is unsafe when its segment
enters a voxel of the obstacle map or leaves the map grid (`safe_moves`). Positions are handled in
the map frame (scene position - `nav.origin`), the frame of the maps and of `env.config.grid`.

- `random_action`: uniform over the action set (APEX's set has no stop action; the evaluation
  method "random", the paper's random agent, adds one: `agent.actors.random_stop_actor`).
- `safe_random_action` (method "safe-random"): a random walk that only avoids what the obstacle
  map marks: uniform over the actions `safe_moves` allows (a rule that knows nothing of the
  goal, and never crashes into what it has seen).
- `straight_action` ("straight"): the first action of the set (forward) forever.
- `frontier_action` ("fbe", Yamauchi 1997): fly toward the nearest frontier between known-free
  and unknown space.
- `heuristic_action` ("heuristic", paper appendix C, algorithm "Heuristic Action Decision"): the
  action whose simulated next view promises the highest dense reward (eq. 5-7) under the
  current maps.
- `attraction_peak`: the target of the "w/o target grounding" ablation (the attraction map's
  highest activation).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp

from apex_jax.core import geometry, rewards
from apex_jax.core.geometry import Camera, GridSpec
from apex_jax.core.maps import MapState, UpdateInfo
from apex_jax.core.raycast import max_traversal_steps, walk_voxels
from apex_jax.sim.brax_api import State
from apex_jax.sim.env import AerialObjectNav, NavState
from apex_jax.sim.motion import ACTION_SETS

__all__ = [
    "Action",
    "attraction_peak",
    "frontier_action",
    "frontier_target",
    "FrontierParams",
    "frontiers",
    "heuristic_action",
    "HeuristicParams",
    "predicted_rewards",
    "predicted_view",
    "random_action",
    "safe_moves",
    "safe_random_action",
    "straight_action",
]

Action = Callable[[AerialObjectNav, jax.Array, State], jax.Array]


@dataclasses.dataclass(frozen=True)
class FrontierParams:
    """FBE constants (hashable).

    exclude_radius: metres (5, half of APEX's 10 m forward step); frontier voxel centres closer
    than this to the UAV are ignored. A move cannot bring the UAV much closer to them, so chasing
    them makes it oscillate around its own voxel; they are cleared by the frames it takes anyway.
    heading_weight: metres per radian (1) of the penalty on the angle between the heading after
    the move and the direction to the frontier. It only breaks ties between moves that leave the
    distance (nearly) unchanged, i.e. it makes the UAV turn toward a frontier that forward flight
    does not approach; a move that gains more than heading_weight * pi metres beats any turn.
    """

    exclude_radius: float = 5.0
    heading_weight: float = 1.0


@dataclasses.dataclass(frozen=True)
class HeuristicParams:
    """Heuristic constants (hashable); the reward constants come from env.config.reward_params.

    occlusion: True (default) hides a predicted voxel when the segment from the simulated camera
    to its centre crosses a known obstacle voxel before reaching it (exact traversal,
    `raycast.walk_voxels`); unknown space never occludes, so the prediction is optimistic. False
    counts every voxel in the frustum, as through glass.
    """

    occlusion: bool = True


def _first_turn(env: AerialObjectNav) -> int:
    """Id of the first pure rotation of the action set (APEX: turn_left)."""
    moves = ACTION_SETS[env.config.action_set][1]
    return next(i for i, move in enumerate(moves) if move[:3] == (0.0, 0.0, 0.0) and move[3])


def random_action(env: AerialObjectNav, key: jax.Array, state: State) -> jax.Array:
    """Uniform random actions: an action id i32[] uniform in [0, action_size) (the paper's
    random agent without its stop action, which `agent.actors.random_stop_actor` adds).

    `state` is unused; the rule only draws from `key`.
    """
    del state
    return jax.random.randint(key, (), 0, env.action_size, dtype=jnp.int32)


def safe_random_action(env: AerialObjectNav, key: jax.Array, state: State) -> jax.Array:
    """A random walk that avoids the obstacle map: an action id i32[] uniform over the actions
    that `safe_moves` allows (never empty: rotations are always safe)."""
    nav: NavState = state.pipeline_state  # pyright: ignore[reportAssignmentType]  # see NavState
    safe = safe_moves(env, nav)
    return jax.random.categorical(key, jnp.where(safe, 0.0, -jnp.inf)).astype(jnp.int32)


def straight_action(env: AerialObjectNav, key: jax.Array, state: State) -> jax.Array:
    """Straight flight: action 0 (forward in both action sets) at every decision, i32[]."""
    del env, key, state
    return jnp.int32(0)


def safe_moves(env: AerialObjectNav, nav: NavState) -> jax.Array:
    """IsUnsafe of algorithm "Heuristic Action Decision", negated: bool[A], True where safe.

    A move (action with a non-zero displacement, `env.candidate_moves`) is unsafe when its
    segment, traversed exactly voxel by voxel (`raycast.walk_voxels`, map frame), enters a voxel
    with obst set, or when its start or end lies outside the map grid. The UAV's current voxel
    does not count: with 5 m voxels a depth point often falls in it (a tree top, the ground),
    and counting it would forbid every move, i.e. trap the UAV. Pure rotations never move and
    are always safe, so the safe set is never empty. Uses the agent's maps, not the scene.
    """
    grid = env.config.grid
    positions, _, metres = env.candidate_moves(nav)
    start = nav.position - nav.origin
    ends = positions - nav.origin
    longest = max(math.hypot(*move[:3]) for move in ACTION_SETS[env.config.action_set][1])
    path = walk_voxels(
        jnp.broadcast_to(start, ends.shape), ends, grid, max_traversal_steps(grid, longest)
    )  # [steps, A]
    own_ijk, start_inside = geometry.world_to_voxel(start, grid)
    _, end_inside = geometry.world_to_voxel(ends, grid)
    own = geometry.ravel_voxel(own_ijk, grid)
    obst = jnp.append(nav.maps.obst.ravel().astype(jnp.bool_), False)  # slot num_voxels: no voxel
    blocked = jnp.any(obst[path] & (path != own), axis=0)
    return (metres == 0) | (start_inside & end_inside & ~blocked)


def frontiers(maps: MapState) -> jax.Array:
    """Frontier voxels (Yamauchi 1997) of one env's maps: bool[X, Y, Z].

    Known free: expl > 0 and not obst. Unknown: expl == 0, not obst and attr_depth = +inf (no
    frame has ever reached it). A frontier is a known-free voxel with at least one unknown
    6-neighbour inside the grid; the outside of the grid is not unknown (the UAV may not go there).
    """
    obst = maps.obst.astype(jnp.bool_)
    free = (maps.expl > 0) & ~obst
    unknown = jnp.pad((maps.expl == 0) & ~obst & jnp.isinf(maps.attr_depth), 1)
    near_unknown = jnp.zeros_like(free)
    for axis in range(3):
        for shift in (-1, 1):  # the unknown neighbour at -1 / +1 along `axis`, in padded indices
            offset = [1 + shift * (a == axis) for a in range(3)]
            near_unknown |= unknown[
                tuple(slice(o, o + n) for o, n in zip(offset, free.shape, strict=True))
            ]
    return free & near_unknown


def frontier_target(
    maps: MapState, position: jax.Array, grid: GridSpec, params: FrontierParams = FrontierParams()
) -> tuple[jax.Array, jax.Array]:
    """The FBE goal: the nearest frontier voxel centre to `position` (f32[3], map frame, m).

    Euclidean distance between voxel centre and UAV; centres closer than params.exclude_radius
    are skipped; ties go to the lowest flat (C-order) index. Returns (point f32[3] map frame,
    found bool[]); point is voxel 0's centre when nothing qualifies (found False).
    """
    centres = geometry.voxel_centers(grid).reshape(-1, 3)
    distance = jnp.linalg.norm(centres - position, axis=-1)
    eligible = frontiers(maps).ravel() & (distance >= params.exclude_radius)
    best = jnp.argmin(jnp.where(eligible, distance, jnp.inf))
    return centres[best], jnp.any(eligible)


def frontier_action(
    env: AerialObjectNav, key: jax.Array, state: State, params: FrontierParams = FrontierParams()
) -> jax.Array:
    """Frontier-based exploration (paper, baselines; Yamauchi 1997): an action id i32[].

    Goal: `frontier_target` from the UAV's map-frame position. Each safe action is scored by
    |goal - p'| + heading_weight * angle(heading', goal - p') (m; p' the position after the move,
    heading' the horizontal unit heading after it, the angle in [0, pi] against the 3D
    direction), unsafe ones by +inf; the lowest score wins, ties to the lowest id. Without any
    frontier: forward if safe, else the first pure turn (APEX: turn_left). `key` is unused.
    """
    del key
    nav: NavState = state.pipeline_state  # pyright: ignore[reportAssignmentType]  # see NavState
    positions, yaws, _ = env.candidate_moves(nav)
    goal, found = frontier_target(nav.maps, nav.position - nav.origin, env.config.grid, params)
    gap = goal - (positions - nav.origin)
    distance = jnp.linalg.norm(gap, axis=-1)
    heading = jnp.stack([jnp.cos(yaws), jnp.sin(yaws), jnp.zeros_like(yaws)], axis=-1)
    cosine = jnp.sum(heading * gap, axis=-1) / jnp.maximum(distance, 1e-6)
    angle = jnp.arccos(jnp.clip(cosine, -1.0, 1.0))
    safe = safe_moves(env, nav)
    score = jnp.where(safe, distance + params.heading_weight * angle, jnp.inf)
    forward = env.action_names.index("forward")
    fallback = jnp.where(safe[forward], forward, _first_turn(env))
    return jnp.where(found, jnp.argmin(score), fallback).astype(jnp.int32)


def predicted_view(
    maps: MapState,
    position: jax.Array,
    yaw: jax.Array,
    camera: Camera,
    grid: GridSpec,
    params: rewards.RewardParams,
    occlusion: bool = True,
) -> UpdateInfo:
    """Simulate(a, s, M) of algorithm "Heuristic Action Decision": the `UpdateInfo` a frame from
    pose (position f32[3] map frame m, yaw f32[] rad, level camera) is predicted to produce.

    visible: voxels whose centre projects into the image (`geometry.project`, in front of the
    camera) and lies closer than params.d_thresh metres, minus, with `occlusion`, those behind a
    known obstacle voxel (see `HeuristicParams`). hit: the visible obstacle voxels. distance:
    centre-to-camera metres. Voxels farther than d_thresh earn no dense reward (eq. 5-6), so the
    camera's and the map's longer ranges do not matter. Shapes are the grid's (X, Y, Z).
    """
    centres = geometry.voxel_centers(grid).reshape(-1, 3)
    pixels, depth = geometry.project(centres, geometry.make_pose(position, yaw), camera)
    in_image = (
        (depth > 0)
        & (pixels[:, 0] >= 0)
        & (pixels[:, 0] < camera.width)
        & (pixels[:, 1] >= 0)
        & (pixels[:, 1] < camera.height)
    )
    distance = jnp.linalg.norm(centres - position, axis=-1)
    visible = in_image & (distance < params.d_thresh)
    obst = maps.obst.ravel().astype(jnp.bool_)
    if occlusion:
        # Segments longer than d_thresh are cut short here, but those voxels are not visible.
        path = walk_voxels(
            jnp.broadcast_to(position, centres.shape),
            centres,
            grid,
            max_traversal_steps(grid, params.d_thresh),
        )  # [steps, V]
        blocked = jnp.append(obst, False)[path] & (path != jnp.arange(grid.num_voxels))
        visible &= ~jnp.any(blocked, axis=0)
    return UpdateInfo(
        visible.reshape(grid.shape),
        (visible & obst).reshape(grid.shape),
        distance.reshape(grid.shape),
    )


def predicted_rewards(
    env: AerialObjectNav, nav: NavState, params: HeuristicParams = HeuristicParams()
) -> jax.Array:
    """R[a] of algorithm "Heuristic Action Decision": f32[A] predicted dense reward per action.

    Safe actions: eq. 7 without the sparse term, W_attr R_attr(s') + alpha R_expl(s'), with
    R_attr (eq. 5) and R_expl (eq. 6) from `rewards` over `predicted_view` at the simulated pose
    s' and the current maps (attraction scores of a new frame cannot be known, so the map's are
    used). Unsafe actions (`safe_moves`): -inf. Constants: env.config.reward_params.
    """
    cfg = env.config
    # The map's scores stand in for the new frame's, so a gain-only R_attr would always be 0.
    reward_params = dataclasses.replace(cfg.reward_params, attr_once=False)
    positions, yaws, _ = env.candidate_moves(nav)

    def value(position, yaw):
        info = predicted_view(
            nav.maps,
            position - nav.origin,
            yaw,
            cfg.camera,
            cfg.grid,
            reward_params,
            params.occlusion,
        )
        r_attr = rewards.attraction_reward(nav.maps.attr, info, reward_params)
        r_expl = rewards.exploration_reward(nav.maps.expl, info, reward_params)
        return rewards.total_reward(r_attr, r_expl, 0.0, reward_params)

    return jnp.where(safe_moves(env, nav), jax.vmap(value)(positions, yaws), -jnp.inf)


def heuristic_action(
    env: AerialObjectNav, key: jax.Array, state: State, params: HeuristicParams = HeuristicParams()
) -> jax.Array:
    """Heuristic Action Decision (paper appendix C): argmax_a R[a] of `predicted_rewards`, i32[].

    Ties go to the lowest id. Pure rotations are always safe, so the argmax never lands on an
    unsafe (-inf) action while a safe one exists. Deterministic: `key` is unused.
    """
    del key
    nav: NavState = state.pipeline_state  # pyright: ignore[reportAssignmentType]  # see NavState
    return jnp.argmax(predicted_rewards(env, nav, params)).astype(jnp.int32)


def attraction_peak(maps: MapState, grid: GridSpec) -> tuple[jax.Array, jax.Array]:
    """Goal of the "w/o target grounding" ablation: the attraction map's highest activation.

    Returns (point f32[3], the centre of the highest-scoring voxel in the map frame, m;
    score f32[]). Ties go to the lowest flat (C-order) index; an empty map gives voxel 0's centre
    with score 0, so callers should check the score.
    """
    flat = jnp.argmax(maps.attr.ravel())
    ijk = jnp.stack(jnp.unravel_index(flat, grid.shape))
    return geometry.voxel_center(ijk, grid), maps.attr.ravel()[flat]
