"""The paper's experiments as one resumable pipeline of cells: Table 1 (methods) and Table 2
(alpha) so far.

A cell is one job: training the policy of one (alpha, seed), or evaluating one method with one
seed (a policy method flies the policy of the train cell of its alpha and seed). Each cell
writes its result atomically under the output directory; `run` skips the finished cells and
resumes an interrupted training from its checkpoint, so the whole set can be spread over many
short GPU calls (`max_minutes` stops after the update or evaluation that crosses it). `report`
turns the directory into markdown tables (mean and 95 % interval, per-seed values beside) and
bar charts, and refuses a missing or corrupt cell instead of averaging what is there.

    python -m apex_jax.experiments.paper run --tables 1 2 --seeds 0 1 2 --out DIR --max-minutes 8
    python -m apex_jax.experiments.paper report --tables 1 2 --seeds 0 1 2 --out DIR

Layout of DIR: train/alpha-A/seed-S/ (a `train.py` run directory, finished when it holds
cell.json), eval/METHOD/alpha-A/seed-S.json or eval/METHOD/seed-S.json (the episodes of one
method and seed), report.md and table-N.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from apex_jax.agent.policy import load_policy
from apex_jax.core.config import Parser, add_flags, parse_flags, replace_path
from apex_jax.core.files import write_atomic
from apex_jax.experiments import evaluation, metrics
from apex_jax.experiments.cli import (
    TRAIN_FLAGS,
    add_compile_cache_flag,
    positive_int,
    use_compile_cache,
)
from apex_jax.experiments.evaluation import EvalConfig
from apex_jax.experiments.training import DEFAULT_DATASET, TrainConfig, train
from apex_jax.ppo.ppo import PPOConfig
from apex_jax.sim.splits import env_of, load_split
from apex_jax.sim.tasks import load_dataset

__all__ = [
    "Cell",
    "PAPER_TRAIN",
    "PaperConfig",
    "TABLES",
    "cells",
    "main",
    "report",
    "run",
    "table_cells",
]

TABLES = {1: ("apex", "heuristic", "fbe", "random", "no-tg"), 2: ("apex",)}
"""The methods each table evaluates: Table 1's five (paper sec. 4.2; "no-tg" is w/o TG), Table
2's policy at every alpha (sec. 4.3)."""

PAPER_TRAIN = TrainConfig(
    total_steps=1_000_000,
    ppo=PPOConfig(num_envs=4096, num_steps=16, num_minibatches=16),
)
"""The policy cells' training: the paper's 1M env steps (600k + 400k) on 4096 envs."""


@dataclasses.dataclass(frozen=True)
class PaperConfig:
    """train: every policy cell's run (`PAPER_TRAIN`; the cell sets its alpha and seed).
    evaluation: the flights (`EvalConfig`: APEX's 200 decisions, 256 x 256 mapping and 512 x 512
    grounding frames). methods: Table 1's rows (`TABLES`). alpha: Table 1's policies (0.2, the
    paper's best). alphas: Table 2's
    (0.05, 0.1, 0.2, 0.5, 0.8, 1.0). task_stride: evaluate every k-th task of the eval split
    (1: all 120). batch: tasks flown at once."""

    train: TrainConfig = PAPER_TRAIN
    evaluation: EvalConfig = EvalConfig()
    methods: tuple[str, ...] = TABLES[1]
    alpha: float = 0.2
    alphas: tuple[float, ...] = (0.05, 0.1, 0.2, 0.5, 0.8, 1.0)
    task_stride: int = 1
    batch: int = 40


class Cell(NamedTuple):
    """One job: method "train" (a policy) or an evaluation method; alpha None for a method
    that uses no policy."""

    method: str
    alpha: float | None
    seed: int

    def path(self, out: Path) -> Path:
        """Its result: a run directory for "train", a JSON file for an evaluation."""
        alpha = [] if self.alpha is None else [f"alpha-{self.alpha:g}"]
        if self.method == "train":
            return Path(out, "train", *alpha, f"seed-{self.seed}")
        return Path(out, "eval", self.method, *alpha, f"seed-{self.seed}.json")

    def policy(self) -> Cell | None:
        """The train cell whose policy this evaluation flies (None: no policy)."""
        if self.method == "train" or self.alpha is None:
            return None
        return Cell("train", self.alpha, self.seed)

    def label(self) -> str:
        alpha = "" if self.alpha is None else f" alpha {self.alpha:g}"
        return f"{self.method}{alpha} seed {self.seed}"


