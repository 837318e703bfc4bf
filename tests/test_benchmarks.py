"""The benchmarks' shared helpers (`apex_jax.experiments.benchmarking`), the raycast benchmark's
NumPy baseline, and that every benchmark imports as `benchmarks.X` without sys.path edits."""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from apex_jax.core.geometry import Camera, GridSpec, pixel_rays
from apex_jax.experiments.benchmarking import Timing, provenance, result_path, time_steps

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
MODULES = sorted(p.stem for p in BENCHMARKS.glob("*.py") if p.stem != "__init__")


@dataclasses.dataclass(frozen=True)
class Inner:
    shape: tuple[int, int] = (2, 3)


@dataclasses.dataclass(frozen=True)
class Outer:
    inner: Inner = Inner()
    name: str = "x"
    path: Path = Path("data/apex")


def test_provenance_has_every_key_and_serialises_a_nested_dataclass():
    record = provenance(Outer(), rows=[{"a": (1, 2)}])
    assert set(record) == {
        "device",
        "platform",
        "device_count",
        "jax_version",
        "jaxlib_version",
        "numpy_version",
        "warp_version",
        "python",
        "command",
        "utc",
        "git_commit",
        "config",
        "rows",
    }
    assert record["config"] == {"inner": {"shape": [2, 3]}, "name": "x", "path": "data/apex"}
    assert record["rows"] == [{"a": [1, 2]}]
    assert record["command"].startswith("python ")
    assert record["device_count"] >= 1
    assert json.loads(json.dumps(record)) == record


def test_provenance_without_config():
    assert provenance()["config"] is None


def test_time_steps_threads_the_state_and_times_the_first_call_apart():
    calls = []

    def step(count):
        calls.append(count)
        return count + 1

    timing, final = time_steps(step, 0, repeats=4)
    assert final == 5 and calls == [0, 1, 2, 3, 4]  # repeats + 1 calls, each fed the last output
    assert isinstance(timing, Timing) and len(timing.times) == 4
    assert timing.compile_s >= 0 and timing.median_s == float(np.median(timing.times))


def test_result_path_names_the_device():
    path = result_path("raycast")
    assert path.parent == BENCHMARKS.parent / "runs" / "benchmarks"  # ignored by git
    assert result_path("raycast", BENCHMARKS / "results").parent == BENCHMARKS / "results"
    assert path.name.startswith("raycast-") and path.suffix == ".json"


def test_numpy_baseline_on_one_ray_along_x():
    raycast_bench = importlib.import_module("benchmarks.raycast_bench")
    # One pixel looking along +x from x = 1 m, a surface at 22 m: samples every 2.5 m at
    # x = 3.5, 6, 8.5, ..., 21 fall in voxels 0, 1, 1, 2, 2, 3, 3, 4 of a 5 m row; the nearest
    # sample of voxel i > 0 is 5 i metres away, of voxel 0 2.5 m; the point at x = 23 is voxel 4.
    camera = Camera(width=1, height=1)
    grid = GridSpec(shape=(10, 3, 3), voxel_size=5.0, origin=(0.0, -7.5, -7.5))
    expl, obst = np.zeros(grid.shape, np.float32), np.zeros(grid.shape, bool)
    raycast_bench.numpy_ray_sampling_update(
        expl,
        obst,
        np.array([[22.0]]),
        np.array([1.0, 0.0, 0.0]),
        np.eye(3),
        np.asarray(pixel_rays(camera), np.float64),
        camera,
        grid,
    )
    expected = np.zeros(grid.shape)
    for i, d in enumerate([2.5, 5.0, 10.0, 15.0, 20.0]):
        expected[i, 1, 1] = 10.0 * math.exp(-3.0 * d / 50.0)
    np.testing.assert_allclose(expl, expected, rtol=1e-6)
    assert np.argwhere(obst).tolist() == [[4, 1, 1]]


@pytest.mark.parametrize("name", MODULES)
def test_benchmark_imports_as_a_module_without_sys_path_edits(name):
    assert "sys.path" not in (BENCHMARKS / f"{name}.py").read_text()
    module = importlib.import_module(f"benchmarks.{name}")
    assert callable(module.main)  # imported, not run: main is guarded by __name__


def test_same_episodes_names_the_rows_and_fields_that_differ(tmp_path, capsys):
    """Two episodes.jsonl files: equal but for latency is the same flight (exit 0); a changed
    field, a missing row or a repeated key is named (exit 1, ValueError)."""
    same_episodes = importlib.import_module("benchmarks.same_episodes")
    rows = [
        {"method": "apex", "seed": 0, "task": t, "ne_m": 10.0 + t, "latency_s": 0.1 * t}
        for t in range(3)
    ]

    def write(name, table):
        path = tmp_path / name
        path.write_text("".join(json.dumps(row) + "\n" for row in table))
        return str(path)

    first = write("a.jsonl", rows)
    slower = write("b.jsonl", [{**row, "latency_s": 9.0} for row in rows])
    assert same_episodes.main([first, slower]) == 0
    assert "3 of 3 rows equal" in capsys.readouterr().out
    moved = write("c.jsonl", [rows[0], {**rows[1], "ne_m": 0.5}])
    assert same_episodes.main([first, moved]) == 1
    printed = capsys.readouterr().out
    assert "apex seed 0 task 1: ne_m" in printed and "apex seed 0 task 2: missing" in printed
    assert "1 of 3 rows equal" in printed
    with pytest.raises(ValueError, match="a second row"):
        same_episodes.read_rows(Path(write("d.jsonl", [rows[0], rows[0]])))
