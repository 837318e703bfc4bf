"""The paper pipeline (`experiments.paper`) on a tiny dataset and budget: every cell of the five
tables runs once, a rerun skips finished cells, an interrupted training resumes from its
checkpoint, and the report refuses missing or corrupt cells."""

from __future__ import annotations

import json
import math
import shutil

import pytest

from apex_jax.agent.perception import Latency
from apex_jax.cli import paper as paper_cli
from apex_jax.core.geometry import Camera
from apex_jax.experiments import paper
from apex_jax.experiments.evaluation import EvalConfig
from apex_jax.experiments.training import TrainConfig
from apex_jax.ppo import checkpoint
from apex_jax.ppo.ppo import PPOConfig
from apex_jax.sim.env import EnvConfig
from apex_jax.sim.tasks import load_dataset

CAMERA = Camera(width=16, height=16, fov_deg=90.0, max_depth=100.0)
CONFIG = paper.PaperConfig(
    train=TrainConfig(
        total_steps=64,
        stage1_steps=32,
        checkpoint_every=1,
        checkpoint_envs=False,  # as PAPER_TRAIN
        env=EnvConfig(camera=CAMERA, max_steps=6, image_side=8),
        ppo=PPOConfig(num_envs=4, num_steps=8, num_epochs=1, num_minibatches=2),
    ),
    evaluation=EvalConfig(max_steps=4, camera=CAMERA, detector_camera=None),
    methods=("apex", "random"),
    ablations=("no-map", "apex"),
    alphas=(0.2,),
    budgets=(64,),  # the train config's own: Table 5's cell is the default one
    batch=2,
    runtime_stride=3,
    runtime_steps=2,
    latency=Latency(0.02, 0.01, 0.01),
    clock=0.1,
)
SEEDS = (0, 1)
TABLES = (1, 2, 3, 4, 5)


@pytest.fixture(scope="module")
def dataset_dir(trainable_dir):
    return trainable_dir


