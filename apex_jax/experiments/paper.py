"""The paper's experiments as resumable cells: Tables 1-4 and the training-budget curve.

A cell is one job: training the policy of one (alpha, seed) (and observation, for the "w/o 3D
map" ablation, and training budget, for the curve), or evaluating one method with one seed (a
policy method flies the policy of the train cell of its alpha and seed). Each cell writes its
result atomically under the output directory; `run` skips the finished cells and resumes an
interrupted training from its checkpoint, so the whole set can be spread over many short GPU
calls (`max_minutes` stops after the update or evaluation that crosses it). `report` turns the
directory into markdown tables (mean and 95 % interval, per-seed values beside, the paper's
numbers under ours) and figures (bars with intervals, learning curves per train cell, SR against
budget), and refuses a missing or corrupt cell instead of averaging what is there.

    python -m apex_jax.cli.paper run --tables 1 2 3 4 5 --seeds 0 1 2 --out DIR \
        --max-minutes 8
    python -m apex_jax.cli.paper report --tables 1 2 3 4 5 --seeds 0 1 2 --out DIR

Tables (paper sec. 4): 1 methods, 2 alpha, 3 step latency and safe distance (the agent
runtime, async against sync, on every `runtime_stride`-th task), 4 ablations, 5 SR against
training budget (beyond the paper). Layout of DIR: train/alpha-A/[steps-N/]seed-S/ and
train-images/alpha-A/seed-S/ (`train.py` run directories, finished when they hold cell.json),
eval/METHOD/[alpha-A/[steps-N/]]seed-S.json (the episodes of one method and seed), report.md
and the figures.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from apex_jax.agent import methods
from apex_jax.agent.perception import Latency
from apex_jax.agent.policy import load_policy, saved_config
from apex_jax.agent.runtime import RuntimeConfig
from apex_jax.core.config import replace_path
from apex_jax.core.files import write_atomic
from apex_jax.experiments import evaluation, metrics
from apex_jax.experiments.evaluation import EvalConfig
from apex_jax.experiments.flags import (
    TRAIN_FLAGS,
)
from apex_jax.experiments.runtime_eval import fly_task
from apex_jax.experiments.training import DEFAULT_DATASET, TrainConfig, train
from apex_jax.ppo.ppo import PPOConfig
from apex_jax.sim.splits import env_of, load_split
from apex_jax.sim.tasks import load_dataset

__all__ = [
    "Cell",
    "PAPER_FLAGS",
    "PAPER_TRAIN",
    "PaperConfig",
    "TABLES",
    "cells",
    "report",
    "run",
    "table_cells",
]

TABLES = {
    1: ("apex", "heuristic", "fbe", "random", "no-tg"),
    2: ("apex",),
    3: ("runtime-async", "runtime-sync"),
    4: ("no-map", "heuristic", "no-tg", "apex"),
    5: ("apex",),
}
"""The methods each table evaluates: Table 1's five (paper sec. 4.2; "no-tg" is w/o TG), Table
2's policy at every alpha (sec. 4.3), Table 3's agent runtime in its two modes (sec. 4.2,
"Efficiency and Security"), Table 4's ablations (sec. 4.3: w/o 3D map, w/o RL-AD, w/o TG, APEX)
and the budget curve's policy at every training budget."""

TITLES = {
    1: "Table 1: methods",
    2: "Table 2: alpha",
    3: "Table 3: step latency and safe distance",
    4: "Table 4: ablations",
    5: "SR against training budget",
}

ABLATIONS = {"no-map": "w/o 3D map", "heuristic": "w/o RL-AD", "no-tg": "w/o TG", "apex": "APEX"}
"""Table 4's row names (paper Table 4) of its methods."""

