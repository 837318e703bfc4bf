"""The agent runtime (`apex_jax.agent.runtime`): the shared map versions, the oracle perception
against the simulator's, the sync runtime against `eval.py`'s runner, and the async workers
under slow, failing and hanging backends."""

from __future__ import annotations

import json
import threading
import time

import imageio.v2 as imageio
import jax
import numpy as np
import pytest

from apex_jax.agent import actors
from apex_jax.agent.exchange import Latest
from apex_jax.agent.perception import (
    Caption,
    Combined,
    Frame,
    Goal,
    Latency,
    OraclePerception,
    Perception,
    PerceptionError,
    box_point,
)
from apex_jax.agent.policy import init_policy, load_policy, save_policy
from apex_jax.agent.runtime import Runtime, RuntimeConfig
from apex_jax.agent.world import FlightModel, SimWorld, World
from apex_jax.core.geometry import Camera, make_pose
from apex_jax.experiments import evaluation, video
from apex_jax.experiments.training import policy_config
from apex_jax.ppo import normalize
from apex_jax.sim.env import AerialObjectNav, EnvConfig, policy_observation
from apex_jax.sim.perception.captions import PerceptionParams, perceive
from apex_jax.sim.perception.detector import DetectorParams, detect
from apex_jax.sim.tasks import load_dataset

CAMERA = Camera(width=32, height=32, fov_deg=90.0, max_depth=100.0)
DETECTOR = Camera(width=48, height=48, fov_deg=90.0, max_depth=100.0)
STEPS = 8
EVAL = evaluation.EvalConfig(
    max_steps=STEPS, camera=CAMERA, detector_camera=DETECTOR, detector=DetectorParams.exact()
)


@pytest.fixture(scope="module")
def env(tiny_dir):
    config = evaluation.eval_env_config(EVAL, EnvConfig(perception=PerceptionParams.exact()))
    return AerialObjectNav(load_dataset(tiny_dir), "eval", config)


def untrained_policy(env, folder, seed: int):
    config = policy_config(env)
    path = folder / f"policy{seed}.npz"
    obs = env.reset(jax.random.PRNGKey(0)).obs
    save_policy(
        path, init_policy(jax.random.PRNGKey(seed), config), normalize.stats_init(obs), config, True
    )
    return load_policy(path)[0]


@pytest.fixture(scope="module")
def policy(env, tmp_path_factory):
    return untrained_policy(env, tmp_path_factory.mktemp("policy"), 4)


def goal_of(env, task: int) -> Goal:
    tasks = env.arrays.tasks
    return Goal(f"task {task}", int(tasks.target[task]), int(tasks.colour[task]))


def oracle(env, task: int, **kwargs) -> OraclePerception:
    scene = int(env.arrays.tasks.scene[task])
    options = {"perception": env.config.perception, "detector": EVAL.detector, **kwargs}
    return OraclePerception(np.asarray(env.arrays.colours[scene]), env.config.num_masks, **options)


# ------------------------------------------------------------------------------------------
# The shared maps
# ------------------------------------------------------------------------------------------


def test_readers_never_see_a_torn_version():
    store = Latest({"values": np.zeros(4096, np.float32), "checksum": 0.0})
    done = threading.Event()
    torn, reads = [], [0]

    def write():
        for v in range(1, 3000):
            values = np.full(4096, v, np.float32)
            store.publish({"values": values, "checksum": float(values.sum())}, stamp=v)
        done.set()

    def read():
        while not done.is_set():
            version = store.latest()
            value = version.value
            if float(value["values"].sum()) != value["checksum"] or (
                version.number and version.stamp != version.number
            ):
                torn.append(version.number)
            reads[0] += 1

    readers = [threading.Thread(target=read) for _ in range(3)]
    for thread in readers:
        thread.start()
    write()
    for thread in readers:
        thread.join()
    assert not torn and reads[0] > 0
    assert store.latest().number == 2999


def test_published_versions_are_frozen_and_have_one_writer():
    store = Latest(np.zeros(3))
    published = np.ones(3)
    store.publish(published)
    with pytest.raises(ValueError):
        published[0] = 5.0  # the version a reader may hold cannot change under it
    errors = []
    other = threading.Thread(target=lambda: errors.append(_publish_error(store)))
    other.start()
    other.join()
    assert errors == ["RuntimeError"]


