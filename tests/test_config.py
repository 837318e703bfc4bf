"""The configuration tree (`core.config`): JSON round trips, flags generated from fields, and
the values that must be defined once (cameras, grid, success radius, backend, action set)."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import re
from pathlib import Path

import pytest

from apex_jax.agent.perception import Latency
from apex_jax.agent.world import FlightModel
from apex_jax.cli import eval as eval_cli
from apex_jax.core import maps, raycast
from apex_jax.core.config import add_flags, diff, field_docs, from_dict, from_flags, replace_path
from apex_jax.core.geometry import (
    DETECTOR_CAMERA,
    EVAL_CAMERA,
    MAP_GRID,
    TRAIN_CAMERA,
    Camera,
    GridSpec,
)
from apex_jax.core.rewards import RewardParams
from apex_jax.experiments import evaluation, metrics
from apex_jax.experiments.evaluation import EvalConfig
from apex_jax.experiments.flags import parse_train_args
from apex_jax.experiments.training import QUICK_REWARD, TrainConfig
from apex_jax.ppo.ppo import PPOConfig
from apex_jax.sim import motion, offline, render
from apex_jax.sim.env import EnvConfig
from apex_jax.sim.geodesic import SUCCESS_RADIUS
from apex_jax.sim.perception.captions import PerceptionParams
from apex_jax.sim.perception.detector import DetectorParams
from apex_jax.sim.scenes.spec import SceneSpec
from apex_jax.sim.tasks import TaskConfig
from apex_jax.sim.tasks.tiers import SPLIT_SIZES

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = (
    TrainConfig,
    PPOConfig,
    EnvConfig,
    evaluation.EvalConfig,
    RewardParams,
    TaskConfig,
    offline.CoverageConfig,
)


@dataclasses.dataclass(frozen=True)
class Leaf:
    """size: how many. ratio / scale: two numbers. names, more: labels."""

    size: int = 3
    ratio: float = 0.5
    scale: float = 2.0
    names: tuple[str, ...] = ("a",)
    more: str = "x"


@dataclasses.dataclass(frozen=True)
class Root:
    """leaf: a nested config. camera: an optional camera. on: a switch (50% of the time)."""

    leaf: Leaf = Leaf()
    camera: Camera | None = None
    on: bool = True


def test_field_docs_parse_shared_and_single_names():
    docs = field_docs(Leaf)
    assert docs["size"] == "how many."
    assert docs["ratio"] == docs["scale"] == "two numbers."
    assert docs["names"] == docs["more"] == "labels."


@pytest.mark.parametrize("cls", CONFIGS)
def test_every_config_field_is_documented(cls):
    assert set(field_docs(cls)) == {field.name for field in dataclasses.fields(cls)}


@pytest.mark.parametrize("cls", CONFIGS)
def test_defaults_round_trip_through_json(cls):
    tree = cls()
    assert from_dict(cls, json.loads(json.dumps(dataclasses.asdict(tree)))) == tree


def test_from_dict_nested_partial_and_errors():
    tree = from_dict(Root, {"leaf": {"size": 5, "names": ["p", "q"]}, "camera": {"width": 8}})
    assert tree.leaf == Leaf(size=5, names=("p", "q")) and tree.camera == Camera(width=8)
    assert from_dict(Root, {"camera": None}).camera is None
    assert isinstance(from_dict(Leaf, {"ratio": 1}).ratio, float)
    with pytest.raises(ValueError, match=r"config.leaf: unknown Leaf fields \['sise'\]"):
        from_dict(Root, {"leaf": {"sise": 5}})
    with pytest.raises(ValueError, match="config.leaf: expected a mapping"):
        from_dict(Root, {"leaf": 3})
    changed = replace_path(TrainConfig(), "env.reward_params.alpha", 0.5)
    assert [path for path, _, _ in diff(TrainConfig().to_json(), changed.to_json())] == [
        "env.reward_params.alpha"
    ]
    with pytest.raises(ValueError, match="backend"):
        replace_path(TrainConfig(), "env.backend", "cuda")  # every level's checks run


def test_flags_come_from_the_fields():
    parser = argparse.ArgumentParser()
    add_flags(parser, Root(), ("leaf.size", "leaf.names", "on"))
    helps = {action.dest: action.help for action in parser._actions}
    assert helps["leaf.size"] == "how many. (default: 3)"
    assert "50%" in parser.format_help()
    args = parser.parse_args(["--size", "7", "--names", "u", "v", "--no-on"])
    assert from_flags(Root(), args, ("leaf.size", "leaf.names", "on")) == Root(
        leaf=Leaf(size=7, names=("u", "v")), on=False
    )
    with pytest.raises(ValueError, match="not a field"):
        add_flags(argparse.ArgumentParser(), Root(), ("leaf.nope",))


def test_cli_defaults_are_the_trees_defaults():
    config, _ = parse_train_args([])
    assert config == TrainConfig()
    args = eval_cli.parse_args(["--methods", "random", "--out", "runs/nowhere"])
    assert eval_cli.eval_config(args) == evaluation.EvalConfig()
    assert eval_cli.env_config(args) == evaluation.eval_env_config(evaluation.EvalConfig())
    config, _ = parse_train_args(["--num-epochs", "2", "--alpha", "0.5", "--backend", "jax"])
    assert config.ppo.num_epochs == 2 and config.env.reward_params.alpha == 0.5
    assert config.env.map_params.backend == config.env.render_params.backend == "jax"


def test_each_value_is_defined_once():
    # cameras
    assert EnvConfig().camera is TRAIN_CAMERA and offline.CoverageConfig().camera is TRAIN_CAMERA
    assert TaskConfig().view_camera is EVAL_CAMERA and evaluation.EvalConfig().camera is EVAL_CAMERA
    assert evaluation.EvalConfig().detector_camera is DETECTOR_CAMERA
    assert {(c.fov_deg, c.max_depth) for c in (TRAIN_CAMERA, EVAL_CAMERA, DETECTOR_CAMERA)} == {
        (TRAIN_CAMERA.fov_deg, TRAIN_CAMERA.max_depth)
    }
    # the episode map
    grids = (EnvConfig().grid, offline.CoverageConfig().grid, TaskConfig().map_grid)
    assert all(grid is MAP_GRID for grid in grids) and MAP_GRID == GridSpec()
    # success radius: the env's, the task builder's and the metrics' are one constant
    assert EnvConfig().success_radius == TaskConfig().success_radius == SUCCESS_RADIUS
    assert inspect.signature(metrics.is_success).parameters["radius"].default == SUCCESS_RADIUS
    # collision model
    assert (
        (TaskConfig().drone_radius, TaskConfig().sweep_step)
        == (EnvConfig().drone_radius, EnvConfig().sweep_step)
        == (motion.DRONE_RADIUS, motion.SWEEP_STEP)
    )
    # backend: one default, one field for both kernels
    backend = raycast.DEFAULT_BACKEND
    assert maps.MapParams().backend == render.RenderParams().backend == backend
    assert EnvConfig().backend == TrainConfig().env.backend == backend
    other = "jax" if backend == "warp" else "warp"
    config = EnvConfig(backend=other)
    assert config.map_params.backend == config.render_params.backend == other
    # action set
    assert EnvConfig().action_set in motion.ACTION_SETS


def _sources():
    for path in [*sorted((ROOT / "apex_jax").rglob("*.py")), ROOT / "train.py", ROOT / "eval.py"]:
        yield path, ast.parse(path.read_text())


def test_no_literal_copies_of_the_shared_values():
    """Cameras are built from literals only in core.geometry; no backend default is a string
    literal (they all read core.raycast.DEFAULT_BACKEND)."""
    for path, tree in _sources():
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Call)
                and getattr(node.func, "id", None) == "Camera"
                and (node.args or node.keywords)
                and path.name != "geometry.py"
            ):
                assert all(
                    not isinstance(k.value, ast.Constant)
                    for k in node.keywords
                    if k.arg in ("fov_deg", "max_depth")
                ), f"{path}:{node.lineno}"
            defaults = []
            if isinstance(node, ast.AnnAssign) and getattr(node.target, "id", "") == "backend":
                defaults.append(node.value)
            if isinstance(node, ast.arguments):
                names = [a.arg for a in node.args[len(node.args) - len(node.defaults) :]]
                defaults += [d for n, d in zip(names, node.defaults, strict=True) if n == "backend"]
            if isinstance(node, ast.Call) and any(
                isinstance(a, ast.Constant) and a.value == "--backend" for a in node.args
            ):
                defaults += [k.value for k in node.keywords if k.arg == "default"]
            for value in defaults:
                assert not isinstance(value, ast.Constant), f"{path}:{value.lineno}"


def _literal_copies(path: Path, tree: ast.AST) -> list[str]:
    """Where a source copies a shared default as a literal: a flag's default equal to a camera
    side or the episode length, a split size given a literal outside `SplitSizes` and the tiers,
    the map grid built anew outside core.geometry."""
    shared = {TRAIN_CAMERA.width, EVAL_CAMERA.width, DETECTOR_CAMERA.width, EvalConfig().max_steps}
    sizes = set(SPLIT_SIZES)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "add_argument":
            found += [
                f"{path}:{node.lineno} flag default {k.value.value}"
                for k in node.keywords
                if k.arg == "default"
                and isinstance(k.value, ast.Constant)
                and type(k.value.value) is int
                and k.value.value in shared
            ]
        if isinstance(node, ast.arguments):
            named = node.args[len(node.args) - len(node.defaults) :]
            found += [
                f"{path}:{d.lineno} {a.arg} = {d.value}"
                for a, d in zip(named, node.defaults, strict=True)
                if a.arg in sizes and isinstance(d, ast.Constant) and d.value is not None
            ]
        if (
            isinstance(node, ast.Call)
            and getattr(node.func, "id", None) == "GridSpec"
            and not (node.args or node.keywords)
            and path.name != "geometry.py"
        ):
            found.append(f"{path}:{node.lineno} GridSpec()")
    return found


def test_shared_defaults_are_defined_once():
    """Camera sides and the episode length reach the CLIs' flags from the configs, the split
    sizes from `SplitSizes`, the map grid from `core.geometry.MAP_GRID`; the scan finds a copy."""
    assert [hit for path, tree in _sources() for hit in _literal_copies(path, tree)] == []
    copy = ast.parse(
        "p.add_argument('--camera', default=256)\n"
        "def f(num_train_scenes=9): ...\n"
        "grid = GridSpec()\n"
    )
    assert len(_literal_copies(Path("x.py"), copy)) == 3


def test_the_default_budget_trains_with_bounded_terms_and_paper_reward_restores_eq_5_to_7():
    assert parse_train_args([])[0].env.reward_params == QUICK_REWARD
    assert parse_train_args(["--paper-reward"])[0].env.reward_params == RewardParams()
    alpha = parse_train_args(["--paper-reward", "--alpha", "0.5"])[0].env.reward_params
    assert alpha == RewardParams(alpha=0.5)


def test_compile_cache_flags(tmp_path, monkeypatch):
    import os

    import jax

    from apex_jax.experiments.flags import COMPILE_CACHE, use_compile_cache

    _, args = parse_train_args(["--no-compile-cache"], compile_cache=True)
    assert args.no_compile_cache and args.compile_cache == COMPILE_CACHE
    before = jax.config.jax_compilation_cache_dir
    min_time = jax.config.jax_persistent_cache_min_compile_time_secs
    use_compile_cache(args)
    assert jax.config.jax_compilation_cache_dir == before
    monkeypatch.setenv("WARP_CACHE_PATH", "")  # restored (unset) after the test
    monkeypatch.delenv("WARP_CACHE_PATH")
    try:
        _, args = parse_train_args(["--compile-cache", str(tmp_path)], compile_cache=True)
        assert jax.config.jax_compilation_cache_dir == str(tmp_path)
        assert os.environ["WARP_CACHE_PATH"] == str(tmp_path / "warp")  # Warp's kernels beside
    finally:  # the rest of this worker's tests run without a persistent cache, as before
        jax.config.update("jax_compilation_cache_dir", before)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", min_time)
    assert "compile_cache" not in vars(parse_train_args([])[1])  # the benchmarks time compiles


@pytest.mark.parametrize(
    ("cls", "field", "bad", "edge", "bound"),
    [
        (DetectorParams, "box_threshold", 1.5, 1.0, "in [0, 1]"),
        (DetectorParams, "max_range", 0.0, 1e-9, "finite and > 0"),
        (DetectorParams, "box_noise", -1e-9, 0.0, "finite and >= 0"),
        (PerceptionParams, "goal_mean", float("nan"), 0.0, "in [0, 1]"),
        (PerceptionParams, "mask_size_slope", -1.0, 1e-9, "finite and > 0"),
        (Latency, "describe_s", float("inf"), 0.0, "finite and >= 0"),
        (FlightModel, "clock", -0.5, 0.0, "finite and >= 0"),
        (SceneSpec, "voxel_size", 0.0, 0.25, "finite and > 0"),
    ],
)
def test_configs_refuse_a_field_out_of_its_range(cls, field, bad, edge, bound):
    """`core.checks.check_fields` behind the dataclasses' range checks: the bound itself is
    allowed (unless open), NaN and inf never, and the message names Class.field."""
    assert getattr(cls(**{field: edge}), field) == edge
    message = rf"^{cls.__name__}\.{field} must be {re.escape(bound)}, got"
    with pytest.raises(ValueError, match=message):
        cls(**{field: bad})