PAPER_NUMBERS = {
    1: {
        "random": (1.12, 32.75, 3.37, 0.62, 0.0, 28.45, 9.68, 0.0, 0.83, 31.64, 5.00, 0.46),
        "fbe": (4.49, 66.02, 11.24, 2.57, 6.45, 63.52, 12.90, 6.45, 5.00, 65.38, 11.67, 3.5),
        "apex": (12.36, 55.59, 19.10, 9.13, 16.13, 51.74, 22.58, 13.03, 13.33, 54.59, 20.00, 10.14),
    },
    2: {
        "alpha 0.05": (5.83, 29.11, 9.17, 5.28),
        "alpha 0.1": (9.17, 41.92, 15.83, 8.23),
        "alpha 0.2": (13.33, 54.59, 20.00, 10.14),
        "alpha 0.5": (11.67, 58.55, 15.83, 9.65),
        "alpha 0.8": (12.50, 62.27, 16.67, 11.45),
        "alpha 1": (7.50, 66.44, 13.33, 4.85),
    },
    3: {"APEX": (0.97, 345.51), "L3MVN-Z": (1.26, 330.64), "TRAVEL": (1.71, 223.17)},
    4: {
        "w/o 3D map": (1.67, 45.62, 4.17, 0.73),
        "w/o RL-AD": (12.50, 42.08, 19.17, 10.11),
        "w/o TG": (5.00, 48.33, 9.17, 4.17),
        "APEX": (13.33, 54.59, 20.00, 10.14),
    },
}
"""The paper's numbers (UAV-ON in AirSim, one run each): Table 1's rows of the methods built here
(seen, unseen, overall x SR, NE, OSR, SPL; the heuristic and w/o TG appear only in its Table 4),
Table 2 and Table 4 (overall SR, NE, OSR, SPL) and Table 3 (step latency s, safe distance m)."""

PAPER_TRAIN = TrainConfig(
    total_steps=1_000_000,
    checkpoint_envs=False,
    ppo=PPOConfig(num_envs=4096, num_steps=16, num_minibatches=16),
)
"""The policy cells' training: the paper's 1M env steps (600k + 400k) on 4096 envs, with
learner-only checkpoints (a few MB instead of 852 MB of env states), so a long cell (the budget
curve's 100M steps: about 16 minutes on an H200) resumes on a fresh machine from its carried
checkpoint."""


@dataclasses.dataclass(frozen=True)
class PaperConfig:
    """train: every policy cell's run (`PAPER_TRAIN`; the cell sets its alpha, seed, observation
    and budget). evaluation: the flights (`EvalConfig`: APEX's 200 decisions, 256 x 256 mapping
    and 512 x 512 grounding frames). methods, ablations: Table 1's and Table 4's rows (`TABLES`;
    Table 4 names them by `ABLATIONS`). alpha: the policies of Tables 1, 3, 4 and the budget
    curve (0.2, the paper's best). alphas: Table 2's (0.05, 0.1, 0.2, 0.5, 0.8, 1.0). budgets:
    the curve's training budgets in env steps (1M, 10M, 100M; each run keeps train's split of
    its steps between the two curriculum stages). task_stride: evaluate every k-th task of the
    eval split (1: all 120). batch: tasks flown at once. runtime_stride: Table 3 flies every
    k-th eval task with the agent runtime (20: six tasks), for runtime_steps decisions (40), at
    latency (the oracle models' seconds, `Latency`'s describe 2.0, segment 0.3, detect 0.2)
    with every modelled second taking clock wall seconds (0.2); latencies are reported in
    modelled seconds."""

    train: TrainConfig = PAPER_TRAIN
    evaluation: EvalConfig = EvalConfig()
    methods: tuple[str, ...] = TABLES[1]
    ablations: tuple[str, ...] = TABLES[4]
    alpha: float = 0.2
    alphas: tuple[float, ...] = (0.05, 0.1, 0.2, 0.5, 0.8, 1.0)
    budgets: tuple[int, ...] = (1_000_000, 10_000_000, 100_000_000)
    task_stride: int = 1
    batch: int = 40
    runtime_stride: int = 20
    runtime_steps: int = 40
    latency: Latency = Latency()
    clock: float = 0.2


CELL_FIELDS = ("env.reward_params.alpha", "seed", "env.observation")
"""The `TrainConfig` fields each train cell sets itself (so `paper` has no flag for them)."""

PAPER_FLAGS = tuple(name for name in TRAIN_FLAGS if name not in CELL_FIELDS)
"""train.py's flags that `paper` takes: they set every cell's training alike."""

RUNTIME_METHODS = TABLES[3]
"""The evaluations flown one task at a time by the agent runtime (`experiments.runtime_eval`):
APEX's method ("apex": its map policy, grounded by the detector) in the runtime's two modes."""


def _policy_observation(method: str) -> str | None:
    """The observation mode of the trained policy an evaluation cell of `method` flies (None: it
    flies none; `agent.methods`), the runtime's cells flying APEX's."""
    return methods.lookup("apex" if method in RUNTIME_METHODS else method).policy


