"""Data-parallel training (`ppo.sharding`) on four forced host devices: one update on four
devices is the one-device update up to reduction order, a checkpoint written on four resumes on
one, and `train.py --devices 4` runs end to end.

The suite's processes have one CPU device (forcing four slows every other test a little), so
`test_on_four_forced_host_devices` runs this file again in a pytest process of its own with
XLA_FLAGS=--xla_force_host_platform_device_count=4; the other tests run only there."""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from apex_jax.cli import train as train_cli
from apex_jax.experiments.flags import parse_train_args
from apex_jax.experiments.training import TrainConfig, train
from apex_jax.ppo import sharding
from apex_jax.ppo.ppo import PPOConfig

FLAGS = (
    "--num-envs", "8", "--num-steps", "4", "--num-minibatches", "2", "--num-epochs", "1",
    "--total-steps", "64", "--stage1-steps", "32", "--checkpoint-every", "1",
)  # fmt: skip
FOUR = "--xla_force_host_platform_device_count=4"
on_four = pytest.mark.skipif(jax.device_count() < 4, reason="runs in the four-device process")

CONFIG = TrainConfig(
    total_steps=64,
    stage1_steps=32,
    checkpoint_every=1,
    ppo=PPOConfig(num_envs=8, num_steps=4, num_epochs=1, num_minibatches=2),
)
"""What FLAGS give train.py (the default env, Warp kernels included): the CLI test then reuses
the executables the other tests compiled."""


@pytest.fixture(scope="module")
def dataset_dir(trainable_dir):
    return trainable_dir


def run(dataset_dir, out, **kwargs):
    return train(CONFIG, out, dataset_dir, progress=False, log=lambda *_: None, **kwargs)


def assert_same_learning(a, b):
    """The same update up to reduction-order rounding. Statistics agree to float rounding.
    Adam divides each gradient by its own scale, so a parameter whose gradient is nearly zero
    can step by up to lr either way on a rounding difference: parameters and moments must agree
    to 1e-5 but for a few of them, and none may be further apart than those steps allow."""
    for name in ("obs_stats", "reward_scaler"):
        leaves = (jax.tree.leaves(getattr(state, name)) for state in (a, b))
        for x, y in zip(*leaves, strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
    steps = CONFIG.total_updates * CONFIG.ppo.num_epochs * CONFIG.ppo.num_minibatches
    for name in ("params", "opt"):
        leaves = (jax.tree.leaves(getattr(state, name)) for state in (a, b))
        gaps = np.concatenate(
            [
                np.abs(np.asarray(x, np.float64) - np.asarray(y)).ravel()
                for x, y in zip(*leaves, strict=True)
            ]
        )
        assert np.mean(gaps > 1e-5) < 1e-3, (name, np.mean(gaps > 1e-5))
        assert gaps.max() <= 2 * CONFIG.ppo.lr * steps, (name, gaps.max())
    assert int(a.update) == int(b.update)


@pytest.fixture(scope="module")
def one_device(dataset_dir, tmp_path_factory):
    return run(dataset_dir, tmp_path_factory.mktemp("one"))[0]


@pytest.mark.skipif(jax.device_count() >= 4, reason="this is the four-device process")
def test_on_four_forced_host_devices():
    flags = " ".join([os.environ.get("XLA_FLAGS", ""), FOUR]).strip()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            __file__,
            "-q",
            "-o",
            "addopts=",
            "-p",
            "no:cacheprovider",
        ],
        env={**os.environ, "XLA_FLAGS": flags},
        capture_output=True,
        text=True,
        check=False,
        timeout=900,
    )
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert "1 skipped" in done.stdout  # this test, and every other one ran


@on_four
def test_four_devices_are_there():
    assert jax.device_count() >= 4


@on_four
def test_four_devices_learn_what_one_does(dataset_dir, one_device, tmp_path):
    state, rows = run(dataset_dir, tmp_path, devices=4)
    assert len(state.env_state.done.sharding.device_set) == 4  # the envs are split
    assert len(jax.tree.leaves(state.params)[0].sharding.device_set) == 4  # replicated
    assert_same_learning(state, one_device)
    assert rows[-1]["stage"] == 2


@on_four
def test_checkpoint_written_on_four_resumes_on_one(dataset_dir, one_device, tmp_path):
    run(dataset_dir, tmp_path, devices=4, until_update=1)
    state, _ = run(dataset_dir, tmp_path, devices=1, resume=True)
    assert_same_learning(state, one_device)


@on_four
def test_train_cli_on_four_devices(dataset_dir, tmp_path, capsys):
    out = tmp_path / "run"
    train_cli.main(
        [*FLAGS, "--dataset", str(dataset_dir), "--out", str(out), "--devices", "4"]
        + ["--compare-episodes", "0", "--no-progress", "--no-compile-cache"]
    )
    assert "64 env steps" in capsys.readouterr().out
    assert (out / "checkpoint.npz").is_file()


def test_flags_give_the_tests_config():
    assert parse_train_args(list(FLAGS))[0] == CONFIG


@on_four
@pytest.mark.parametrize(
    ("devices", "message"), [(3, "divisible by the number of devices"), (99, "devices must be")]
)
def test_bad_device_counts_are_refused(dataset_dir, tmp_path, devices, message):
    with pytest.raises(ValueError, match=message):
        run(dataset_dir, tmp_path, devices=devices)


def test_per_env_without_mesh_is_vmap():
    fn = sharding.per_env(lambda x: x * 2, None)
    np.testing.assert_array_equal(np.asarray(fn(np.arange(4.0))), [0, 2, 4, 6])


@on_four
def test_mesh_spans_the_first_devices():
    mesh = sharding.device_mesh(2)
    assert mesh.size == 2 and mesh.axis_names == (sharding.AXIS,)
