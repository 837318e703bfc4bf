"""The method registry (`apex_jax.agent.methods`): a method added in one place is flown by eval.py
and the difficulty report; the registry refuses bad entries and agrees with docs/benchmark.md."""

from __future__ import annotations

import json
import re
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from test_evaluation import TINY_EVAL

from apex_jax.agent import methods
from apex_jax.agent.methods import Method
from apex_jax.cli import eval as eval_cli
from apex_jax.experiments import difficulty
from apex_jax.sim.tasks import load_dataset

BENCHMARK = Path(__file__).resolve().parents[1] / "docs" / "benchmark.md"


@pytest.fixture
def registry():
    """The registry as it was before the test, put back after it: what a test registers is gone
    (every module that imported `METHODS` holds the same dict)."""
    saved = dict(methods.METHODS)
    yield methods.METHODS
    methods.METHODS.clear()
    methods.METHODS.update(saved)


def climb(env, key, state):
    """The toy rule: "ascend" (5 m up) at every decision, i32[]."""
    del key, state
    return jnp.int32(env.action_names.index("ascend"))


def test_eval_py_flies_a_method_registered_in_one_place(registry, tiny_dir, tmp_path, capsys):
    """One `register` call, and eval.py knows the method, estimates its cost (the default),
    flies it with the detector and writes its episodes; the difficulty report would fly it too
    (a rule that knows nothing)."""
    methods.register(Method("always-up", methods.rule(climb), "nothing", knows_nothing=True))
    assert difficulty.flown_methods()[-2:] == ("always-up", "oracle")
    out = tmp_path / "eval"
    eval_cli.main(
        [
            "--methods",
            "always-up",
            "--dataset",
            str(tiny_dir),
            "--out",
            str(out),
            "--max-steps",
            "3",
            *TINY_EVAL,
            "--plots",
            "0",
        ]
    )
    assert "2 episodes (always-up 2)" in capsys.readouterr().out
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert [row["method"] for row in rows] == ["always-up", "always-up"]
    starts = np.asarray(load_dataset(tiny_dir).tasks("eval").start)
    # each decision climbed 5 m, unless the detector or the scene ended the episode before
    flown = [
        row for row in rows if not (row["detected"] or row["collided"] or row["out_of_bounds"])
    ]
    assert flown and all(row["steps"] >= 1 for row in rows)
    for row in flown:
        assert row["steps"] == 3 and row["path_m"] == pytest.approx(15.0)
        start = starts[row["task"]]
        np.testing.assert_allclose(row["final_point"], start + [0.0, 0.0, 15.0], atol=1e-4)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["results"]["always-up"]["overall"]["episodes"] == 2
    assert "| always-up |" in (out / "table.md").read_text()


def test_register_refuses_a_taken_name_and_lookup_names_the_known_ones(registry):
    toy = Method("always-up", methods.rule(climb), "nothing")
    assert methods.register(toy) is toy and methods.lookup("always-up") is toy
    with pytest.raises(ValueError, match="'always-up' is registered already"):
        methods.register(Method("always-up", methods.rule(climb), "nothing"))
    with pytest.raises(ValueError, match="'apex' is registered already"):
        methods.register(Method("apex", methods.rule(climb), "nothing"))
    with pytest.raises(ValueError, match=r"unknown method 'l3mvn'; choose from \('apex', "):
        methods.lookup("l3mvn")
    # a method nobody timed costs DEFAULT_CPU_S an episode of 200 decisions
    assert methods.cpu_estimate_s({"always-up": 10, "fbe": 2}, 100) == pytest.approx(
        (10 * methods.DEFAULT_CPU_S + 2 * methods.lookup("fbe").cpu_s) / 2
    )


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"name": "up,down"}, "without commas"),
        ({"name": ""}, "without commas"),
        ({"grounding": "oracle"}, "grounding must be one of"),
        ({"policy": "pixels"}, "policy must be None or one of"),
        ({"cpu_s": 0.0}, "cpu_s must be > 0"),
    ],
)
def test_a_method_refuses_bad_fields(fields, message):
    with pytest.raises(ValueError, match=message):
        Method(**{"name": "toy", "make": methods.rule(climb), "reads": "nothing", **fields})


def test_the_benchmark_table_lists_every_method_and_what_it_reads():
    """docs/benchmark.md's "Baselines and what they may use" has one row per registered method,
    its last column the method's `reads`."""
    section = BENCHMARK.read_text().split("## Baselines and what they may use")[1]
    rows = [line for line in section.split("\n\n")[0].splitlines() if line.startswith("| `")]
    table = {}
    for line in rows:
        cells = [cell.strip() for cell in line.strip("|").split("|")]
        match = re.match(r"`([^`]+)`", cells[0])
        assert match, line
        table[match.group(1)] = cells[-1]
    assert table == {name: method.reads for name, method in methods.METHODS.items()}