def _publish_error(store: Latest) -> str:
    try:
        store.publish(np.zeros(3))
    except RuntimeError as error:
        return type(error).__name__
    return "none"


# ------------------------------------------------------------------------------------------
# The oracle backend is the simulator's perception
# ------------------------------------------------------------------------------------------


def test_oracle_masks_scores_and_boxes_equal_the_simulators(env):
    world = SimWorld(env, 0, jax.random.PRNGKey(0))
    mapping, grounding = world.observe()
    goal = goal_of(env, 0)
    for seed in (None, 5):
        backend = oracle(env, 0, latency=Latency.zero(), seed=seed, perception=PerceptionParams())
        captions = backend.describe(mapping, goal)
        masks = backend.segment(mapping, captions)
        key = identity = None
        if seed is not None:
            root = jax.random.PRNGKey(seed)
            key, identity = jax.random.fold_in(jax.random.fold_in(root, 1), mapping.index), root
        want_masks, want_scores = perceive(
            mapping.labels,
            mapping.instances,
            mapping.depth,
            backend.colour_table,
            goal.class_id,
            goal.colour_id,
            key,
            env.config.num_masks,
            PerceptionParams(),
            identity_key=identity,
        )
        np.testing.assert_array_equal(masks, np.asarray(want_masks))
        np.testing.assert_array_equal([c.score for c in captions], np.asarray(want_scores))
        assert all(c.text for c, m in zip(captions, masks, strict=True) if m.any())
    boxes = oracle(env, 0, latency=Latency.zero()).detect(grounding, goal)
    found = detect(
        grounding.labels,
        grounding.instances,
        grounding.depth,
        np.asarray(env.arrays.colours[int(env.arrays.tasks.scene[0])]),
        goal.class_id,
        goal.colour_id,
        make_pose(grounding.position, grounding.yaw),
        DETECTOR,
        None,
        EVAL.detector,
    )
    assert len(boxes) == int(found.found)
    if boxes:
        np.testing.assert_allclose(boxes[0].point, np.asarray(found.point))
    assert isinstance(oracle(env, 0), Perception) and isinstance(world, World)


def test_oracle_segments_another_models_captions_by_their_text(env):
    """A served VLM's captions carry no ref: the oracle segments "<colour> <class>" texts to
    the exact pixels of those objects, so Combined(VLM describe, oracle segment) maps."""
    for task in range(env.num_tasks):
        mapping, _ = SimWorld(env, task, jax.random.PRNGKey(0)).observe()
        backend = oracle(env, task, latency=Latency.zero())
        captions = [c for c in backend.describe(mapping, goal_of(env, task)) if c.text]
        exact = backend.segment(mapping, captions)
        combined = Combined(describe=backend, segment=backend, detect=backend)
        by_text = combined.segment(mapping, [c._replace(ref=None) for c in captions])
        for i, caption in enumerate(captions):
            np.testing.assert_array_equal(by_text[i], exact[i], err_msg=caption.text)
    assert any(len(c.text.split()) > 1 for c in captions), "coloured objects were in view"
    assert not combined.segment(mapping, [Caption("a unicorn", 0.5)])[0].any()


def test_box_point_lands_on_the_object_in_the_box(env):
    """RP of a plain box (no point from the backend) is within a voxel or two of the mean of
    the object's own back-projected pixels, which is what the oracle's GD reports."""
    for task in range(env.num_tasks):
        world = SimWorld(env, task, jax.random.PRNGKey(0))
        _, frame = world.observe()
        boxes = oracle(env, task, latency=Latency.zero()).detect(frame, goal_of(env, task))
        for box in boxes:
            point = box_point(frame, box.bounds)
            assert point is not None
            assert np.linalg.norm(point - np.asarray(box.point)) < 3.0
    blank = frame._replace(depth=np.full_like(frame.depth, np.nan))
    assert box_point(blank, (0, 0, 5, 5)) is None


# ------------------------------------------------------------------------------------------
# The runtime is the evaluation's agent
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("observation", ["maps", "images"])
def test_the_runtimes_observation_of_the_newest_frame_is_the_envs(env, observation):
    env = env.with_config(observation=observation, image_side=8)
    world = SimWorld(env, 0, jax.random.PRNGKey(2), FlightModel(clock=0.0))
    for action in (0, 2, 1):
        if world.act(action).collided or world.finished:
            break
        nav = world.state.pipeline_state
        frame = world.observe()[0]
        obs = policy_observation(
            nav.maps, nav.position, nav.origin, nav.yaw, nav.steps, env.config, frame.depth
        )
        assert obs.keys() == world.state.obs.keys()
        for name, value in obs.items():
            np.testing.assert_allclose(value, world.state.obs[name], atol=1e-6, err_msg=name)
    if observation == "images":  # the image is the frame's: no frame, no observation
        with pytest.raises(ValueError, match="depth"):
            policy_observation(nav.maps, nav.position, nav.origin, nav.yaw, nav.steps, env.config)


