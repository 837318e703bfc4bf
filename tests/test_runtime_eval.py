"""`experiments.runtime_eval.fly_task`: one task of the tiny suite flown by the agent runtime
in the simulator and scored as eval.py scores its episodes. A policy that reads nothing (equal
logits: greedy, it always flies forward), a 16 x 16 camera, no detector camera, three
decisions at clock 0 keep the programs small and the flights instant."""

from __future__ import annotations

import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apex_jax.agent.perception import Frame, OraclePerception, PerceptionError
from apex_jax.agent.runtime import Episode, RuntimeConfig
from apex_jax.core.geometry import Camera
from apex_jax.core.maps import MapState
from apex_jax.experiments import evaluation, metrics, runtime_eval
from apex_jax.experiments.runtime_eval import fly_task
from apex_jax.sim.env import EnvConfig
from apex_jax.sim.splits import env_of, load_split

CAMERA = Camera(width=16, height=16, fov_deg=90.0, max_depth=100.0)
STEPS = 3
CONFIG = evaluation.EvalConfig(max_steps=STEPS, camera=CAMERA, detector_camera=None)

EVAL_ROW = {
    "method": str,
    "seed": int,
    "task": int,
    "seen": bool,
    "success": bool,
    "detected": bool,
    "oracle": bool,
    "ne_m": float,
    "spl": float,
    "path_m": float,
    "geodesic_m": float,
    "collided": bool,
    "out_of_bounds": bool,
    "safe_distance_m": float,
    "steps": int,
    "latency_s": float,
    "final_point": list,
}
"""The fields of a row of eval.py's episodes.jsonl (`evaluation.episode_rows`), in order, and
their JSON types."""


def fixed_logits(logits, obs):
    """A policy reading nothing: the same logits f32[6] for every observation."""
    batch = obs["state"].shape[0]
    return jnp.broadcast_to(logits, (batch, 6)), jnp.zeros(batch)


EQUAL = jax.tree_util.Partial(fixed_logits, jnp.zeros(6))
"""Equal logits: greedy, always action 0 (forward); sampled, uniform over the six actions."""
DESCEND = jax.tree_util.Partial(fixed_logits, jnp.eye(6)[5])
"""Always action 5 (descend 5 m). The logits are an array leaf: one compile for both."""


class Flight(NamedTuple):
    row: dict
    episode: Episode
    logs: list[str]
    decisions: list[tuple[Frame, MapState]]  # on_decision's arguments, call by call


@pytest.fixture(scope="module")
def suite(tiny_dir):
    """(the tiny suite's eval env as cli/run.py builds it, its loaded split)."""
    env_config = evaluation.eval_env_config(CONFIG, EnvConfig(num_masks=2))
    data = load_split(tiny_dir, "eval", env_config)
    return env_of(data, env_config), data


def fly(suite, task, mode="sync", seed=0, greedy=True, callbacks=True, policy=EQUAL) -> Flight:
    """fly_task of `task` with `policy` at clock 0, recording log lines and decisions."""
    env, data = suite
    logs, decisions = [], []
    runtime = RuntimeConfig(mode=mode, max_steps=STEPS, greedy=greedy, seed=seed)
    row, episode = fly_task(
        env,
        data,
        task,
        policy,
        CONFIG,
        runtime,
        clock=0.0,
        log=logs.append if callbacks else None,
        on_decision=(lambda frame, maps: decisions.append((frame, maps))) if callbacks else None,
    )
    return Flight(row, episode, logs, decisions)


@pytest.fixture(scope="module")
def flights(suite) -> dict[str, Flight]:
    """Three sync flights: "lost", task 0 forward, away from its goal (nothing grounded);
    "grounded", task 1 forward, towards it (grounded after the third move, within 10 m);
    "crashed", task 0 descending, into the ground on the second move."""
    return {
        "lost": fly(suite, 0),
        "grounded": fly(suite, 1),
        "crashed": fly(suite, 0, policy=DESCEND),
    }


