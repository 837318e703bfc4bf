"""UAV motion in a scene: the discrete action sets and the swept collision check.

One source of truth for how an action moves the UAV and whether a move is blocked, shared by the
environment (`env.AerialObjectNav.step`), the evaluation runner's straight flights and the
offline route planner (`sim.oracle`).

Action sets: each action is (forward m, left m, up m, turn rad) in the body frame of the pose it
starts from. APEX's Discrete(6) (the authors' code): forward 10 m, turn left / right
90 deg, turn 180 deg, ascend 5 m, descend 5 m; headings stay cardinal. UAV-ON's fixed mode: 5 m
horizontal, 2 m vertical, 15 deg turns, and stop.

Collision (docs/architecture.md, "Simulator"): the UAV is a cube of half-size `drone_radius`;
a move is swept in samples along its segment and is blocked when a solid voxel lies within
ceil(drone_radius / voxel) voxels (Chebyshev) of a sample's voxel, read from channel 0 of the
render acceleration structure (`sim.render.build_accel`: the capped 3D Chebyshev distance to the
nearest solid voxel). Samples outside the scene are clear (leaving the map is judged apart).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from apex_jax.core.geometry import GridSpec, world_to_grid

APEX_ACTIONS = ("forward", "turn_left", "turn_right", "turn_around", "ascend", "descend")
_APEX_MOVES = (
    (10.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, math.pi / 2),
    (0.0, 0.0, 0.0, -math.pi / 2),
    (0.0, 0.0, 0.0, math.pi),
    (0.0, 0.0, 5.0, 0.0),
    (0.0, 0.0, -5.0, 0.0),
)
UAV_ON_ACTIONS = (
    "forward",
    "left",
    "right",
    "ascend",
    "descend",
    "rotate_left",
    "rotate_right",
    "stop",
)
_UAV_ON_MOVES = (
    (5.0, 0.0, 0.0, 0.0),
    (0.0, 5.0, 0.0, 0.0),
    (0.0, -5.0, 0.0, 0.0),
    (0.0, 0.0, 2.0, 0.0),
    (0.0, 0.0, -2.0, 0.0),
    (0.0, 0.0, 0.0, math.pi / 12),
    (0.0, 0.0, 0.0, -math.pi / 12),
    (0.0, 0.0, 0.0, 0.0),
)
DRONE_RADIUS = 1.0
"""Half-size (m) of the cube the UAV occupies in the swept collision check."""

SWEEP_STEP = 0.25
"""Metres between samples of the swept collision check along the longest move."""

ACTION_SETS: dict[str, tuple[tuple[str, ...], tuple[tuple[float, float, float, float], ...]]] = {
    "apex": (APEX_ACTIONS, _APEX_MOVES),
    "uav-on": (UAV_ON_ACTIONS, _UAV_ON_MOVES),
}
"""name -> (action names, (forward m, left m, up m, turn rad) per action)."""


def longest_move(action_set: str) -> float:
    """Metres of the longest displacement of any action of `action_set`."""
    return max(math.hypot(*move[:3]) for move in ACTION_SETS[action_set][1])


def sweep_samples(action_set: str, sweep_step: float) -> int:
    """Samples of a swept check that covers the set's longest move every `sweep_step` metres."""
    return int(math.ceil(longest_move(action_set) / sweep_step)) + 1


def apply_move(move: jax.Array, position: jax.Array, yaw: jax.Array):
    """Where move f32[4] (forward, left, up m; turn rad) takes a UAV at position f32[3] (m) with
    heading yaw (rad): (position f32[3], yaw f32[] wrapped to (-pi, pi], metres flown f32[])."""
    forward, left, up, turn = move[0], move[1], move[2], move[3]
    cos, sin = jnp.cos(yaw), jnp.sin(yaw)
    delta = jnp.stack([forward * cos - left * sin, forward * sin + left * cos, up])
    new_yaw = jnp.arctan2(jnp.sin(yaw + turn), jnp.cos(yaw + turn))
    return position + delta, new_yaw, jnp.linalg.norm(delta)


def swept_clear(
    accel: jax.Array,
    scene: jax.typing.ArrayLike,
    grid: GridSpec,
    start: jax.Array,
    end: jax.Array,
    count: int,
    drone_radius: float,
) -> jax.Array:
    """bool[count]: is the drone cube clear of solid voxels at each of `count` evenly spaced
    samples of the segment start -> end (f32[3], scene frame, m)?

    accel: u8[S, X, Y, Z, 4] render acceleration structures of a scene stack (channel 0 used);
    scene: i32[] index into it; grid: the scene grid (`scenes.grid`). A sample is blocked when a
    solid voxel lies within ceil(drone_radius / voxel) voxels (Chebyshev) of its voxel; samples
    outside the scene are clear. Pure and vmappable over scenes and segments.
    """
    t = jnp.linspace(0.0, 1.0, count)[:, None]
    samples = world_to_grid(start + t * (end - start), grid)
    ijk = jnp.floor(samples).astype(jnp.int32)
    inside = jnp.all((ijk >= 0) & (ijk < jnp.asarray(grid.shape)), axis=-1)
    ijk = jnp.clip(ijk, 0, jnp.asarray(grid.shape) - 1)
    clearance = accel[scene, ijk[:, 0], ijk[:, 1], ijk[:, 2], 0]
    reach = math.ceil(drone_radius / grid.voxel_size)
    return ~(inside & (clearance <= reach))


__all__ = [
    "ACTION_SETS",
    "APEX_ACTIONS",
    "DRONE_RADIUS",
    "SWEEP_STEP",
    "UAV_ON_ACTIONS",
    "apply_move",
    "longest_move",
    "swept_clear",
    "sweep_samples",
]