# Untrained policies of these seeds fly the tiny suite's two tasks into every outcome between
# them: one grounds its goal after one move, one hovers the whole budget, two crash. The image
# policy ("w/o 3D map") reads the frame's images instead of the map crops.
@pytest.mark.parametrize(("seed", "observation"), [(1, "maps"), (3, "maps"), (1, "images")])
def test_sync_runtime_flies_the_tasks_as_eval_does(env, seed, observation, tmp_path):
    env = env.with_config(observation=observation, image_side=8)
    policy = untrained_policy(env, tmp_path, seed)
    tasks = list(range(env.num_tasks))
    act = actors.policy_actor(policy, greedy=True)
    record, rollout, _ = evaluation.evaluate(env, act, tasks, jax.random.PRNGKey(1), EVAL)
    for task in tasks:
        world = SimWorld(env, task, jax.random.PRNGKey(2), FlightModel(clock=0.0))
        runtime = Runtime(
            world,
            oracle(env, task, latency=Latency.zero()),
            policy,
            goal_of(env, task),
            env.config,
            RuntimeConfig(mode="sync", max_steps=STEPS),
        )
        episode = runtime.run()
        assert episode.detected == bool(rollout.detected[task])
        assert episode.steps == int(rollout.steps[task])
        assert episode.collided == bool(rollout.collided[task])
        assert episode.out_of_bounds == bool(rollout.out_of_bounds[task])
        np.testing.assert_allclose(episode.position, rollout.position[task], atol=1e-4)
        assert episode.path == pytest.approx(float(rollout.path[task]), abs=1e-3)
        assert episode.safe == pytest.approx(float(rollout.safe[task]), abs=1e-3)
        if episode.detected:
            np.testing.assert_allclose(episode.point, rollout.point[task], atol=1e-4)


# ------------------------------------------------------------------------------------------
# Asynchrony under slow, failing and hanging backends
# ------------------------------------------------------------------------------------------


