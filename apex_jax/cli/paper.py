"""`python -m apex_jax.cli.paper run | report ...`: the paper's experiments as resumable cells
and their report (`experiments.paper`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from apex_jax.core.config import Parser, add_flags, doc_summary, parse_flags
from apex_jax.experiments import paper
from apex_jax.experiments.flags import add_compile_cache_flag, positive_int, use_compile_cache
from apex_jax.experiments.paper import (
    PAPER_FLAGS,
    PAPER_TRAIN,
    TABLES,
    PaperConfig,
    report,
    run,
)
from apex_jax.experiments.training import DEFAULT_DATASET

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    parser = Parser(description=doc_summary(paper.__doc__))
    parser.add_argument("step", choices=("run", "report"))
    parser.add_argument("--tables", type=int, nargs="+", default=list(TABLES), choices=TABLES)
    parser.add_argument("--seeds", type=positive_int("seeds", 0), nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", type=Path, default=Path("runs/paper"))
    parser.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    parser.add_argument("--max-minutes", type=float, default=None, help="stop after this")
    parser.add_argument(
        "--task-stride", type=positive_int("task-stride"), default=PaperConfig().task_stride
    )
    parser.add_argument(
        "--budgets",
        type=positive_int("budgets"),
        nargs="+",
        default=list(PaperConfig().budgets),
        help="the budget curve's training env steps (table 5)",
    )
    parser.add_argument(
        "--report", default="report.md", help="report: the markdown file written under --out"
    )
    add_compile_cache_flag(parser)
    add_flags(parser, PAPER_TRAIN, PAPER_FLAGS)
    return parser


def main(argv=None) -> None:
    parser = _parser()
    train_config, args = parse_flags(parser, PAPER_TRAIN, PAPER_FLAGS, argv)
    if args.max_minutes is not None and not args.max_minutes >= 0:
        parser.error(f"argument --max-minutes: must be >= 0, got {args.max_minutes}")
    if not args.report or Path(args.report).name != args.report:
        parser.error(f"argument --report: a file name under --out, got {args.report!r}")
    config = PaperConfig(
        train=train_config, task_stride=args.task_stride, budgets=tuple(args.budgets)
    )
    if args.step == "run":
        use_compile_cache(args)
        done = run(args.out, args.tables, args.seeds, config, args.dataset, args.max_minutes)
        print(f"{len(done)} cells finished -> {args.out}")
        return
    try:
        print(report(args.out, args.tables, args.seeds, config, args.dataset, args.report))
    except ValueError as error:
        raise SystemExit(f"paper: error: {error}") from None


if __name__ == "__main__":
    main()