def _eval_cell(method: str, alpha: float, seed: int) -> Cell:
    return Cell(method, alpha if method in evaluation.POLICY_METHODS else None, seed)


def table_cells(table: int, seeds, config: PaperConfig) -> dict[str, list[Cell]]:
    """{row name: its evaluation cells, one per seed} of one table."""
    if table == 1:
        return {m: [_eval_cell(m, config.alpha, s) for s in seeds] for m in config.methods}
    if table == 2:
        return {f"alpha {a:g}": [_eval_cell("apex", a, s) for s in seeds] for a in config.alphas}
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
    return (path / "cell.json").is_file() if cell.method == "train" else path.is_file()


def _write_json(path: Path, value: dict) -> None:
    write_atomic(path, lambda file: json.dump(value, file), mode="w")


def _train_config(config: PaperConfig, cell: Cell) -> TrainConfig:
    alpha = replace_path(config.train, "env.reward_params.alpha", cell.alpha)
    return dataclasses.replace(alpha, seed=cell.seed)


@functools.cache
def _eval_env(dataset_dir: Path, evaluation_config: EvalConfig, base):
    env_config = evaluation.eval_env_config(evaluation_config, base)
    return env_of(load_split(dataset_dir, "eval", env_config, build=True), env_config)


@functools.cache
def _baseline_actor(method: str, env):
    return evaluation.method_actor(method, env)


