"""The pictures of `experiments.viz`: a task from above (`plot_task`), the three map slices
(`plot_map_slices`) and the learning curves (`plot_learning_curve`), their artists checked
against the arguments and their files decoded as PNG."""

from __future__ import annotations

import math

import jax.numpy as jnp
import matplotlib.image
import numpy as np
import pytest
from tiny import TENT, TINY, small_dataset

from apex_jax.core import maps
from apex_jax.core.geometry import GridSpec
from apex_jax.experiments import viz
from apex_jax.experiments.viz import plot_learning_curve, plot_map_slices, plot_task, plt
from apex_jax.sim import scenes
from apex_jax.sim.picture import top_down

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(autouse=True)
def no_open_figures():
    """Each test starts and ends with no pyplot figure open (closing what it left)."""
    plt.close("all")
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def dataset():
    """The tiny suite's dataset (`tiny_dir`'s, built once per session)."""
    return small_dataset(**TINY)


def decoded(path, shape):
    """The RGBA pixels of the PNG at `path`, checked to be a picture of `shape` (rows, columns)
    with more than one colour in it."""
    data = path.read_bytes()
    assert data[:8] == PNG and len(data) > 5_000, (path, len(data))
    pixels = matplotlib.image.imread(path)
    assert pixels.shape == (*shape, 4), pixels.shape
    assert len(np.unique(pixels.reshape(-1, 4), axis=0)) > 10  # not a blank canvas
    return pixels


def offsets(ax, label):
    """The points f64[N, 2] of the scatter labelled `label` in `ax`."""
    [collection] = [c for c in ax.collections if c.get_label() == label]
    return np.asarray(collection.get_offsets(), np.float64).reshape(-1, 2)


# ------------------------------------------------------------------------------------------
# plot_task
# ------------------------------------------------------------------------------------------


def eval_task(dataset, task):
    """(scene, start, goal, target) of eval task `task`, as eval.py's plot_episodes reads them."""
    tasks = dataset.tasks("eval")
    return (
        int(tasks.scene[task]),
        np.asarray(tasks.start[task]),
        np.asarray(tasks.goal[task]),
        int(tasks.target[task]),
    )


def test_plot_task_draws_the_scene_start_goal_distractors_region_and_path(dataset, tmp_path):
    """The scene's top view over its extent, the start and goal where the task has them, one
    cross per other instance of the goal's class (the task's distractor count), the map
    region centred on the start, and the trajectory through each of its points; the figure
    saves as a 480 x 480 PNG at 80 dpi."""
    scene, start, goal, target = eval_task(dataset, 0)
    path = start + np.arange(5)[:, None] * np.array([0.0, -10.0, 0.0])  # four forward moves
    ax = plot_task(dataset, scene, start, goal, target, path, "task 0: a bench")
    size_x, size_y = (n * dataset.spec.voxel_size for n in dataset.labels[scene].shape[:2])
    assert ax.get_title() == "task 0: a bench"
    assert ax.get_xlim() == (0, size_x) and ax.get_ylim() == (0, size_y)
    [image] = ax.get_images()
    np.testing.assert_array_equal(image.get_array(), top_down(dataset.labels[scene]))
    assert image.get_extent() == [0, size_x, 0, size_y]

    np.testing.assert_allclose(offsets(ax, "start"), start[None, :2])
    np.testing.assert_allclose(offsets(ax, "goal"), goal[None, :2])
    crosses = offsets(ax, "distractors")
    same = dataset.objects[scene][scenes.CLASSES[target]]
    assert len(crosses) == int(dataset.tasks("eval").distractors[0]) == len(same) - 1 > 0
    assert np.min(np.linalg.norm(crosses - goal[:2], axis=1)) > 1e-3  # the goal is no cross
    assert {tuple(p) for p in crosses.round(3)} < {tuple(p) for p in same[:, :2].round(3)}

    [region] = ax.patches
    extent = dataset.config.map_extent
    assert region.get_linestyle() == "--" and not region.get_fill()
    np.testing.assert_allclose(region.get_xy(), start[:2] - np.array(extent[:2]) / 2)
    assert (region.get_width(), region.get_height()) == extent[:2]

    [line] = ax.get_lines()
    assert line.get_label() == "trajectory"
    np.testing.assert_allclose(np.transpose(line.get_data()), path[:, :2])
    legend = {text.get_text() for text in ax.get_legend().get_texts()}
    assert legend == {"trajectory", "distractors", "goal", "start"}
    out = tmp_path / "task0.png"
    ax.figure.savefig(out, dpi=80)
    decoded(out, (480, 480))


def test_plot_task_draws_into_a_given_axes_and_without_a_trajectory(dataset):
    """With ax given it draws there (cli/viz.py's grid of panels) and makes no figure of its
    own; without a trajectory there is no line and no legend entry for one."""
    figure = plt.figure(figsize=(8, 4))
    grid = figure.add_gridspec(1, 2)
    given = figure.add_subplot(grid[1])
    scene, start, goal, target = eval_task(dataset, 1)
    assert plot_task(dataset, scene, start, goal, target, ax=given) is given
    assert plt.get_fignums() == [figure.number] and given.get_lines() == []
    assert given.get_title() == ""
    assert {t.get_text() for t in given.get_legend().get_texts()} == {
        "distractors",
        "goal",
        "start",
    }