class Cell(NamedTuple):
    """One job: method "train" (a map policy) or "train-images" (an image policy, the "w/o 3D
    map" ablation), or an evaluation method; alpha None for a method that uses no policy; steps:
    the policy's training budget (None: `PaperConfig.train`'s)."""

    method: str
    alpha: float | None
    seed: int
    steps: int | None = None

    @property
    def trains(self) -> bool:
        return self.method.startswith("train")

    def path(self, out: Path) -> Path:
        """Its result: a run directory for a train cell, a JSON file for an evaluation."""
        alpha = [] if self.alpha is None else [f"alpha-{self.alpha:g}"]
        steps = [] if self.steps is None else [f"steps-{self.steps}"]
        if self.trains:
            return Path(out, self.method, *alpha, *steps, f"seed-{self.seed}")
        return Path(out, "eval", self.method, *alpha, *steps, f"seed-{self.seed}.json")

    def policy(self) -> Cell | None:
        """The train cell whose policy this evaluation flies (None: no policy)."""
        if self.trains or self.alpha is None:
            return None
        images = _policy_observation(self.method) == "images"
        return Cell("train-images" if images else "train", self.alpha, self.seed, self.steps)

    def label(self) -> str:
        alpha = "" if self.alpha is None else f" alpha {self.alpha:g}"
        steps = "" if self.steps is None else f" {self.steps} steps"
        return f"{self.method}{alpha}{steps} seed {self.seed}"


def _eval_cell(method: str, alpha: float, seed: int, steps: int | None = None) -> Cell:
    flies_policy = _policy_observation(method) is not None
    return Cell(method, alpha if flies_policy else None, seed, steps)


def _budget(steps: int, config: PaperConfig) -> int | None:
    return None if steps == config.train.total_steps else steps


def table_cells(table: int, seeds, config: PaperConfig) -> dict[str, list[Cell]]:
    """{row name: its evaluation cells, one per seed} of one table."""
    if table == 1:
        return {m: [_eval_cell(m, config.alpha, s) for s in seeds] for m in config.methods}
    if table == 2:
        return {f"alpha {a:g}": [_eval_cell("apex", a, s) for s in seeds] for a in config.alphas}
    if table == 3:
        return {m: [_eval_cell(m, config.alpha, s) for s in seeds] for m in RUNTIME_METHODS}
    if table == 4:
        return {
            ABLATIONS[m]: [_eval_cell(m, config.alpha, s) for s in seeds] for m in config.ablations
        }
    if table == 5:
        return {
            f"{n:,} steps": [_eval_cell("apex", config.alpha, s, _budget(n, config)) for s in seeds]
            for n in config.budgets
        }
    raise ValueError(f"tables must be among {tuple(TABLES)}, got {table}")


def cells(tables, seeds, config: PaperConfig) -> list[Cell]:
    """Every cell the tables need, each once: the evaluations without a policy first, then each
    train cell followed by the evaluations that fly its policy, so a call that stops early
    leaves few trained policies waiting for their evaluations."""
    evaluations = [c for t in tables for row in table_cells(t, seeds, config).values() for c in row]
    trains = dict.fromkeys(train for c in evaluations if (train := c.policy()) is not None)
    flown = [[train, *(e for e in evaluations if e.policy() == train)] for train in trains]
    unflown = [c for c in evaluations if c.policy() is None]
    return list(dict.fromkeys([*unflown, *(c for group in flown for c in group)]))


def _done(cell: Cell, out: Path) -> bool:
    path = cell.path(out)
    return (path / "cell.json").is_file() if cell.trains else path.is_file()


def _write_json(path: Path, value: dict) -> None:
    write_atomic(path, lambda file: json.dump(value, file), mode="w")


def _train_config(config: PaperConfig, cell: Cell) -> TrainConfig:
    train_config = replace_path(config.train, "env.reward_params.alpha", cell.alpha)
    if cell.method == "train-images":
        train_config = replace_path(train_config, "env.observation", "images")
    if cell.steps is not None:  # the same split between the curriculum's stages
        stage1 = config.train.stage1_steps  # None: 60 % of any total
        if stage1 is not None:
            stage1 = round(cell.steps * stage1 / config.train.total_steps)
        train_config = dataclasses.replace(
            train_config, total_steps=cell.steps, stage1_steps=stage1
        )
    return dataclasses.replace(train_config, seed=cell.seed)