def path_through(flight: Flight) -> float:
    """Metres along the straight segments through the poses on_decision saw (each decision's,
    then the newest at the end) and the episode's end (after any flight to a target, or where
    the blocked move ended)."""
    poses = [frame.position for frame, _ in flight.decisions]
    points = np.asarray([*poses, flight.episode.position], np.float64)
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def without_timing(row: dict) -> dict:
    return {name: value for name, value in row.items() if name != "latency_s"}


def test_the_row_is_an_eval_py_row(suite, flights):
    """The row has eval.py's fields in its order and JSON types, survives JSON unchanged,
    names method runtime-sync, the seed, the task and whether its scene was seen, and
    eval.py's reader (`record_from_rows`, `metrics.check_record`) takes it back."""
    env, _ = suite
    for flight in flights.values():
        row, task = flight.row, flight.row["task"]
        assert list(row) == list(EVAL_ROW)
        for name, kind in EVAL_ROW.items():
            assert type(row[name]) is kind, (name, row[name])
        assert len(row["final_point"]) == 3 and all(type(v) is float for v in row["final_point"])
        assert json.loads(json.dumps(row)) == row
        assert (row["method"], row["seed"]) == ("runtime-sync", 0)
        assert row["seen"] == bool(env.arrays.tasks.seen[task])
        record = evaluation.record_from_rows([row], env.arrays.tasks.goal, [task])
        values = metrics.episode_values(record)  # check_record inside: raises on a bad row
        assert values["NE"][0] == pytest.approx(row["ne_m"])
        assert values["SPL"][0] == pytest.approx(100.0 * row["spl"])
    assert [flights[name].row["task"] for name in ("lost", "grounded")] == [0, 1]
    assert [flights[name].row["seen"] for name in ("lost", "grounded")] == [True, False]


def test_the_metrics_are_the_episodes(suite, flights):
    """Steps, outcome flags, path (the sum of the flown segments, the flight to a grounded
    target included), safe distance and step latency are the Episode's; the final point is
    the grounded point or the end; NE is its distance to the goal, success NE within the
    task's success radius when grounded, SPL the geodesic over the path on success."""
    env, _ = suite
    radius = env.config.success_radius
    assert radius == CONFIG.success_radius == 10.0
    for flight in flights.values():
        row, episode, task = flight.row, flight.episode, flight.row["task"]
        assert row["steps"] == episode.steps
        assert (row["detected"], row["collided"], row["out_of_bounds"]) == (
            episode.detected,
            episode.collided,
            episode.out_of_bounds,
        )
        assert row["path_m"] == pytest.approx(episode.path, abs=1e-4)
        assert row["path_m"] == pytest.approx(path_through(flight), abs=1e-3)
        assert row["safe_distance_m"] == pytest.approx(min(episode.safe, episode.path), abs=1e-4)
        end = episode.point if episode.detected else episode.position
        np.testing.assert_allclose(row["final_point"], end, atol=1e-5)
        goal = np.asarray(env.arrays.tasks.goal[task], np.float64)
        ne = float(np.linalg.norm(np.asarray(row["final_point"]) - goal))
        assert row["ne_m"] == pytest.approx(ne, abs=1e-4)
        assert row["success"] == (episode.detected and ne <= radius)
        assert row["oracle"] or not row["success"]
        geodesic = float(env.arrays.tasks.geodesic[task])
        assert row["geodesic_m"] == pytest.approx(geodesic)
        spl = geodesic / max(geodesic, row["path_m"]) if row["success"] else 0.0
        assert row["spl"] == pytest.approx(spl, abs=1e-6)
        assert row["latency_s"] == pytest.approx(episode.step_latency_s()) and 0 < row["latency_s"]
    lost, grounded, crashed = (flights[name].row for name in ("lost", "grounded", "crashed"))
    assert not lost["detected"] and not lost["success"] and not lost["collided"]
    assert lost["steps"] == STEPS and lost["path_m"] == lost["safe_distance_m"] == 10.0 * STEPS
    assert grounded["detected"] and grounded["success"] and grounded["ne_m"] <= radius
    assert grounded["steps"] == STEPS and grounded["path_m"] > 10.0 * STEPS  # and the flight
    # two 5 m descents, the second into the ground: the path counts it, the safe distance not
    assert crashed["collided"] and not crashed["detected"] and crashed["steps"] == 2
    assert (crashed["path_m"], crashed["safe_distance_m"]) == pytest.approx((10.0, 5.0))