def test_plot_task_of_a_class_absent_from_the_scene_has_no_distractors(dataset):
    """A goal class with no instance listed in the scene (the docstring's distractors are the
    class's other instances: none) draws no crosses instead of failing."""
    scene, start, goal, _ = eval_task(dataset, 0)
    assert "tent" not in dataset.objects[scene]
    ax = plot_task(dataset, scene, start, goal, TENT, np.stack([start, start + 10.0]))
    assert offsets(ax, "distractors").shape == (0, 2)
    assert len(ax.get_lines()[0].get_xdata()) == 2


# ------------------------------------------------------------------------------------------
# plot_map_slices
# ------------------------------------------------------------------------------------------

GRID = GridSpec(shape=(6, 5, 4), voxel_size=5.0, origin=(-15.0, -12.5, -10.0))


def small_maps() -> maps.MapState:
    """`maps.init` of a 6 x 5 x 4 grid with a few voxels set (x, y, z): attraction 0.8 at
    (1, 3, 2) and 0.3 at (1, 3, 0); exploration 1 at (4, 0, 1) and 0.5 at (2, 2, 3); an
    obstacle at (0, 4, 3)."""
    state = maps.init(GRID)
    return state._replace(
        attr=state.attr.at[1, 3, 2].set(0.8).at[1, 3, 0].set(0.3),
        expl=state.expl.at[4, 0, 1].set(1.0).at[2, 2, 3].set(0.5),
        obst=state.obst.at[0, 4, 3].set(True),
    )


def test_plot_map_slices_shows_each_map_north_up_at_its_level(tmp_path):
    """Three panels, attraction / exploration / obstacle in their colour maps, each image the
    map's max over z (level None) or its slice at the level, x to the right and north (+y) up:
    voxel (x, y) is pixel (row Y - 1 - y, column x); each panel has a colour bar."""
    axes = plot_map_slices(small_maps(), levels=(None, 1, 3))
    assert len(axes) == 3
    titles = [ax.get_title() for ax in axes]
    assert titles == ["attr (max over z)", "expl (z = 1)", "obst (z = 3)"]
    images = [np.asarray(ax.get_images()[0].get_array()) for ax in axes]
    assert all(image.shape == (5, 6) for image in images)  # (Y, X)
    expected = [np.zeros((5, 6), np.float32) for _ in range(3)]
    expected[0][5 - 1 - 3, 1] = 0.8  # the max over z, not the 0.3 below it
    expected[1][5 - 1 - 0, 4] = 1.0  # z = 1 only: the 0.5 at z = 3 is not in the slice
    expected[2][5 - 1 - 4, 0] = 1.0
    for image, want, title in zip(images, expected, titles, strict=True):
        np.testing.assert_allclose(image, want, err_msg=title)
    cmaps = [ax.get_images()[0].get_cmap().name for ax in axes]
    assert cmaps == ["magma", "viridis", "gray_r"]
    figure = axes[0].figure
    assert len(figure.axes) == 6  # the panels and their colour bars
    out = tmp_path / "maps.png"
    figure.savefig(out, dpi=50)
    decoded(out, (200, 600))


def test_plot_map_slices_fills_given_axes_and_refuses_a_wrong_number_of_levels():
    """Given axes are filled and returned as they are (the default levels: max over z
    everywhere); levels must name one per map (a ValueError, not a silent short drawing)."""
    figure = plt.figure()
    given = [figure.add_subplot(1, 3, i) for i in (1, 2, 3)]
    assert plot_map_slices(small_maps(), axes=given) is given
    assert [ax.get_title() for ax in given] == [
        f"{name} (max over z)" for name in ("attr", "expl", "obst")
    ]
    assert np.asarray(given[1].get_images()[0].get_array()).max() == 1.0  # 0.5 and 1.0: max
    assert plt.get_fignums() == [figure.number]
    with pytest.raises(ValueError):
        plot_map_slices(small_maps(), levels=(None, None))


def test_plot_map_slices_reads_half_precision_maps():
    """Maps stored in bfloat16 (`maps.init` dtype) are drawn as float32 values."""
    state = maps.init(GRID, "bfloat16")
    state = state._replace(attr=state.attr.at[2, 1, 0].set(jnp.bfloat16(0.5)))
    axes = plot_map_slices(state)
    image = np.asarray(axes[0].get_images()[0].get_array())
    assert image.dtype == np.float32 and image[5 - 1 - 1, 2] == 0.5 and image.sum() == 0.5


# ------------------------------------------------------------------------------------------
# plot_learning_curve
# ------------------------------------------------------------------------------------------