@functools.cache
def _eval_split(dataset_dir: Path, evaluation_config: EvalConfig, base):
    """(split, env) of the eval split under `eval_env_config`, built once per process."""
    env_config = evaluation.eval_env_config(evaluation_config, base)
    data = load_split(dataset_dir, "eval", env_config, build=True)
    return data, env_of(data, env_config)


@functools.cache
def _baseline_actor(method: str, env):
    return methods.actor(method, env)


def _train_cell(cell: Cell, out: Path, config: PaperConfig, dataset_dir: Path, stop_at, log):
    run_dir = cell.path(out)
    train_config = _train_config(config, cell)
    state, rows = train(
        train_config,
        run_dir,
        dataset_dir,
        resume=(run_dir / "checkpoint.npz").is_file(),
        progress=False,
        log=log,
        stop_at=stop_at,
    )
    if int(state.update) == train_config.total_updates:
        _write_json(
            run_dir / "cell.json", {"updates": int(state.update), "wall_s": rows[-1]["wall_s"]}
        )


def _runtime_rows(cell: Cell, data, env, policy, config: PaperConfig) -> tuple[list, list]:
    """Table 3's episodes: the agent runtime in the cell's mode over every runtime_stride-th
    task, seeded by the cell; (rows, per-episode step gaps in modelled seconds)."""
    runtime = RuntimeConfig(
        mode=cell.method.removeprefix("runtime-"), max_steps=config.runtime_steps, seed=cell.seed
    )
    rows, gaps = [], []
    for task in range(0, env.num_tasks, config.runtime_stride):
        row, episode = fly_task(
            env, data, task, policy, config.evaluation, runtime, config.latency, config.clock
        )
        rows.append(row)
        gaps.append((np.diff([0.0, *episode.action_times]) / config.clock).tolist())
    return rows, gaps


def _run_cell(cell: Cell, out: Path, config: PaperConfig, dataset_dir: Path, stop_at, log):
    started = time.perf_counter()
    if cell.trains:
        return _train_cell(cell, out, config, dataset_dir, stop_at, log)
    data, env = _eval_split(dataset_dir, config.evaluation, config.train.env)
    policy_cell = cell.policy()
    if policy_cell is None:  # one actor per method: its runner compiles once for every seed
        policy, (act, grounding) = None, _baseline_actor(cell.method, env)
    else:
        policy, meta = load_policy(policy_cell.path(out))
        env = evaluation.policy_env(env, saved_config(meta))
    extra = {}
    if cell.method in RUNTIME_METHODS:
        rows, extra["step_gaps_s"] = _runtime_rows(cell, data, env, policy, config)
        tasks = [row["task"] for row in rows]
    else:
        if policy is not None:
            act, grounding = methods.actor(cell.method, env, policy)
        tasks = np.arange(0, env.num_tasks, config.task_stride)
        seen = np.asarray(env.arrays.tasks.seen)[tasks]
        record, rollout, _ = evaluation.evaluate(
            env,
            act,
            tasks,
            jax.random.PRNGKey(cell.seed),
            dataclasses.replace(config.evaluation, grounding=grounding),
            config.batch,
        )
        rows = evaluation.episode_rows(cell.method, cell.seed, tasks, record, rollout, seen)
        tasks = tasks.tolist()
    _write_json(
        cell.path(out),
        {
            "cell": cell._asdict(),
            "device": jax.devices()[0].device_kind,
            "wall_s": time.perf_counter() - started,
            "tasks": tasks,
            "rows": rows,
            **extra,
        },
    )


def run(
    out: Path,
    tables,
    seeds,
    config: PaperConfig = PaperConfig(),
    dataset_dir: Path = DEFAULT_DATASET,
    max_minutes: float | None = None,
    log: Callable = print,
) -> list[Cell]:
    """Run the unfinished cells of `tables` x `seeds` in `cells`' order; returns the cells
    finished by this call. With max_minutes it stops after the training update or the
    evaluation that crosses the limit (an interrupted training resumes from its checkpoint next
    time), having made at least one of them. An evaluation whose policy is not trained yet
    waits for a later call."""
    stop_at = None if max_minutes is None else time.monotonic() + 60.0 * max_minutes
    finished, started = [], False
    for cell in cells(tables, seeds, config):
        if _done(cell, Path(out)):
            continue
        if started and stop_at is not None and time.monotonic() >= stop_at:
            log(f"out of time before {cell.label()}")
            break
        needs = cell.policy()
        if needs is not None and not _done(needs, Path(out)):
            continue
        log(f"cell {cell.label()} ...")
        started = True  # every call makes progress: at least one update or evaluation
        _run_cell(cell, Path(out), config, Path(dataset_dir), stop_at, log)
        if _done(cell, Path(out)):
            finished.append(cell)
    return finished