class Hanging(OraclePerception):
    """describe blocks until close() (a model that never answers)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.release = threading.Event()

    def describe(self, frame, goal):
        self.release.wait()
        raise PerceptionError("closed while waiting")

    def close(self):
        self.release.set()


class Failing(OraclePerception):
    def describe(self, frame, goal):
        raise PerceptionError("server said 500")


def no_detection(frame, goal):
    return []


def async_runtime(env, policy, backend, clock=0.01, steps=STEPS, task=0, mode="async"):
    world = SimWorld(env, task, jax.random.PRNGKey(2), FlightModel(clock=clock))
    config = RuntimeConfig(mode=mode, max_steps=steps, retry_s=0.05, stop_timeout_s=1.0)
    backend.detect = no_detection  # fly the whole budget: the test times the actions
    return world, Runtime(world, backend, policy, goal_of(env, task), env.config, config)


def test_actions_keep_their_rate_while_describe_takes_two_seconds(env, policy):
    clock = 0.02
    backend = oracle(env, 0, latency=Latency(describe_s=2.0, segment_s=0.0, detect_s=0.0))
    world, runtime = async_runtime(env, policy, backend, clock)
    warm = Runtime(
        SimWorld(env, 0, jax.random.PRNGKey(2), FlightModel(clock=0.0)),
        oracle(env, 0, latency=Latency.zero()),
        policy,
        goal_of(env, 0),
        env.config,
        RuntimeConfig(mode="sync", max_steps=2),
    )
    warm.run()
    episode = runtime.run()
    if episode.steps < 3:
        pytest.skip("the random policy crashed within two moves")
    # Each gap between actions is the previous move's flight plus the decision's own compute
    # (a few ms here, 35 ms on a slow day of the 2-core CI machine): the two-second describe
    # calls never hold an action back, not even for a tenth of their time.
    gaps = np.diff(episode.action_times)
    flights = clock * np.asarray(episode.flight_s[:-1])
    assert np.all(gaps >= flights) and np.max(gaps - flights) < 0.2, (gaps, flights)
    assert len(episode.timings["mapping"]) <= 1 and not episode.errors


@pytest.mark.parametrize("mode", ["async", "sync"])
def test_a_failing_describe_is_logged_and_the_uav_keeps_flying(env, policy, mode):
    backend = Failing(np.asarray(env.arrays.colours[0]))
    world, runtime = async_runtime(env, policy, backend, mode=mode)
    episode = runtime.run()
    assert episode.steps >= 1 and episode.errors
    assert {worker for worker, _, _ in episode.errors} == {"mapping"}
    assert "server said 500" in episode.errors[0][2]
    assert not episode.timings["mapping"]


def test_a_hanging_describe_does_not_stop_actions_and_stop_is_bounded(env, policy):
    backend = Hanging(np.asarray(env.arrays.colours[0]))
    world, runtime = async_runtime(env, policy, backend, clock=0.005)
    started = time.perf_counter()
    episode = runtime.run()
    assert episode.steps >= 1 and not episode.timings["mapping"]
    assert time.perf_counter() - started < 30.0
    assert not [t for t in threading.enumerate() if t.name.startswith("apex-")]


def test_runtime_config_is_checked():
    with pytest.raises(ValueError, match="mode"):
        RuntimeConfig(mode="fast")
    with pytest.raises(ValueError, match="max_steps"):
        RuntimeConfig(max_steps=0)
    with pytest.raises(ValueError, match="clock"):
        FlightModel(clock=-1.0)
    with pytest.raises(ValueError, match="describe_s"):
        Latency(describe_s=float("nan"))
    frame = Frame(np.zeros((2, 2, 3), np.uint8), np.ones((2, 2)), np.zeros(3), 0.0, CAMERA)
    with pytest.raises(PerceptionError, match="labels"):
        OraclePerception(np.zeros((1, 1), np.uint8)).perceive(frame, Goal("x"))


# ------------------------------------------------------------------------------------------
# The command line and the benchmark
# ------------------------------------------------------------------------------------------

SMALL = ["--camera", "32", "--detector-camera", "48", "--clock", "0", "--max-steps", "3"]


def test_run_cli_flies_a_task_and_logs_it_as_eval_does(tiny_dir, env, tmp_path, capsys):
    from apex_jax.cli import run as run_cli

    untrained_policy(env, tmp_path, 1)
    (tmp_path / "policy1.npz").rename(tmp_path / "policy.npz")
    argv = ["--checkpoint", str(tmp_path), "--dataset", str(tiny_dir), *SMALL]
    film = tmp_path / "flight.mp4"
    row = run_cli.main(
        [*argv, "--task", "1", "--out", str(tmp_path / "log"), "--sync", "--video", str(film)]
    )
    keys = set(json.loads((tmp_path / "log" / "episodes.jsonl").read_text()))
    assert keys == set(row) and row["method"] == "runtime-sync" and row["task"] == 1
    assert {"success", "ne_m", "spl", "safe_distance_m", "latency_s", "final_point"} <= keys
    assert "step latency" in capsys.readouterr().out
    # the video: the first frame, one per decision, the last held a second (FPS frames)
    frames = imageio.mimread(film, format="FFMPEG")
    assert len(frames) == row["steps"] + 1 + video.FPS
    with pytest.raises(SystemExit, match="--task: the eval split has 2 tasks"):
        run_cli.main([*argv, "--task", "7"])
    with pytest.raises(SystemExit):
        run_cli.main([*argv[:2], "--task", "0", "--clock", "-1"])
    assert "--clock: seconds must be" in capsys.readouterr().err


def test_async_benchmark_writes_both_modes(tiny_dir, env, tmp_path):
    from benchmarks import async_bench

    untrained_policy(env, tmp_path, 1)
    (tmp_path / "policy1.npz").rename(tmp_path / "policy.npz")
    out = tmp_path / "async.json"
    small = [a if a != "0" else "0.001" for a in SMALL]  # the latency is wall / clock
    async_bench.main(
        ["--checkpoint", str(tmp_path), "--dataset", str(tiny_dir), "--tasks", "1", *small]
        + ["--results", str(out)]
    )
    result = json.loads(out.read_text())
    assert set(result["summary"]) == {"async", "sync"}
    assert [row["method"] for row in result["rows"]] == ["runtime-async", "runtime-sync"]