def rows(returns, successes, stage1=2, per_update=8):
    """`training.train` metrics rows: update u (from 1) at env step u * per_update, stage 1 for
    the first `stage1` updates, then stage 2."""
    return [
        {
            "update": u,
            "stage": 1 if u <= stage1 else 2,
            "env_steps": u * per_update,
            "wall_s": 0.5 * u,
            "sps": 100.0,
            "episode_return": r,
            "success_rate": s,
        }
        for u, (r, s) in enumerate(zip(returns, successes, strict=True), 1)
    ]


@pytest.fixture
def kept(monkeypatch):
    """The figures plot_learning_curve closes, kept open for the test to read (closed by
    `no_open_figures`)."""
    figures = []
    monkeypatch.setattr(viz.plt, "close", figures.append)
    return figures


def lines(ax) -> dict:
    """label -> (x, y) of each line in `ax`."""
    return {line.get_label(): tuple(map(list, line.get_data())) for line in ax.get_lines()}


def test_learning_curve_of_one_run_with_the_stage_switch_and_a_baseline(tmp_path, kept):
    """One run (a list of rows): return and success rate against env steps, the stage switch
    at the last stage-1 update's env steps, the baseline drawn where it has the metric, the
    title above; a PNG of 11 x 4 inches at 80 dpi in a folder made for it."""
    run = rows([-2.0, -1.0, 0.5, 1.5], [0.0, 0.25, 0.5, 0.75])
    out = tmp_path / "new" / "curve.png"
    assert plot_learning_curve(run, str(out), "4 updates", {"success_rate": 0.1}) == out
    decoded(out, (320, 880))
    [figure] = kept
    assert figure.get_suptitle() == "4 updates"
    returns, success = figure.axes
    assert (returns.get_title(), success.get_title()) == ("episode return", "success rate")
    steps = [8, 16, 24, 32]
    assert lines(returns) == {
        "policy": (steps, [-2.0, -1.0, 0.5, 1.5]),
        "stage 2": ([16, 16], [0, 1]),
    }
    assert lines(success) == {
        "policy": (steps, [0.0, 0.25, 0.5, 0.75]),
        "random policy": ([0, 1], [0.1, 0.1]),
        "stage 2": ([16, 16], [0, 1]),
    }
    assert all(ax.get_xlabel() == "env steps" for ax in figure.axes)


def test_learning_curve_of_several_seeds_and_of_stage_one_only(tmp_path, kept):
    """Several runs ({label: rows}) give one line each per panel; a run still in stage 1 has
    no stage switch, and without a title there is none."""
    runs = {
        "seed 0": rows([0.0, 1.0, 2.0], [0.0, 0.5, 1.0], stage1=5),
        "seed 1": rows([1.0, 1.0, 1.0], [0.2, 0.2, 0.2], stage1=5),
    }
    plot_learning_curve(runs, tmp_path / "seeds.png")
    decoded(tmp_path / "seeds.png", (320, 880))
    [figure] = kept
    assert figure.get_suptitle() == ""
    for ax, name in zip(figure.axes, ("episode_return", "success_rate"), strict=True):
        assert lines(ax) == {
            label: ([8, 16, 24], [row[name] for row in run]) for label, run in runs.items()
        }
    assert plt.fignum_exists(figure.number)  # only because `kept` stopped the close


def test_learning_curve_draws_nan_as_a_gap_and_closes_its_figure(tmp_path, monkeypatch):
    """A run whose metrics turn NaN (a diverged learner's last rows) still gives its picture,
    the NaN points kept as gaps of the line; the figure is closed once saved."""
    run = rows([1.0, math.nan, 2.0, math.nan], [0.0, 0.5, math.nan, 1.0])
    figures = []
    monkeypatch.setattr(viz.plt, "close", figures.append)
    plot_learning_curve(run, tmp_path / "nan.png")
    decoded(tmp_path / "nan.png", (320, 880))
    returns, success = figures[0].axes
    x, y = lines(returns)["policy"]
    assert x == [8, 16, 24, 32] and np.isnan(y).tolist() == [False, True, False, True]
    assert np.isnan(lines(success)["policy"][1]).tolist() == [False, False, True, False]
    monkeypatch.undo()
    plt.close("all")
    plot_learning_curve(run, tmp_path / "again.png")
    assert plt.get_fignums() == [] and (tmp_path / "again.png").read_bytes()[:8] == PNG


@pytest.mark.parametrize("runs", [[], {}, {"seed 0": []}], ids=["no rows", "no runs", "empty"])
def test_learning_curve_without_rows_is_a_value_error_and_writes_nothing(tmp_path, runs):
    """No run, or a run without rows, is a ValueError saying so; no file, no open figure."""
    with pytest.raises(ValueError, match="at least one row"):
        plot_learning_curve(runs, tmp_path / "none.png")
    assert not (tmp_path / "none.png").exists() and plt.get_fignums() == []


def test_a_row_without_a_metric_raises_and_leaves_no_figure_open(tmp_path):
    """A row lacking a plotted metric raises its KeyError, and the figure is closed all the
    same."""
    run = [{"env_steps": 8, "stage": 1, "episode_return": 1.0}]
    with pytest.raises(KeyError, match="success_rate"):
        plot_learning_curve(run, tmp_path / "partial.png")
    assert plt.get_fignums() == []
