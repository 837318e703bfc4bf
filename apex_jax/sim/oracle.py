"""Routes on the action lattice: what an agent that knows where the goal is can fly.

With APEX's action set (`sim.motion`: forward 10 m, turns of 90 / 180 deg, 5 m up / down) and a
cardinal start heading, the UAV only ever stands on the lattice start + (10 i, 10 j, 5 k) metres
with heading yaw0 + h * 90 deg. `lattice_routes` finds, by breadth-first search over these
(node, heading) states, the fewest actions that reach each state from the start without a
collision (the environment's swept check, `motion.swept_clear`) and without leaving the map
region (nodes whose map-frame position lies outside the episode grid are not part of the
lattice). `route` replays the search as an action sequence.

The dataset builder uses it to certify that every task is solvable within the step budget (a
route to a pose from which the goal instance is seen, `sim.tasks`), and the evaluation's oracle
agent flies that route. Host-side NumPy, with the edge checks batched through JAX.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core.geometry import GridSpec
from apex_jax.sim import motion

_FORWARD, _LEFT, _RIGHT, _AROUND, _UP, _DOWN = range(6)
_STEP_XY, _STEP_Z = 10.0, 5.0
UNREACHED = -1


class Routes(NamedTuple):
    """The lattice of one start (NumPy arrays; node axes I, J, K, heading axis H = 4).

    positions: f64[I, J, K, 3] node positions (scene frame, m). headings: f64[4] yaw of heading
    h (rad, yaw0 + h pi/2). start: (i, j, k) of the start node. actions: i32[I, J, K, 4] fewest
    actions from the start state (start node, heading 0) to each state, UNREACHED (-1) where no
    collision-free sequence inside the map gets there. forward_ok: bool[I, J, K, 4], the forward
    move of each state is clear (its end is a node); up_ok, down_ok: bool[I, J, K], the vertical
    moves of each node are clear.
    """

    positions: np.ndarray
    headings: np.ndarray
    start: tuple[int, int, int]
    actions: np.ndarray
    forward_ok: np.ndarray
    up_ok: np.ndarray
    down_ok: np.ndarray


def _node_range(origin: float, extent: float, step: float) -> range:
    """Offsets n with n * step inside [origin, origin + extent) (map frame, m)."""
    return range(math.ceil(origin / step - 1e-9), math.ceil((origin + extent) / step - 1e-9))


def _directions(yaw0: float) -> np.ndarray:
    """i32[4, 2] lattice steps of the four headings (rounded unit vectors of yaw0 + h pi/2)."""
    angles = yaw0 + np.arange(4) * math.pi / 2
    return np.rint(np.stack([np.cos(angles), np.sin(angles)], axis=1)).astype(np.int32)


@functools.partial(jax.jit, static_argnames=("grid", "count", "drone_radius"))
def _segments_clear(accel, scene, starts, ends, grid, count, drone_radius):
    return jax.vmap(
        lambda a, b: jnp.all(motion.swept_clear(accel, scene, grid, a, b, count, drone_radius))
    )(starts, ends)


def lattice_routes(
    accel,
    scene: int,
    scene_grid: GridSpec,
    start,
    yaw: float,
    map_grid: GridSpec,
    drone_radius: float = motion.DRONE_RADIUS,
    sweep_step: float = motion.SWEEP_STEP,
) -> Routes:
    """Breadth-first search over the APEX action lattice of one start (module docstring).

    accel: u8[S, X, Y, Z, 4] render acceleration stack (`render.build_accel`); scene: index into
    it; scene_grid: the scene's grid; start: f[3] scene frame (m); yaw: start heading (rad, a
    multiple of pi/2); map_grid: the episode's map grid in the start-centred map frame (the
    lattice covers the nodes inside it). drone_radius, sweep_step: the environment's collision
    model (`EnvConfig`).
    """
    start = np.asarray(start, np.float64)
    ranges = [
        _node_range(map_grid.origin[a], map_grid.extent[a], step)
        for a, step in enumerate((_STEP_XY, _STEP_XY, _STEP_Z))
    ]
    offsets = np.stack(
        np.meshgrid(*[np.arange(r.start, r.stop) for r in ranges], indexing="ij"), axis=-1
    )
    positions = start + offsets * np.array([_STEP_XY, _STEP_XY, _STEP_Z])
    shape = positions.shape[:3]
    origin = (-ranges[0].start, -ranges[1].start, -ranges[2].start)
    directions = _directions(yaw)
    moves = [np.array([*d * _STEP_XY, 0.0]) for d in directions] + [
        np.array([0.0, 0.0, _STEP_Z]),
        np.array([0.0, 0.0, -_STEP_Z]),
    ]
    count = motion.sweep_samples("apex", sweep_step)
    ends = np.stack([positions + m for m in moves], axis=3)  # [I, J, K, 6, 3]
    starts = np.broadcast_to(positions[:, :, :, None], ends.shape).reshape(-1, 3)
    clear = _segments_clear(
        jnp.asarray(accel),
        jnp.int32(scene),
        jnp.asarray(starts, jnp.float32),
        jnp.asarray(ends.reshape(-1, 3), jnp.float32),
        grid=scene_grid,
        count=count,
        drone_radius=drone_radius,
    )
    clear = np.array(clear).reshape(*shape, 6)
    steps = [(*d, 0) for d in directions] + [(0, 0, 1), (0, 0, -1)]
    for m, step in enumerate(steps):  # a move must end on a node of the lattice
        inside = np.ones(shape, bool)
        for axis, s in enumerate(step):
            index = np.arange(shape[axis]) + s
            ok = (index >= 0) & (index < shape[axis])
            inside &= ok.reshape([-1 if a == axis else 1 for a in range(3)])
        clear[..., m] &= inside
    forward_ok, up_ok, down_ok = clear[..., :4], clear[..., 4], clear[..., 5]
    actions = _search(forward_ok, up_ok, down_ok, directions, origin)
    return Routes(
        positions=positions,
        headings=yaw + np.arange(4) * math.pi / 2,
        start=origin,
        actions=actions,
        forward_ok=forward_ok,
        up_ok=up_ok,
        down_ok=down_ok,
    )


def _shift(x: np.ndarray, step) -> np.ndarray:
    """x moved by `step` (per axis) with zero fill: out[n + step] = x[n]."""
    out = np.zeros_like(x)
    src, dst = [], []
    for s, n in zip(step, x.shape, strict=False):
        src.append(slice(max(0, -s), n - max(0, s)))
        dst.append(slice(max(0, s), n - max(0, -s)))
    out[tuple(dst)] = x[tuple(src)]
    return out


def _search(forward_ok, up_ok, down_ok, directions, origin) -> np.ndarray:
    shape = forward_ok.shape
    actions = np.full(shape, UNREACHED, np.int32)
    frontier = np.zeros(shape, bool)
    frontier[(*origin, 0)] = True
    level = 0
    while frontier.any():
        actions[frontier] = level
        reached = np.zeros(shape, bool)
        for h in range(4):
            moved = _shift(frontier[..., h] & forward_ok[..., h], (*directions[h], 0))
            reached[..., h] |= moved
        for turn in (1, -1, 2):
            reached |= np.roll(frontier, turn, axis=3)
        reached |= _shift(frontier & up_ok[..., None], (0, 0, 1, 0))
        reached |= _shift(frontier & down_ok[..., None], (0, 0, -1, 0))
        frontier = reached & (actions == UNREACHED)
        level += 1
    return actions


def route(routes: Routes, node: tuple[int, int, int], heading: int) -> list[int]:
    """The APEX action ids (`motion.APEX_ACTIONS`) of a shortest sequence from the start state to
    state (node, heading); raises ValueError if it is unreached. Among equally short sequences
    the search prefers, walking back from the end, forward, then turns, then vertical moves."""
    node, h = (int(node[0]), int(node[1]), int(node[2])), int(heading) % 4
    if routes.actions[(*node, h)] == UNREACHED:
        raise ValueError(f"state {node}, heading {h} is not reachable")
    directions = _directions(float(routes.headings[0]))
    shape = routes.actions.shape[:3]
    out: list[int] = []

    def at(n, hh):
        if not all(0 <= c < s for c, s in zip(n, shape, strict=True)):
            return UNREACHED
        return int(routes.actions[(*n, hh)])

    while routes.actions[(*node, h)] > 0:
        want = routes.actions[(*node, h)] - 1
        prev = (node[0] - directions[h][0], node[1] - directions[h][1], node[2])
        if at(prev, h) == want and routes.forward_ok[(*prev, h)]:
            out.append(_FORWARD)
            node = prev
            continue
        for action, turn in ((_LEFT, 1), (_RIGHT, -1), (_AROUND, 2)):
            if at(node, (h - turn) % 4) == want:
                out.append(action)
                h = (h - turn) % 4
                break
        else:
            below, above = (node[0], node[1], node[2] - 1), (node[0], node[1], node[2] + 1)
            if at(below, h) == want and routes.up_ok[below]:
                out.append(_UP)
                node = below
            elif at(above, h) == want and routes.down_ok[above]:
                out.append(_DOWN)
                node = above
            else:  # pragma: no cover - the search's levels always leave a predecessor
                raise RuntimeError("inconsistent lattice search")
    return out[::-1]


__all__ = ["UNREACHED", "Routes", "lattice_routes", "route"]
