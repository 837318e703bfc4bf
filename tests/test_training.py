"""The two-stage training run (`experiments.training`, `train.py`) on a tiny dataset: logs, stage
switch, checkpoints, bit-exact resume, config mismatch errors and the exported policy."""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apex_jax.agent import methods
from apex_jax.agent.policy import init_policy, load_policy, save_policy, saved_config
from apex_jax.cli import eval as eval_cli
from apex_jax.cli import train as train_cli
from apex_jax.core.config import replace_path
from apex_jax.core.geometry import Camera, GridSpec
from apex_jax.experiments import evaluation, training
from apex_jax.experiments.evaluation import EvalConfig
from apex_jax.experiments.flags import parse_train_args
from apex_jax.experiments.scoring import compare_with_random, format_scores, score_episodes
from apex_jax.experiments.training import TrainConfig, policy_config, train
from apex_jax.ppo import checkpoint, normalize
from apex_jax.ppo.ppo import PPOConfig
from apex_jax.sim import offline
from apex_jax.sim.env import EnvConfig
from apex_jax.sim.splits import load_split, open_env

TINY_EVAL = ["--camera", "16", "--detector-camera", "0", "--no-progress"]
"""eval.py flags of the tiny-dataset runs (tests/test_evaluation.py's)."""

ENV = EnvConfig(camera=Camera(width=16, height=16, fov_deg=90.0, max_depth=100.0), max_steps=6)
CONFIG = TrainConfig(
    total_steps=64,
    stage1_steps=32,
    checkpoint_every=1,
    env=ENV,
    ppo=PPOConfig(num_envs=4, num_steps=4, num_epochs=1, num_minibatches=2),
)


@pytest.fixture(scope="module")
def dataset_dir(trainable_dir):
    return trainable_dir


def run(dataset_dir, out, **kwargs):
    return train(CONFIG, out, dataset_dir, progress=False, log=lambda *_: None, **kwargs)