def test_the_same_seed_flies_the_same_flight(suite):
    """Sampled actions (greedy off) and perception noise draw from the seed: the same seed
    gives the same row (but the measured latency) and the same poses, with or without the
    callbacks; another seed samples other actions."""
    first = fly(suite, 0, seed=7, greedy=False)
    again = fly(suite, 0, seed=7, greedy=False, callbacks=False)
    other = fly(suite, 0, seed=8, greedy=False)
    assert first.row["seed"] == 7 and other.row["seed"] == 8
    assert without_timing(again.row) == without_timing(first.row)
    for name in ("detected", "path", "safe", "collided", "out_of_bounds", "steps", "flight_s"):
        assert getattr(again.episode, name) == getattr(first.episode, name), name
    np.testing.assert_array_equal(again.episode.position, first.episode.position)
    assert again.decisions == [] and again.logs == []

    def poses(flight):
        return [(*frame.position.tolist(), frame.yaw) for frame, _ in flight.decisions]

    assert poses(fly(suite, 0, seed=7, greedy=False)) == poses(first)
    assert poses(other) != poses(first)


def test_async_mode_is_named_and_scored_the_same_way(suite, flights):
    """mode async: method runtime-async, the row still the Episode's; the forward policy, which
    reads no map, flies the poses of the sync flight (its goal is behind it: nothing to
    ground)."""
    flight, lost = fly(suite, 0, mode="async"), flights["lost"]
    row, episode = flight.row, flight.episode
    assert list(row) == list(EVAL_ROW) and row["method"] == "runtime-async"
    assert (row["steps"], row["detected"]) == (episode.steps, episode.detected) == (STEPS, False)
    assert row["path_m"] == pytest.approx(episode.path) == pytest.approx(path_through(flight))
    assert without_timing(row) == {**without_timing(lost.row), "method": "runtime-async"}
    np.testing.assert_allclose(
        [frame.position for frame, _ in flight.decisions],
        [frame.position for frame, _ in lost.decisions],
    )


class FirstDescribeFails(OraclePerception):
    """The oracle backend, its first describe call failing like a server error."""

    def describe(self, frame, goal):
        if not getattr(self, "failed", False):
            self.failed = True
            raise PerceptionError("describe: server said 500")
        return super().describe(frame, goal)


def test_log_and_on_decision_reach_the_runtime(suite, flights, monkeypatch):
    """log gets the runtime's line for each failed model call (one failed describe: one line,
    the episode flown on, as the sync flights without failures log nothing); on_decision gets
    each decision's mapping frame, the first at the task's start, with the maps the policy
    read (after the failed describe: nothing explored yet), then the newest frame at the end."""
    monkeypatch.setattr(runtime_eval, "OraclePerception", FirstDescribeFails)
    failed = fly(suite, 0)
    assert failed.logs == ["mapping: PerceptionError: describe: server said 500"]
    assert [(worker, message) for worker, _, message in failed.episode.errors] == [
        ("mapping", "PerceptionError: describe: server said 500")
    ]
    assert without_timing(failed.row) == without_timing(flights["lost"].row)
    assert all(flown.logs == [] for flown in flights.values())

    env, _ = suite
    for flown in (failed, *flights.values()):
        decisions = flown.decisions
        assert len(decisions) == flown.episode.steps + 1
        indices = [frame.index for frame, _ in decisions]
        assert indices == sorted(indices) and len(set(indices[:-1])) == len(indices) - 1
        start = env.arrays.tasks.start[flown.row["task"]]
        np.testing.assert_allclose(decisions[0][0].position, start, atol=1e-5)
        for frame, maps in decisions:
            assert isinstance(frame, Frame) and frame.depth.shape == (CAMERA.height, CAMERA.width)
            assert isinstance(maps, MapState) and maps.attr.shape == env.config.grid.shape
    stale, mapped = (flown.decisions[0][1] for flown in (failed, flights["lost"]))
    assert not jnp.any(stale.expl) and bool(jnp.any(mapped.expl > 0))
    np.testing.assert_array_equal(stale.obst, mapped.obst)  # the action module's own map