def _run_cell(cell: Cell, out: Path, config: PaperConfig, dataset_dir: Path, stop_at, log):
    started = time.perf_counter()
    if cell.method == "train":
        run_dir = cell.path(out)
        resume = (run_dir / "checkpoint.npz").is_file()
        state, rows = train(
            _train_config(config, cell),
            run_dir,
            dataset_dir,
            resume=resume,
            progress=False,
            log=log,
            stop_at=stop_at,
        )
        if int(state.update) == config.train.total_updates:
            _write_json(
                run_dir / "cell.json", {"updates": int(state.update), "wall_s": rows[-1]["wall_s"]}
            )
        return
    env = _eval_env(dataset_dir, config.evaluation, config.train.env)
    tasks = np.arange(0, env.num_tasks, config.task_stride)
    seen = np.asarray(env.arrays.tasks.seen)[tasks]
    policy_cell = cell.policy()
    if policy_cell is None:  # one actor per method: its runner compiles once for every seed
        act, grounding = _baseline_actor(cell.method, env)
    else:
        act, grounding = evaluation.method_actor(
            cell.method, env, load_policy(policy_cell.path(out))[0]
        )
    record, rollout, _ = evaluation.evaluate(
        env,
        act,
        tasks,
        jax.random.PRNGKey(cell.seed),
        dataclasses.replace(config.evaluation, grounding=grounding),
        config.batch,
    )
    _write_json(
        cell.path(out),
        {
            "cell": cell._asdict(),
            "device": jax.devices()[0].device_kind,
            "wall_s": time.perf_counter() - started,
            "tasks": tasks.tolist(),
            "rows": evaluation.episode_rows(cell.method, cell.seed, tasks, record, rollout, seen),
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
    """Run the unfinished cells of `tables` x `seeds` in order; returns the cells finished by
    this call. With max_minutes it stops after the training update or the evaluation that
    crosses the limit (an interrupted training resumes from its checkpoint next time), having
    made at least one of them. An evaluation whose policy is not trained yet waits for a later
    call."""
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


def _records(cell_list: list[Cell], out: Path, goals, tasks) -> list:
    """Each evaluation cell's EpisodeRecord; ValueError naming every missing or corrupt one."""
    records, problems = [], []
    for cell in cell_list:
        path = cell.path(out)
        try:
            data = json.loads(path.read_text())
            if data["tasks"] != tasks.tolist() or len(data["rows"]) != len(tasks):
                raise ValueError("not the configured tasks")
            records.append(evaluation.record_from_rows(data["rows"], goals, tasks))
        except FileNotFoundError:
            problems.append(f"{path} (missing)")
        except (ValueError, KeyError, TypeError) as error:
            problems.append(f"{path} (corrupt: {type(error).__name__} {error})")
    if problems:
        raise ValueError("cannot report; run the pipeline first: " + "; ".join(problems))
    return records


def _per_seed_table(rows: dict[str, tuple[list, np.ndarray]], seeds) -> str:
    names = ("SR", "NE", "OSR", "SPL")
    body = [
        [name, str(seed), *(f"{overall[m]:.2f}" for m in names)]
        for name, (records, seen) in rows.items()
        for seed, record in zip(seeds, records, strict=True)
        for overall in [metrics.summarize_groups(record, seen)["overall"]]
    ]
    return metrics.markdown_grid(["row", "seed", *(f"{m} (overall)" for m in names)], body)


def _bar_chart(results: dict, path: Path, title: str) -> None:
    from apex_jax.experiments.viz import plt

    names = list(results)
    mean, low, high = (np.array([results[n]["overall"]["SR"][i] for n in names]) for i in range(3))
    figure, ax = plt.subplots(figsize=(1.2 * len(names) + 2, 3.2))
    ax.bar(names, mean, yerr=[mean - low, high - mean], capsize=4, color="tab:blue")
    ax.set_ylabel("SR (%), overall")
    ax.set_title(title)
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


def report(
    out: Path, tables, seeds, config: PaperConfig = PaperConfig(), dataset_dir=DEFAULT_DATASET
) -> str:
    """report.md (and table-N.png) of the finished cells; returns the markdown. ValueError if
    any cell the tables need is missing or corrupt."""
    out = Path(out)
    split = load_dataset(dataset_dir).tasks("eval")
    tasks = np.arange(0, split.num_tasks, config.task_stride)
    goals, seen = np.asarray(split.goal), np.asarray(split.seen)[tasks]
    parts = []
    for table in tables:
        rows = {
            name: (_records(cell_list, out, goals, tasks), seen)
            for name, cell_list in table_cells(table, seeds, config).items()
        }
        results = {name: metrics.summarize_seeds(r, s) for name, (r, s) in rows.items()}
        title = {1: "Table 1: methods", 2: "Table 2: alpha"}[table]
        _bar_chart(results, out / f"table-{table}.png", title)
        parts += [
            f"## {title}\n",
            f"Seeds {', '.join(map(str, seeds))}; {len(tasks)} eval tasks ({int(seen.sum())} "
            "seen); mean [95 % bootstrap interval over seeds and tasks].\n",
            metrics.markdown_table(results),
            "\nPer seed:\n",
            _per_seed_table(rows, seeds),
            f"\n![{title}](table-{table}.png)\n",
        ]
    text = "\n".join(parts)
    (out / "report.md").write_text(text)
    return text


def _parser() -> argparse.ArgumentParser:
    parser = Parser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("step", choices=("run", "report"))
    parser.add_argument("--tables", type=int, nargs="+", default=list(TABLES), choices=TABLES)
    parser.add_argument("--seeds", type=positive_int("seeds", 0), nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", type=Path, default=Path("runs/paper"))
    parser.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    parser.add_argument("--max-minutes", type=float, default=None, help="stop after this")
    parser.add_argument(
        "--task-stride", type=positive_int("task-stride"), default=PaperConfig().task_stride
    )
    add_compile_cache_flag(parser)
    add_flags(parser, PAPER_TRAIN, TRAIN_FLAGS)
    return parser


def main(argv=None) -> None:
    parser = _parser()
    train_config, args = parse_flags(parser, PAPER_TRAIN, TRAIN_FLAGS, argv)
    if args.max_minutes is not None and not args.max_minutes >= 0:
        parser.error(f"argument --max-minutes: must be >= 0, got {args.max_minutes}")
    config = PaperConfig(train=train_config, task_stride=args.task_stride)
    if args.step == "run":
        use_compile_cache(args)
        done = run(args.out, args.tables, args.seeds, config, args.dataset, args.max_minutes)
        print(f"{len(done)} cells finished -> {args.out}")
        return
    try:
        print(report(args.out, args.tables, args.seeds, config, args.dataset))
    except ValueError as error:
        raise SystemExit(f"paper: error: {error}") from None


if __name__ == "__main__":
    main()
