"""Episode videos (`apex_jax.experiments.video`): the re-flown episodes are the scored ones, and
the files decode with one frame per decision (plus the first frame and the held last one)."""

from __future__ import annotations

import imageio.v2 as imageio
import imageio.v3 as iio
import jax
import numpy as np
import pytest

from apex_jax.agent import methods
from apex_jax.core.geometry import Camera
from apex_jax.experiments import evaluation, video
from apex_jax.sim.env import AerialObjectNav, EnvConfig
from apex_jax.sim.picture import StatePainter
from apex_jax.sim.tasks import load_dataset

CAMERA = Camera(width=16, height=16, fov_deg=90.0, max_depth=100.0)
STEPS = 6
PANEL = 48


@pytest.fixture(scope="module")
def flown(tiny_dir):
    """Both eval tasks of the tiny suite flown by the paper's random agent (random actions and
    a stop: the keys decide everything), scored, then flown again for a video. Small programs
    to compile: one 16 x 16 frame, two masks, no detector."""
    config = evaluation.EvalConfig(
        max_steps=STEPS, camera=CAMERA, detector_camera=None, grounding="none"
    )
    env_config = evaluation.eval_env_config(config, EnvConfig(num_masks=2))
    env = AerialObjectNav(load_dataset(tiny_dir), "eval", env_config, allow_empty_attraction=True)
    act, _ = methods.actor("random", env)
    key = jax.random.PRNGKey(5)
    _, scored, _ = evaluation.evaluate(env, act, [0, 1], key, config, batch_size=2)
    flights, again = video.reflight(env, act, [0, 1], key, config, 2, 2, "random", PANEL)
    return env, scored, flights, again


def test_the_reflown_episodes_are_the_scored_ones(flown):
    env, scored, flights, again = flown
    for name, value in scored._asdict().items():
        np.testing.assert_array_equal(getattr(again, name), value, err_msg=name)
    for b, flight in enumerate(flights):
        assert len(flight.shots) == scored.steps[b] + 1 and flight.task == b
        np.testing.assert_array_equal(flight.end, scored.position[b])
        assert (flight.estimate is not None) == bool(scored.detected[b])
        np.testing.assert_allclose(flight.shots[0].position, env.arrays.tasks.start[b])
        assert flight.shots[0].camera.shape == (PANEL, PANEL, 3)
        assert flight.shots[0].views.attr.shape == env.config.grid.shape[:2]


def test_the_mp4_decodes_with_a_frame_per_decision(flown, tmp_path):
    env, scored, flights, _ = flown
    painter = StatePainter(env, PANEL)
    path = video.write_video(tmp_path / "random.mp4", flights, painter, fps=4, hold=3)
    assert path == tmp_path / "random.mp4"
    frames = imageio.mimread(path, format="FFMPEG")
    assert len(frames) == sum(scored.steps + 1 + 3)
    first = video.compose(painter, flights[0], 0)
    assert frames[0].shape == first.shape and first.shape[0] % 16 == first.shape[1] % 16 == 0
    # the camera and four square panels of 48 px with their gaps, padded to 16 px
    assert first.shape[1] == -(-(5 * PANEL + 4 * 4) // 16) * 16
    # lossy, but the picture: the mean error is a few grey levels
    assert np.abs(frames[0].astype(float) - first).mean() < 8.0


def test_without_ffmpeg_a_gif_holds_the_last_frame_longer(flown, tmp_path, monkeypatch):
    env, scored, flights, _ = flown
    monkeypatch.setattr(video, "has_ffmpeg", lambda: False)
    path = video.write_video(tmp_path / "random.mp4", flights, StatePainter(env, PANEL), 4, 3)
    assert path == tmp_path / "random.gif"
    frames = iio.imread(path, index=None, plugin="pillow")
    assert len(frames) == sum(scored.steps + 1)
    last = int(scored.steps[0])  # the first episode's last frame: 1 + 3 frame times of 250 ms
    assert iio.immeta(path, index=last, plugin="pillow")["duration"] == 1000


def test_outcome_text_names_the_verdict():
    row = {"success": False, "collided": False, "out_of_bounds": False, "detected": True}
    assert video.outcome_text({**row, "ne_m": 42.2}) == "failure: estimate 42 m from the goal"
    assert video.outcome_text({**row, "success": True, "ne_m": 3.24}) == (
        "success: estimate 3.2 m from the goal"
    )
    assert video.outcome_text({**row, "collided": True}) == "failure: collision"
    assert video.outcome_text({**row, "out_of_bounds": True}) == "failure: left the map"
    assert video.outcome_text({**row, "detected": False, "steps": 9}) == (
        "failure: no estimate in 9 decisions"
    )