def _records(cell_list: list[Cell], out: Path, goals, tasks) -> tuple[list, list]:
    """Each evaluation cell's (EpisodeRecord, rows); ValueError naming every missing or corrupt
    one."""
    records, problems = [], []
    for cell in cell_list:
        path = cell.path(out)
        try:
            data = json.loads(path.read_text())
            if data["tasks"] != tasks.tolist() or len(data["rows"]) != len(tasks):
                raise ValueError("not the configured tasks")
            records.append((evaluation.record_from_rows(data["rows"], goals, tasks), data["rows"]))
        except FileNotFoundError:
            problems.append(f"{path} (missing)")
        except (ValueError, KeyError, TypeError) as error:
            problems.append(f"{path} (corrupt: {type(error).__name__} {error})")
    if problems:
        raise ValueError("cannot report; run the pipeline first: " + "; ".join(problems))
    return [r for r, _ in records], [rows for _, rows in records]


def _per_seed_table(rows: dict[str, tuple[list, np.ndarray]], seeds) -> str:
    names = ("SR", "NE", "OSR", "SPL")
    body = [
        [name, str(seed), *(f"{overall[m]:.2f}" for m in names)]
        for name, (records, seen) in rows.items()
        for seed, record in zip(seeds, records, strict=True)
        for overall in [metrics.summarize_groups(record, seen)["overall"]]
    ]
    return metrics.markdown_grid(["row", "seed", *(f"{m} (overall)" for m in names)], body)


def _paper_table(table: int) -> list[str]:
    """The paper's numbers of `table` (`PAPER_NUMBERS`) as markdown lines; [] if it has none."""
    numbers = PAPER_NUMBERS.get(table)
    if numbers is None:
        return []
    if table == 1:
        header = [f"{g.capitalize()} {m}" for g in metrics.GROUPS for m in metrics.TABLE1_METRICS]
    elif table == 3:
        header = ["Step Latency (s)", "Safe Dist. (m)"]
    else:
        header = [f"Overall {m}" for m in metrics.TABLE1_METRICS]
    body = [[name, *(f"{v:.2f}" for v in values)] for name, values in numbers.items()]
    intro = "\nThe paper (UAV-ON in AirSim, one run):\n"
    return [intro, metrics.markdown_grid(["Method", *header], body)]


def _runtime_stats(rows: dict[str, tuple[list, list]]) -> dict[str, dict]:
    """Table 3 from the runtime cells: per mode, the step latency (modelled s, each episode's
    mean gap between actions), safe distance (m) and SR (%) as `metrics.interval`s over seeds
    and tasks, and the episodes."""
    stats = {}
    for name, (records, seed_rows) in rows.items():
        latency = np.array([[row["latency_s"] for row in r] for r in seed_rows])
        values = [metrics.episode_values(r) for r in records]
        stats[name] = {
            "Step Latency (s)": metrics.interval(latency),
            "Safe Dist. (m)": metrics.interval(np.stack([v["safe_distance"] for v in values])),
            "SR (%)": metrics.interval(np.stack([v["SR"] for v in values])),
            "Episodes": latency.size,
        }
    return stats


def _runtime_table(stats: dict[str, dict]) -> str:
    header = ["Method", *next(iter(stats.values()))]

    def cell(value) -> str:
        return str(value) if isinstance(value, int) else metrics.format_cell(value)

    body = [[name, *map(cell, row.values())] for name, row in stats.items()]
    return metrics.markdown_grid(header, body)


def _figure(path: Path, draw, title: str, width: float = 5.0) -> None:
    from apex_jax.experiments.viz import plt

    figure, ax = plt.subplots(figsize=(width, 3.2))
    draw(ax)
    ax.set_title(title)
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


def _mean_and_errors(intervals: dict) -> tuple[np.ndarray, list[np.ndarray]]:
    """(means, [below, above]) of intervals ({name: (mean, low, high)}), for matplotlib's yerr."""
    mean, low, high = (np.array([value[i] for value in intervals.values()]) for i in range(3))
    return mean, [mean - low, high - mean]