@pytest.fixture(scope="module")
def finished(dataset_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    done = paper.run(out, TABLES, SEEDS, CONFIG, dataset_dir, log=lambda *_: None)
    return out, done


def test_cells_are_listed_once_each_train_before_its_evaluations():
    cells = paper.cells(TABLES, SEEDS, CONFIG)
    assert len(cells) == len(set(cells))
    trains = {(c.method, c.alpha, c.steps, c.seed) for c in cells if c.trains}
    assert trains == {(kind, 0.2, None, s) for s in SEEDS for kind in ("train", "train-images")}
    for index, cell in enumerate(cells):
        if cell.policy() is not None:
            assert cell.policy() in cells[:index]
    # Table 1's apex cells are Table 2's alpha-0.2 cells, Table 4's and the 64-step budget's
    assert sum(c.method == "apex" for c in cells) == len(SEEDS)
    assert paper.Cell("no-map", 0.2, 0).policy() == paper.Cell("train-images", 0.2, 0)
    assert paper.Cell("runtime-sync", 0.2, 1).policy() == paper.Cell("train", 0.2, 1)
    two = paper.cells([2], [0], paper.PaperConfig(alphas=(0.2, 0.5)))
    assert [(c.method, c.alpha) for c in two] == [
        ("train", 0.2),
        ("apex", 0.2),
        ("train", 0.5),
        ("apex", 0.5),
    ]
    assert all(c.alpha is None for c in cells if c.method == "random")
    assert {c.method for c in paper.cells([1], [0], paper.PaperConfig())} == {
        "train",
        *paper.TABLES[1],
    }


def test_every_cell_runs_and_a_rerun_skips_them(finished, dataset_dir):
    out, done = finished
    assert set(done) == set(paper.cells(TABLES, SEEDS, CONFIG))
    assert paper.run(out, TABLES, SEEDS, CONFIG, dataset_dir, log=lambda *_: None) == []
    images = json.loads(
        paper.Cell("train-images", 0.2, 0).path(out).joinpath("config.json").read_text()
    )
    assert images["env"]["observation"] == "images"
    runtime = json.loads(paper.Cell("runtime-async", 0.2, 0).path(out).read_text())
    num_tasks = load_dataset(dataset_dir).tasks("eval").num_tasks
    assert runtime["tasks"] == list(range(0, num_tasks, CONFIG.runtime_stride))
    assert len(runtime["step_gaps_s"]) == len(runtime["rows"])


def test_report_tables_every_row_and_seed(finished, dataset_dir):
    out, _ = finished
    text = paper.report(out, TABLES, SEEDS, CONFIG, dataset_dir)
    rows = (*CONFIG.methods, "alpha 0.2", "runtime-async", "runtime-sync", "w/o 3D map", "APEX")
    for row in (*rows, "64 steps"):
        assert f"| {row} |" in text
    for table in paper.PAPER_NUMBERS:  # the paper's numbers under ours
        assert paper.TITLES[table] in text
    assert "| fbe | 4.49 | 66.02 |" in text and "| APEX | 0.97 | 345.51 |" in text
    assert (out / "report.md").read_text() == text
    beside = paper.report(out, [1], SEEDS[:1], CONFIG, dataset_dir, "one-seed.md")
    assert (out / "one-seed.md").read_text() == beside and f"Seeds {SEEDS[0]};" in beside
    assert (out / "report.md").read_text() == text
    for table in TABLES:
        assert (out / f"table-{table}.png").is_file()
    assert (out / "curves-4.png").is_file() and (out / "curves-3.png").exists() is not False


def test_report_refuses_a_missing_or_corrupt_cell(finished, dataset_dir, tmp_path):
    out, _ = finished
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    fbe = paper.Cell("random", None, 1).path(copy)
    fbe.unlink()
    with pytest.raises(ValueError, match=r"seed-1\.json \(missing\)"):
        paper.report(copy, [1], SEEDS, CONFIG, dataset_dir)
    fbe.write_text('{"rows": [')
    with pytest.raises(ValueError, match=r"seed-1\.json \(corrupt"):
        paper.report(copy, [1], SEEDS, CONFIG, dataset_dir)


def test_interrupted_training_resumes_from_its_checkpoint(dataset_dir, tmp_path):
    train_cell = paper.Cell("train", 0.2, 0)
    # max_minutes 0: the first update (a call's least progress) crosses the limit, is
    # checkpointed, and the run stops
    assert paper.run(tmp_path, [2], [0], CONFIG, dataset_dir, 0.0, log=lambda *_: None) == []
    run_dir = train_cell.path(tmp_path)
    assert checkpoint.read_meta(run_dir / "checkpoint.npz")["update"] == 1
    assert not (run_dir / "cell.json").exists()
    done = paper.run(tmp_path, [2], [0], CONFIG, dataset_dir, log=lambda *_: None)
    assert train_cell in done and paper.Cell("apex", 0.2, 0) in done
    cell = json.loads((run_dir / "cell.json").read_text())
    assert cell["updates"] == CONFIG.train.total_updates
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [row["update"] for row in rows] == list(range(1, CONFIG.train.total_updates + 1))


def test_a_budget_cell_trains_longer_with_the_same_stage_split(tmp_path):
    cell = paper.Cell("apex", 0.2, 1, 96)
    train_cell = cell.policy()
    assert train_cell == paper.Cell("train", 0.2, 1, 96)
    assert train_cell.path(tmp_path) == tmp_path / "train" / "alpha-0.2" / "steps-96" / "seed-1"
    assert cell.path(tmp_path).parts[-4:] == ("apex", "alpha-0.2", "steps-96", "seed-1.json")
    config = paper._train_config(CONFIG, train_cell)
    assert (config.total_steps, config.stage1_steps, config.seed) == (96, 48, 1)
    assert config.env.reward_params.alpha == 0.2 and config.env.observation == "maps"
    images = paper._train_config(CONFIG, paper.Cell("no-map", 0.5, 0).policy())
    assert images.env.observation == "images" and images.total_steps == 64
    default = paper._train_config(paper.PaperConfig(), paper.Cell("train", 0.2, 0, 10_000_000))
    assert default.stage1_steps is None  # 60 % of the 10M
    assert default.stage1_updates == math.ceil(6_000_000 / default.steps_per_update)
    rows = paper.table_cells(5, [0], paper.PaperConfig())
    assert [c.steps for row in rows.values() for c in row] == [None, 10_000_000, 100_000_000]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--max-minutes", "-1"], "--max-minutes: must be >= 0"),
        (["run", "--alpha", "0.5"], "unrecognized arguments: --alpha"),  # each cell sets its own
        (["run", "--observation", "images"], "unrecognized arguments: --observation"),
    ],
)
def test_cli_refuses_bad_flags(argv, message, capsys):
    with pytest.raises(SystemExit):
        paper_cli.main(argv)
    assert message in capsys.readouterr().err
