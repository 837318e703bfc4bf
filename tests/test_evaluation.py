"""Evaluation runner (`apex_jax.experiments.evaluation`) on hand-built scenes, and `eval.py` end
to end on a small suite."""

from __future__ import annotations

import dataclasses
import json

import imageio.v2 as imageio
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tiny import SPEC, TENT, ground_scene, hand_dataset, task_batch

from apex_jax.agent import actors, methods
from apex_jax.agent.policy import PolicyConfig, save_policy
from apex_jax.cli import eval as eval_cli
from apex_jax.core.geometry import Camera
from apex_jax.experiments import evaluation, metrics, video
from apex_jax.experiments.training import policy_config
from apex_jax.sim.env import AerialObjectNav, EnvConfig
from apex_jax.sim.perception.detector import DetectorParams
from apex_jax.sim.scenes import COLOURS
from apex_jax.sim.tasks import TaskConfig, load_dataset

FORWARD, LEFT = 0, 1
CAMERA = Camera(width=32, height=32, fov_deg=90.0, max_depth=100.0)
START = (20.0, 48.0, 8.0)
RED, BLUE = COLOURS.index("red"), COLOURS.index("blue")


def tents(goal_at=(40, 46), distractor_at=None):
    """Ground, the red goal tent (instance 1: 6 x 8 x 6 m, front face at x = goal_at[0]) and
    optionally a blue distractor tent (instance 2) of the same size."""
    labels, instances = ground_scene(), np.zeros(SPEC.shape, np.uint8)
    for value, at in ((1, goal_at), (2, distractor_at)):
        if at is not None:
            x, y = at
            labels[x : x + 6, y : y + 8, 2:8], instances[x : x + 6, y : y + 8, 2:8] = TENT, value
    colours = {"tent": np.array([RED, BLUE], np.uint8)}
    goal = (goal_at[0] + 3.0, goal_at[1] + 4.0, 5.0)
    return labels, instances, colours, goal


def tent_data(goal_at=(40, 46), distractor_at=None, route=(), yaw=0.0):
    labels, instances, colours, goal = tents(goal_at, distractor_at)
    task = task_batch(START, yaw, goal, TENT, 1, RED, route=route)
    return hand_dataset(labels, task, instances, colours)


def forward(key, state):
    return jnp.zeros(state.done.shape, jnp.int32) + FORWARD


def fly(data, grounding, act=forward, max_steps=3):
    config = evaluation.EvalConfig(
        max_steps=max_steps,
        grounding=grounding,
        camera=CAMERA,
        detector_camera=None,
        detector=DetectorParams.exact(),
    )
    env = AerialObjectNav(
        data, "train", evaluation.eval_env_config(config, EnvConfig()), allow_empty_attraction=True
    )
    record, rollout, trajectory = evaluation.evaluate(env, act, [0], jax.random.PRNGKey(0), config)
    return env, rollout, trajectory, record


def test_detector_grounds_a_visible_goal_and_flies_short_of_it():
    """Facing away at the start, the UAV turns around, sees the tent 20 m ahead, grounds it and
    flies to the estimate."""

    def around(key, state):
        return jnp.full(state.done.shape, 3, jnp.int32)

    _, rollout, trajectory, record = fly(tent_data(yaw=np.pi), "detector", around)
    assert rollout.detected[0] and rollout.steps[0] == 1
    assert record.success[0] and record.oracle[0]
    # the estimate lies on the tent's visible face (x = 40 m), within its extent
    assert rollout.point[0, 0] == pytest.approx(40.0, abs=1.0)
    assert 46.0 <= rollout.point[0, 1] <= 54.0 and 2.0 <= rollout.point[0, 2] <= 8.0
    # the flight stops short of the face (drone radius 1 m) and is the whole path
    assert 35.0 < rollout.position[0, 0] < 39.0
    assert rollout.path[0] == pytest.approx(np.linalg.norm(rollout.position[0] - START), rel=1e-4)
    assert not rollout.collided[0] and rollout.safe[0] == pytest.approx(rollout.path[0])
    np.testing.assert_allclose(trajectory[0, 0], rollout.position[0], atol=1e-5)
    np.testing.assert_allclose(trajectory[0, 1:], trajectory[0, :1].repeat(2, 0), atol=1e-5)