@pytest.fixture(scope="module")
def straight(dataset_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("straight")
    state, rows = run(dataset_dir, out)
    return out, state, rows


@pytest.mark.slow
def test_two_stages_logs_and_bit_exact_resume(dataset_dir, straight, tmp_path):
    out, straight, rows = straight
    assert [row["stage"] for row in rows] == [1, 1, 2, 2]
    assert [row["env_steps"] for row in rows] == [16, 32, 48, 64]
    for row in rows:
        assert np.isfinite(row["episode_return"]) and 0.0 <= row["success_rate"] <= 1.0
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 4
    assert len((out / "metrics.csv").read_text().splitlines()) == 5  # header + 4 rows
    assert (out / "learning_curve.png").stat().st_size > 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["stage1_updates"] == 2
    assert TrainConfig.from_json(saved) == CONFIG  # config.json loads back into the same tree

    # interrupted inside stage 1, then resumed across the stage switch
    run(dataset_dir, tmp_path / "sliced", until_update=1)
    resumed, resumed_rows = run(dataset_dir, tmp_path / "sliced", resume=True)
    assert [row["update"] for row in resumed_rows] == [1, 2, 3, 4]
    for a, b in zip(jax.tree.leaves(straight.params), jax.tree.leaves(resumed.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(
        np.asarray(straight.reward_scaler.discounted), np.asarray(resumed.reward_scaler.discounted)
    )


def test_a_learner_only_checkpoint_resumes_with_fresh_envs(dataset_dir, straight, tmp_path):
    """checkpoint_envs False: the checkpoint holds no env state (a few MB at any env count),
    and a resumed run carries on from the saved learner with its environments reset."""
    learner_only = dataclasses.replace(CONFIG, checkpoint_envs=False)
    out = tmp_path / "run"
    first, _ = train(
        learner_only, out, dataset_dir, progress=False, log=lambda *_: None, until_update=2
    )
    env_bytes = sum(np.asarray(leaf).nbytes for leaf in jax.tree.leaves(first.env_state))
    full = (straight[0] / "checkpoint.npz").stat().st_size
    assert full - (out / "checkpoint.npz").stat().st_size >= 0.9 * env_bytes
    saved, _ = checkpoint.load(out / "checkpoint.npz", training._checkpointed(first, learner_only))
    assert saved.env_state == () and int(saved.update) == 2
    for a, b in zip(jax.tree.leaves(first.params), jax.tree.leaves(saved.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    resumed, rows = train(
        learner_only, out, dataset_dir, resume=True, progress=False, log=lambda *_: None
    )
    assert [row["update"] for row in rows] == [1, 2, 3, 4] and int(resumed.update) == 4
    assert all(np.isfinite(row["episode_return"]) for row in rows)


def test_a_run_killed_between_checkpoints_logs_each_update_once(dataset_dir, tmp_path):
    """Killed after update 3 with its last checkpoint at update 2: the resumed run redoes update
    3, and the logs keep one row per update (checkpoints are written in the background and are
    on disk when `train` returns)."""
    out = tmp_path / "run"
    run(dataset_dir, out, until_update=2)
    assert checkpoint.read_meta(out / "checkpoint.npz")["update"] == 2
    kept = (out / "checkpoint.npz").read_bytes()
    run(dataset_dir, out, resume=True, until_update=3)
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 3
    (out / "checkpoint.npz").write_bytes(kept)  # the kill: update 3's checkpoint never landed
    _, rows = run(dataset_dir, out, resume=True)
    assert [row["update"] for row in rows] == [1, 2, 3, 4]
    logged = [
        json.loads(line)["update"] for line in (out / "metrics.jsonl").read_text().splitlines()
    ]
    assert logged == [1, 2, 3, 4]
    assert len((out / "metrics.csv").read_text().splitlines()) == 5  # header + 4 rows


def test_a_failed_background_write_raises_from_train(dataset_dir, tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(training.checkpoint, "save", broken)
    with pytest.raises(training.TrainingError, match="update 1 failed .*disk full"):
        run(dataset_dir, tmp_path / "run", until_update=1)


def test_resume_errors(dataset_dir, straight, tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        run(dataset_dir, tmp_path / "none", resume=True)
    other = replace_path(CONFIG, "env.reward_params.alpha", 0.5)
    with pytest.raises(
        ValueError, match=r"changed: env.reward_params.alpha \(saved 0.2, now 0.5\)"
    ):
        train(other, straight[0], dataset_dir, resume=True, progress=False, log=lambda *_: None)
    shorter = dataclasses.replace(CONFIG, total_steps=CONFIG.total_steps // 2)
    with pytest.raises(ValueError, match="can only extend"):
        train(shorter, straight[0], dataset_dir, resume=True, progress=False, log=lambda *_: None)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "checkpoint.npz").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt"):
        run(dataset_dir, tmp_path / "bad", resume=True)


@pytest.mark.slow
def test_resume_to_more_steps_extends_the_run(dataset_dir, straight, tmp_path):
    out, state, rows = straight
    shutil.copytree(out, tmp_path / "run")
    longer = dataclasses.replace(CONFIG, total_steps=CONFIG.total_steps + 2 * 16)
    extended, new_rows = train(
        longer, tmp_path / "run", dataset_dir, resume=True, progress=False, log=lambda *_: None
    )
    assert [row["update"] for row in new_rows] == [1, 2, 3, 4, 5, 6]
    assert [row["stage"] for row in new_rows] == [1, 1, 2, 2, 2, 2]  # the stage switch stays
    assert new_rows[:4] == rows and new_rows[-1]["env_steps"] == 96 and int(extended.update) == 6
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["total_steps"] == 96 and saved["stage1_updates"] == 2
    # resumed again with the same flags: nothing left to do, the state is the extended one
    again, _ = train(
        longer, tmp_path / "run", dataset_dir, resume=True, progress=False, log=lambda *_: None
    )
    for a, b in zip(jax.tree.leaves(extended.params), jax.tree.leaves(again.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_offline_maps_are_built_on_the_env_grid(dataset_dir, tmp_path):
    shutil.copytree(dataset_dir, tmp_path / "data")
    offline.offline_path(tmp_path / "data", "train").unlink()
    grid = GridSpec(shape=(24, 24, 6))
    attr = load_split(
        tmp_path / "data", "train", dataclasses.replace(ENV, grid=grid), build=True
    ).offline_attr
    assert attr.shape == (2, 24, 24, 6) and np.all(np.isfinite(attr))
    with pytest.raises(ValueError, match="expected"):  # the saved maps are on that grid
        load_split(tmp_path / "data", "train", ENV)


def test_the_dataset_flag_picks_the_distribution(dataset_dir, tmp_path, monkeypatch):
    """train.py's --dataset DIR builds a missing DIR as the tier its name says, in a process
    per core: data/apex-v2-large is the large training distribution."""
    import os

    from apex_jax.sim import splits
    from apex_jax.sim.tasks import load_dataset

    built = []

    def build(tier, path, params, workers):
        built.append((tier.name, tier.sizes.num_train_scenes, workers))
        shutil.copytree(dataset_dir, path)
        return load_dataset(path)

    monkeypatch.setattr(splits, "build_tier", build)
    lines = []
    data = load_split(tmp_path / "apex-v2-large", "train", ENV, build=True, log=lines.append)
    assert built == [("apex-v2-large", 1200, os.cpu_count())]
    assert data.dataset.train_tasks.num_tasks == data.offline_attr.shape[0]
    assert "tier apex-v2-large" in lines[0] and "1200 training scenes" in lines[0]


def test_exported_policy_acts(straight, tmp_path):
    act, meta = load_policy(straight[0])
    assert meta["update"] == 4
    assert tuple(meta["policy"]["map_strides"]) == TrainConfig().map_strides
    obs = {
        "attr": np.zeros((3, 10, 20, 20), np.float32),
        "expl": np.zeros((3, 10, 20, 20), np.float32),
        "obst": np.ones((3, 4, 8, 8), np.float32),
        "state": np.zeros((3, 6), np.float32),
    }
    logits, value = act(obs)
    assert logits.shape == (3, 6) and value.shape == (3,)
    assert np.all(np.isfinite(np.asarray(logits)))
    with pytest.raises(FileNotFoundError, match="no trained policy"):
        load_policy(tmp_path / "missing")


def test_config_validation_and_cli_flags():
    with pytest.raises(ValueError, match="stage1_steps"):
        TrainConfig(total_steps=10, stage1_steps=20)
    with pytest.raises(ValueError, match="backend"):
        EnvConfig(backend="cuda")
    config, args = parse_train_args(
        [
            "--num-envs",
            "8",
            "--total-steps",
            "1000",
            "--stage1-steps",
            "600",
            "--alpha",
            "0.5",
            "--out",
            "runs/x",
            "--seed",
            "3",
        ]
    )
    assert config.ppo.num_envs == 8 and config.env.reward_params.alpha == 0.5
    assert config.seed == 3
    assert config.stage1_updates == 600 // (8 * config.ppo.num_steps) + 1
    assert str(args.out) == "runs/x"
    config, _ = parse_train_args(["--map-strides", "1", "2", "2"])
    assert config.map_strides == (1, 2, 2)
    assert json.loads(json.dumps(config.to_json())) == config.to_json()
    # the learner's horizon is the run's length (LR annealing reaches 0 at the end, not earlier)
    assert config.ppo.num_updates == config.total_updates == config.to_json()["ppo"]["num_updates"]
    with pytest.raises(SystemExit):
        parse_train_args(["--map-strides", "2", "2"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--num-envs", "0"], "argument --num-envs: num_envs must be an integer >= 1, got 0"),
        (["--num-envs", "-3"], "argument --num-envs: num_envs must be an integer >= 1, got -3"),
        (["--num-steps", "0"], "argument --num-steps: num_steps must be an integer >= 1"),
        (["--num-envs", "3", "--num-steps", "5"], "--num-minibatches: num_envs * num_steps (15)"),
        (["--lr", "-1"], "argument --lr: lr must be in (0, 1], got -1.0"),
        (["--entropy-coef", "-0.1"], "argument --entropy-coef: entropy_coef must be >= 0"),
        (["--total-steps", "100"], "leaves no update for curriculum stage 2"),
        (["--stage1-steps", "99999999"], "argument --total-steps/--stage1-steps: stage1_steps"),
        (["--map-strides", "2", "2"], "argument --map-strides: map_channels and map_strides"),
        (["--checkpoint-every", "0"], "argument --checkpoint-every: checkpoint_every must be"),
        (["--backend", "cuda"], "argument --backend: invalid choice: 'cuda'"),
        (["--alpha", "x"], "argument --alpha: invalid float value: 'x'"),
        (["--resume", "--overwrite"], "argument --overwrite: not allowed with --resume"),
        (["--out", "README.md"], "argument --out: README.md is a file, not a directory"),
    ],
)
def test_bad_flags_end_in_one_line_naming_the_flag(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        parse_train_args(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert (
        message in err
        and err.count("\n") == 1
        and err.startswith(Path(sys.argv[0]).name + ": error: ")
    )


def test_cli_refuses_a_run_directory_and_names_changed_flags(dataset_dir, straight, tmp_path):
    shutil.copytree(straight[0], tmp_path / "run")
    base = ["--dataset", str(dataset_dir), "--out", str(tmp_path / "run"), "--no-progress"]
    with pytest.raises(SystemExit, match=r"already holds a run .*--resume .*--overwrite"):
        train_cli.main(base)
    with pytest.raises(SystemExit, match=r"env.reward_params.alpha \(--alpha\) \(saved 0.2"):
        train_cli.main([*base, "--resume", "--alpha", "0.5"])
    assert json.loads((tmp_path / "run" / "config.json").read_text()) == CONFIG.to_json()


def test_trained_policy_against_random_on_the_training_tasks(dataset_dir, straight):
    env = open_env(dataset_dir, "train", ENV)
    policy, _ = load_policy(straight[0])
    scores = compare_with_random(env, policy, 2, jax.random.PRNGKey(0))
    assert list(scores) == ["random", "trained (sampled)", "trained (greedy)"]
    for s in scores.values():
        assert s["episodes"] == 2 * env.num_tasks and np.isfinite(s["episode_return"])
        rates = [s["success_rate"], s["collision_rate"], s["out_of_bounds_rate"]]
        assert all(0.0 <= rate <= 1.0 for rate in rates)
    assert format_scores(scores).count("\n") == 3
    # The actors share one compiled rollout: each mode scores as it would alone.
    tasks = jnp.tile(jnp.arange(env.num_tasks, dtype=jnp.int32), 2)
    greedy = score_episodes(
        env,
        lambda k, obs, mode: jnp.argmax(policy(obs)[0], axis=-1),
        tasks,
        jax.random.PRNGKey(0),
        env.config.max_steps,
    )
    assert greedy[0] == pytest.approx(scores["trained (greedy)"], rel=1e-5)


def test_eval_flies_an_image_policy_as_no_map(dataset_dir, tmp_path):
    """The "w/o 3D map" ablation through eval.py: train.py's --observation images reaches the
    config, an image policy (8 x 8 from the 16 x 16 frame; untrained: the paper pipeline's test
    trains one) is flown as "no-map" on an eval env put in its observation mode from the saved
    policy, and a map method refuses it."""
    config, _ = parse_train_args(["--observation", "images"])
    assert config.env.observation == "images"
    images = dataclasses.replace(ENV, observation="images", image_side=8)
    eval_config = EvalConfig(camera=ENV.camera, detector_camera=None)
    env = open_env(dataset_dir, "eval", evaluation.eval_env_config(eval_config, images))
    policy = policy_config(env)
    obs = env.reset(jax.random.PRNGKey(0)).obs
    save_policy(
        tmp_path / "run" / "policy.npz",
        init_policy(jax.random.PRNGKey(0), policy),
        normalize.stats_init(obs),
        policy,
        normalize_obs=True,
    )
    act, meta = load_policy(tmp_path / "run")
    assert saved_config(meta).image_shape == (2, 8, 8)
    eval_cli.main(
        [
            "--checkpoint",
            str(tmp_path / "run"),
            "--methods",
            "no-map",
            "--dataset",
            str(dataset_dir),
            "--out",
            str(tmp_path / "eval"),
            "--max-steps",
            "2",
            "--plots",
            "0",
            *TINY_EVAL,
        ]
    )
    rows = [json.loads(line) for line in (tmp_path / "eval" / "episodes.jsonl").open()]
    assert {row["method"] for row in rows} == {"no-map"} and all(row["steps"] >= 1 for row in rows)
    with pytest.raises(ValueError, match="'apex' flies a policy of the 'maps' observation"):
        methods.actor("apex", evaluation.policy_env(env, saved_config(meta)), act)