def _bars(intervals: dict, label: str):
    """A bar per name of intervals ({name: (mean, low, high)}) at its mean, the interval as its
    error bar."""
    mean, errors = _mean_and_errors(intervals)

    def draw(ax):
        ax.bar(list(intervals), mean, yerr=errors, capsize=4, color="tab:blue")
        ax.set_ylabel(label)

    return draw


def _budget_curve(results: dict, budgets):
    def draw(ax):
        for group, colour in (("unseen", "tab:orange"), ("overall", "tab:blue")):
            mean, errors = _mean_and_errors({n: r[group]["SR"] for n, r in results.items()})
            ax.errorbar(
                budgets,
                mean,
                yerr=errors,
                capsize=4,
                marker="o",
                color=colour,
                label=group,
            )
        ax.set_xscale("log")
        ax.set_xlabel("training env steps")
        ax.set_ylabel("SR (%)")
        ax.legend()

    return draw


def _learning_curves(train_cells: list[Cell], out: Path):
    def draw(ax):
        for cell in train_cells:
            lines = (cell.path(out) / "metrics.jsonl").read_text().splitlines()
            rows = [json.loads(line) for line in lines]
            steps = [row["env_steps"] for row in rows]
            ax.plot(steps, [row["success_rate"] for row in rows], label=cell.label(), lw=1)
        ax.set_xlabel("env steps")
        ax.set_ylabel("training success rate")
        ax.legend(fontsize=6, ncol=2)

    return draw


def report(
    out: Path,
    tables,
    seeds,
    config: PaperConfig = PaperConfig(),
    dataset_dir=DEFAULT_DATASET,
    name: str = "report.md",
) -> str:
    """out/name (report.md) and its figures (table-N.png; curves-N.png, the learning curves of
    the train cells a table flies; table-5.png, SR against budget) of the finished cells;
    returns the markdown. ValueError if any cell the tables need is missing or corrupt. A
    second name keeps tables of other seeds or budgets beside the first report."""
    out = Path(out)
    split = load_dataset(dataset_dir).tasks("eval")
    goals = np.asarray(split.goal)
    parts = []
    for table in tables:
        stride = config.runtime_stride if table == 3 else config.task_stride
        tasks = np.arange(0, split.num_tasks, stride)
        seen = np.asarray(split.seen)[tasks]
        table_rows = table_cells(table, seeds, config)
        loaded = {name: _records(cells, out, goals, tasks) for name, cells in table_rows.items()}
        rows = {name: (records, seen) for name, (records, _) in loaded.items()}
        results = {name: metrics.summarize_seeds(r, s) for name, (r, s) in rows.items()}
        title = TITLES[table]
        if table == 3:
            runtime = _runtime_stats(loaded)
            body = [
                f"The agent runtime, async against sync, on {len(tasks)} eval tasks (every "
                f"{stride}th), {config.runtime_steps} decisions, model latencies "
                f"{config.latency.describe_s:g} / {config.latency.segment_s:g} / "
                f"{config.latency.detect_s:g} s (describe / segment / detect), clock "
                f"{config.clock:g}; latencies in modelled seconds.\n",
                _runtime_table(runtime),
            ]
            latency = {name: row["Step Latency (s)"] for name, row in runtime.items()}
            draw = _bars(latency, "step latency (s, modelled)")
        else:
            body = [metrics.markdown_table(results), "\nPer seed:\n", _per_seed_table(rows, seeds)]
            sr = {name: r["overall"]["SR"] for name, r in results.items()}
            draw = (
                _budget_curve(results, config.budgets)
                if table == 5
                else _bars(sr, "SR (%), overall")
            )
        _figure(out / f"table-{table}.png", draw, title, 1.2 * len(results) + 2)
        trains = list(dict.fromkeys(c.policy() for cs in table_rows.values() for c in cs))
        trains = [c for c in trains if c is not None]
        figures = [f"\n![{title}](table-{table}.png)\n"]
        if trains:
            _figure(out / f"curves-{table}.png", _learning_curves(trains, out), title, 7.0)
            figures.append(f"![learning curves, {title}](curves-{table}.png)\n")
        parts += [
            f"## {title}\n",
            f"Seeds {', '.join(map(str, seeds))}; {len(tasks)} eval tasks ({int(seen.sum())} "
            "seen); mean [95 % bootstrap interval over seeds and tasks].\n",
            *body,
            *_paper_table(table),
            *figures,
        ]
    text = "\n".join(parts)
    (out / name).write_text(text)
    return text