def test_the_detector_reads_the_first_frame():
    """A goal in view at the start is grounded before any decision (0 steps)."""
    _, rollout, _, record = fly(tent_data(), "detector")
    assert rollout.detected[0] and rollout.steps[0] == 0 and record.success[0]


def test_the_suites_box_rule_holds_in_the_runner():
    """The tent 20 m ahead is about 5 px of the 32 px frame: the paper's box (2 px there) takes
    it, a suite that confirms only on boxes of a quarter of the width does not."""
    data = tent_data()
    strict = dataclasses.replace(data, config=TaskConfig(confirm_box=0.25))

    def turn(key, state):  # stays 20 m away, the tent out of view after the first frame
        return jnp.full(state.done.shape, LEFT, jnp.int32)

    paper = fly(data, "detector")[1]  # the paper's box: grounded from the start
    assert paper.detected[0] and paper.steps[0] == 0
    env, rollout, _, record = fly(strict, "detector", turn)
    assert env.task_config.confirm_box == 0.25
    assert not rollout.detected[0] and not record.success[0]


def test_a_distractor_in_view_is_not_the_goal():
    """The noise-free detector does not accept a tent of another colour, and an estimate
    declared at it (STOP beside it) is a failure scored against the goal."""
    data = tent_data(goal_at=(4, 84), distractor_at=(40, 46))  # the goal behind the UAV
    _, rollout, _, record = fly(data, "detector", max_steps=1)
    assert not rollout.detected[0]

    def stop_after_one(key, state):
        return jnp.where(state.pipeline_state.steps >= 1, actors.STOP, FORWARD)

    _, rollout, _, record = fly(data, "none", stop_after_one)
    assert rollout.detected[0] and rollout.steps[0] == 2 and not record.success[0]
    np.testing.assert_allclose(rollout.point[0], [30.0, 48.0, 8.0], atol=1e-4)
    error = metrics.navigation_error(record.final_point, record.targets)[0]
    assert error == pytest.approx(
        np.linalg.norm(np.array([7.0, 88.0, 5.0]) - [30, 48, 8]), rel=1e-5
    )


def test_without_grounding_the_uav_flies_into_the_tent():
    _, rollout, _, record = fly(tent_data(), "none")
    assert not rollout.detected[0] and not record.success[0]
    assert rollout.steps[0] == 2 and rollout.collided[0]  # 30 -> 40 m hits the face
    assert rollout.safe[0] == pytest.approx(10.0) and rollout.path[0] == pytest.approx(20.0)
    summary = metrics.summarize(record)
    assert summary["SR"] == 0.0 and summary["collision_rate"] == 100.0


def test_attraction_peak_grounds_near_the_goal():
    _, rollout, _, record = fly(tent_data(), "attraction-peak")
    assert rollout.detected[0]
    assert np.linalg.norm(rollout.point[0] - np.array([43.0, 50.0, 5.0])) < 5.0 * np.sqrt(3) + 3


@pytest.mark.slow
def test_hover_random_and_oracle_methods():
    data = tent_data(goal_at=(60, 46), route=(LEFT, LEFT, FORWARD, FORWARD), yaw=np.pi)
    env = AerialObjectNav(
        data,
        "train",
        evaluation.eval_env_config(
            evaluation.EvalConfig(camera=CAMERA, detector_camera=None), EnvConfig()
        ),
        allow_empty_attraction=True,
    )
    # hover: the UAV never moves, the decisions are counted
    act, grounding = methods.actor("hover", env)
    _, rollout, _, record = fly(data, grounding, act, max_steps=4)
    assert rollout.steps[0] == 4 and rollout.path[0] == 0.0 and not rollout.detected[0]
    np.testing.assert_allclose(rollout.position[0], START)
    # random: uniform over the 6 actions and a stop; it ends with an estimate where it stops
    act, grounding = methods.actor("random", env)
    assert grounding == "none"
    state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    many = state.replace(done=jnp.zeros(1400))  # the actor reads only the batch shape
    actions = np.asarray(act(jax.random.PRNGKey(1), many))
    assert actors.STOP == -1
    counts = np.bincount(actions + 1, minlength=7)  # STOP, then the 6 actions
    assert len(counts) == 7 and counts.min() > 150 and counts.max() < 250  # 200 each
    _, rollout, _, record = fly(data, grounding, act, max_steps=50)
    assert rollout.detected[0] and not record.success[0]
    # oracle: the route (left twice, forward twice), then hover; the detector grounds it
    act, grounding = methods.actor("oracle", env)
    _, rollout, _, record = fly(data, grounding, act, max_steps=8)
    assert rollout.steps[0] == 2 and rollout.detected[0] and record.success[0]  # seen at 40 m


