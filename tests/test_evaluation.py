"""Evaluation runner (`apex_jax.evaluation`) on hand-built scenes, and `eval.py` end to end on a
two-task suite."""

from __future__ import annotations

import json
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_env import CONFIG, SPEC, ground_scene, hand_dataset

import eval as eval_cli
from apex_jax import evaluation, metrics
from apex_jax.env import AerialObjectNav
from apex_jax.sim import offline, scenes
from apex_jax.sim.tasks import build_dataset, make_dataset
from apex_jax.training import TrainConfig, policy_config, save_policy

FORWARD = 0
START, TENT = (20.0, 48.0, 8.0), (43.0, 48.0, 3.0)


@pytest.fixture(scope="module")
def tent_data():
    data = make_dataset(seed=1, num_train_scenes=1, tasks_per_train_scene=1, num_unseen_scenes=1,
                        tasks_per_eval_scene=1, spec=SPEC)
    labels = ground_scene()
    labels[40:46, 44:52, 2:8] = scenes.class_id("tent")  # 6 x 8 x 6 m, front face at x = 40 m
    return hand_dataset(data, labels, START, 0.0, [TENT])


def forward(key, state):
    return jnp.zeros(state.done.shape, jnp.int32) + FORWARD


def fly(data, grounding, max_steps=3):
    config = evaluation.EvalConfig(max_steps=max_steps, grounding=grounding, score_noise=0.0)
    env = AerialObjectNav(data, "train", evaluation.eval_env_config(config, CONFIG),
                          allow_empty_attraction=True)
    rollout, trajectory = jax.jit(lambda e, t, k: evaluation.run_episodes(
        e, forward, t, k, config))(env, jnp.zeros(1, jnp.int32), jax.random.PRNGKey(0))
    rollout = jax.tree.map(np.asarray, rollout)
    return env, rollout, np.asarray(trajectory), evaluation.to_record(env, [0], rollout, 0.0)


def test_detector_grounds_a_visible_target_and_flies_short_of_it(tent_data):
    _, rollout, trajectory, record = fly(tent_data, "detector")
    assert rollout.detected[0] and rollout.steps[0] == 1  # seen 10-16 m ahead after one move
    assert record.success[0] and record.oracle[0]
    # the estimate lies on the tent's visible face (x = 40 m), within its extent
    assert rollout.point[0, 0] == pytest.approx(40.0, abs=1.0)
    assert 44.0 <= rollout.point[0, 1] <= 52.0 and 2.0 <= rollout.point[0, 2] <= 8.0
    # the flight stops short of the face (drone radius 1 m) and counts in the path
    assert 35.0 < rollout.position[0, 0] < 39.0
    assert rollout.path[0] == pytest.approx(10.0 + np.linalg.norm(
        rollout.position[0] - [30.0, 48.0, 8.0]), rel=1e-4)
    assert not rollout.collided[0] and rollout.safe[0] == pytest.approx(rollout.path[0])
    np.testing.assert_allclose(trajectory[0, 0], rollout.position[0], atol=1e-5)
    np.testing.assert_allclose(trajectory[0, 1:], trajectory[0, :1].repeat(2, 0), atol=1e-5)


def test_without_grounding_the_uav_flies_into_the_tent(tent_data):
    _, rollout, _, record = fly(tent_data, "none")
    assert not rollout.detected[0] and not record.success[0]
    assert rollout.steps[0] == 2 and rollout.collided[0]  # 30 -> 40 m hits the face
    assert rollout.safe[0] == pytest.approx(10.0) and rollout.path[0] == pytest.approx(20.0)
    summary = metrics.summarize(record)
    assert summary["SR"] == 0.0 and summary["collision_rate"] == 100.0


def test_attraction_peak_grounds_at_the_target_voxel(tent_data):
    env, rollout, _, record = fly(tent_data, "attraction-peak")
    assert rollout.detected[0] and record.success[0]
    # a 5 m voxel centre of the map's peak, on the tent
    distance = np.linalg.norm(rollout.point[0] - np.asarray(TENT))
    assert distance < 5.0 * np.sqrt(3)


def test_runner_needs_an_evaluation_env(tent_data):
    env = AerialObjectNav(tent_data, "train", CONFIG, allow_empty_attraction=True)
    with pytest.raises(ValueError, match="eval_env_config"):
        evaluation.run_episodes(env, forward, jnp.zeros(1, jnp.int32), jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="grounding"):
        evaluation.EvalConfig(grounding="oracle")
    with pytest.raises(ValueError, match="unknown method"):
        evaluation.method_actor("l3mvn", env)
    with pytest.raises(ValueError, match="trained policy"):
        evaluation.method_actor("apex", env)


def test_eval_cli_on_a_two_task_suite(tmp_path):
    data_dir = tmp_path / "data"
    data = build_dataset(data_dir, seed=2, num_train_scenes=1, tasks_per_train_scene=1,
                         num_unseen_scenes=1, tasks_per_eval_scene=1, spec=SPEC)
    offline.save_offline_maps(data_dir, "train", np.zeros((1, 40, 40, 10)),
                              offline.CoverageConfig())
    env = AerialObjectNav(data, "eval", CONFIG, allow_empty_attraction=True)
    from apex_jax.ppo import normalize
    from apex_jax.ppo.policy import init_policy

    policy = policy_config(env)
    obs = env.reset(jax.random.PRNGKey(0)).obs
    state = types.SimpleNamespace(params=init_policy(jax.random.PRNGKey(0), policy),
                                  obs_stats=normalize.stats_init(obs), update=0)
    save_policy(tmp_path / "run" / "policy.npz", state, policy, TrainConfig())
    out = tmp_path / "eval"
    eval_cli.main(["--checkpoint", str(tmp_path / "run"), "--methods", "apex,random",
                   "--dataset", str(data_dir), "--out", str(out), "--max-steps", "3",
                   "--backend", "jax", "--plots", "1", "--no-progress"])
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(rows) == 4 and {row["method"] for row in rows} == {"apex", "random"}
    assert sorted(row["seen"] for row in rows) == [False, False, True, True]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["results"]["apex"]) == {"seen", "unseen", "overall"}
    assert summary["results"]["random"]["overall"]["episodes"] == 2
    assert "| apex |" in (out / "table.md").read_text()
    assert len(list(out.glob("*.png"))) == 2