def test_uav_on_protocol_stops_with_its_own_action_and_succeeds_within_20_m():
    """UAV-ON's protocol: 8 actions whose last is stop; stopping 18 m from the goal is a success
    (20 m radius), where APEX's protocol (10 m) fails the same flight; random draws stop as one
    of its 8 actions; the oracle's APEX routes are refused."""
    data = tent_data()  # goal centre (43, 50, 5); start (20, 48, 8) facing it

    def forward_then_stop(key, state):
        steps = state.pipeline_state.steps
        return jnp.where(steps == 0, FORWARD, 7).astype(jnp.int32)

    outcome = {}
    for name in ("uav-on", "apex"):
        protocol = evaluation.PROTOCOLS[name]
        config = evaluation.EvalConfig(
            max_steps=5,
            grounding="none",
            camera=CAMERA,
            detector_camera=None,
            action_set=protocol["action_set"],
            success_radius=protocol["success_radius"],
        )
        env = AerialObjectNav(
            data,
            "train",
            evaluation.eval_env_config(config, EnvConfig()),
            allow_empty_attraction=True,
        )
        record, rollout, _ = evaluation.evaluate(
            env, forward_then_stop, [0], jax.random.PRNGKey(0), config
        )
        outcome[name] = (env, record, rollout)
    env, record, rollout = outcome["uav-on"]
    assert env.action_size == 8 and actors.stop_action(env) == 7
    assert rollout.detected[0] and rollout.steps[0] == 2 and record.success[0]
    np.testing.assert_allclose(rollout.point[0], (25.0, 48.0, 8.0), atol=1e-4)  # 5 m forward
    assert actors.stop_action(outcome["apex"][0]) is None
    assert not outcome["apex"][1].success[0]  # no stop action there: nothing is declared
    act, _ = methods.actor("random", env)
    state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    actions = np.asarray(act(jax.random.PRNGKey(1), state.replace(done=jnp.zeros(1600))))
    counts = np.bincount(actions + 1, minlength=9)  # STOP, then the 8 actions (stop never)
    assert counts[8] == 0 and counts[:8].min() > 140  # 200 each
    with pytest.raises(ValueError, match="APEX actions"):
        methods.actor("oracle", env)
    with pytest.raises(ValueError, match="6 actions"):  # a policy of APEX's set
        evaluation.policy_env(env, PolicyConfig())


def test_runner_needs_an_evaluation_env():
    data = tent_data()
    env = AerialObjectNav(data, "train", EnvConfig(camera=CAMERA), allow_empty_attraction=True)
    with pytest.raises(ValueError, match="eval_env_config"):
        evaluation.run_episodes(env, forward, jnp.zeros(1, jnp.int32), jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="grounding"):
        evaluation.EvalConfig(grounding="oracle")
    with pytest.raises(ValueError, match="unknown method"):
        methods.actor("l3mvn", env)
    with pytest.raises(ValueError, match="trained policy"):
        methods.actor("apex", env)


TINY_EVAL = ["--camera", "16", "--detector-camera", "0", "--no-progress"]
"""eval.py flags of the tiny-dataset runs: small frames, no progress line (the default Warp
kernels: their programs compile in a fraction of the JAX kernels' time)."""


@pytest.mark.slow
def test_eval_cli_over_seeds_with_intervals(tiny_dir, tmp_path, capsys):
    data_dir = tiny_dir
    data = load_dataset(data_dir)
    env = AerialObjectNav(data, "eval", EnvConfig(camera=CAMERA), allow_empty_attraction=True)
    from apex_jax.agent.policy import init_policy
    from apex_jax.ppo import normalize

    policy = policy_config(env)
    obs = env.reset(jax.random.PRNGKey(0)).obs
    for seed in (0, 1):
        save_policy(
            tmp_path / f"run{seed}" / "policy.npz",
            init_policy(jax.random.PRNGKey(seed), policy),
            normalize.stats_init(obs),
            policy,
            normalize_obs=True,
        )
    out = tmp_path / "eval"
    eval_cli.main(
        [
            "--checkpoint",
            str(tmp_path / "run0"),
            str(tmp_path / "run1"),
            "--methods",
            "apex",
            "--dataset",
            str(data_dir),
            "--out",
            str(out),
            "--max-steps",
            "3",
            *TINY_EVAL,
            "--plots",
            "1",
            "--video",
            "1",
        ]
    )
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    # the video re-flies the first seed's first episode: the scored one, first frame and held
    # last frame (one second) included
    printed = capsys.readouterr().out
    assert "apex: video of 1 episodes" in printed and "WARNING" not in printed
    frames = imageio.mimread(out / "apex_episodes.mp4", format="FFMPEG")
    assert len(frames) == rows[0]["steps"] + 1 + video.FPS
    assert len(rows) == 4 and {(row["method"], row["seed"]) for row in rows} == {
        ("apex", 0),
        ("apex", 1),
    }
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["results"]["apex"]) == {"seen", "unseen", "overall"}
    overall = summary["results"]["apex"]["overall"]
    assert overall["episodes"] == 4 and overall["seeds"] == 2
    mean, low, high = overall["SR"]
    assert low <= mean <= high
    table = (out / "table.md").read_text()
    assert "| apex |" in table and " [" in table
    assert len(list(out.glob("*.png"))) == 1
    # in pieces: a resumed run keeps the earlier methods' episodes and adds the new ones
    eval_cli.main(
        [
            "--checkpoint",
            str(tmp_path / "run0"),
            str(tmp_path / "run1"),
            "--methods",
            "random",
            "--dataset",
            str(data_dir),
            "--out",
            str(out),
            "--max-steps",
            "3",
            *TINY_EVAL,
            "--plots",
            "0",
            "--resume",
        ]
    )
    again = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(again) == 8 and [r for r in again if r["method"] != "random"] == rows
    resumed = json.loads((out / "summary.json").read_text())["results"]
    assert set(resumed) == {"apex", "random"} and resumed["random"]["overall"]["seeds"] == 2
    assert resumed["apex"] == summary["results"]["apex"]


def test_eval_cli_builds_a_missing_dataset(tiny_dir, tmp_path, monkeypatch, capsys):
    """eval.py on a checkout with no dataset builds it first (here the tiny one stands in for
    APEX's splits, which take minutes), as train.py does."""
    import shutil

    from apex_jax.sim import splits

    built = []

    def build(tier, path, params, workers):
        built.append((tier.name, params.backend))
        shutil.copytree(tiny_dir, path)
        return load_dataset(path)

    monkeypatch.setattr(splits, "build_tier", build)
    missing = tmp_path / "data"
    eval_cli.main(
        [
            "--methods",
            "random",
            "--dataset",
            str(missing),
            "--out",
            str(tmp_path / "e"),
            "--max-steps",
            "2",
            *TINY_EVAL,
            "--plots",
            "0",
        ]
    )
    assert built == [("apex-v2", EnvConfig().backend)] and (missing / "meta.json").is_file()
    assert "building the dataset" in capsys.readouterr().out
    assert len((tmp_path / "e" / "episodes.jsonl").read_text().splitlines()) == 2
    with pytest.raises(SystemExit):  # the evaluation is there: --resume or --overwrite
        eval_cli.main(
            ["--methods", "random", "--dataset", str(missing), "--out", str(tmp_path / "e")]
        )
    assert "holds an evaluation; pass --resume" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--methods", "random", "--seeds", "0"], "argument --seeds: --seeds must be >= 1"),
        (["--methods", "random", "--camera", "3"], "argument --camera: the frame side must be"),
        (["--methods", "random", "--max-steps", "0"], "argument --max-steps: --max-steps must be"),
        (["--methods", "random", "--batch", "x"], "argument --batch: invalid int value: 'x'"),
        (["--methods", "l3mvn"], "argument --methods: unknown ['l3mvn']; choose from apex,"),
        (["--methods", "apex"], "argument --checkpoint: methods apex need a trained run"),
        (["--checkpoint", "runs/nope"], "argument --checkpoint: runs/nope/policy.npz does not"),
        (["--methods", "random", "--resume", "--overwrite"], "--overwrite: not allowed with"),
    ],
)
def test_eval_cli_bad_flags_end_in_one_line(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        eval_cli.parse_args([*argv, "--out", str(tmp_path / "e")])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and message in err and err.count("\n") == 1
    assert not (tmp_path / "e").exists()  # nothing written before the flags are checked
