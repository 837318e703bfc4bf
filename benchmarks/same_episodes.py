"""Whether two evaluations flew the same episodes: eval.py's episodes.jsonl files compared row
for row, every field but the wall-clock latency. The behaviour check of a refactor: fly a
committed evaluation again with its command (its summary.json holds it) and compare.

    python -m benchmarks.same_episodes benchmarks/results/suite-v2b-cpu/apex-episodes.jsonl \
        runs/reflown/episodes.jsonl

Prints the rows that differ (method, seed, task and the fields that changed) and a count; exits
with 1 when any row differs or a row is missing from one of the files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from apex_jax.core.config import doc_summary
from apex_jax.experiments.evaluation import read_episode_rows

IGNORED = ("latency_s",)
"""Fields that measure the machine, not the flight."""


def read_rows(path: Path) -> dict[tuple, dict]:
    """{(method, seed, task): row without `IGNORED`} of an episodes.jsonl file
    (`evaluation.read_episode_rows`); a repeated key is a ValueError."""
    rows = {}
    for number, row in enumerate(read_episode_rows(path), 1):
        key = (row["method"], row["seed"], row["task"])
        if key in rows:
            raise ValueError(f"{path}:{number}: a second row for method, seed, task {key}")
        rows[key] = {name: value for name, value in row.items() if name not in IGNORED}
    return rows


def differences(first: dict[tuple, dict], second: dict[tuple, dict]) -> dict[tuple, list[str]]:
    """{(method, seed, task): names of the fields that differ} over the keys of either file;
    a key only one file has lists "missing"."""
    out = {}
    for key in sorted(set(first) | set(second)):
        if key not in first or key not in second:
            out[key] = ["missing"]
        elif first[key] != second[key]:
            names = set(first[key]) | set(second[key])
            out[key] = sorted(n for n in names if first[key].get(n) != second[key].get(n))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("first", type=Path, help="an episodes.jsonl")
    parser.add_argument("second", type=Path, help="another episodes.jsonl")
    args = parser.parse_args(argv)
    try:
        first, second = read_rows(args.first), read_rows(args.second)
    except (OSError, ValueError) as error:  # a missing or damaged file: one line
        parser.error(str(error))
    changed = differences(first, second)
    for (method, seed, task), names in changed.items():
        print(f"{method} seed {seed} task {task}: {', '.join(names)}")
    total = len(set(first) | set(second))
    print(f"{total - len(changed)} of {total} rows equal (all fields but {', '.join(IGNORED)})")
    return 1 if changed else 0


if __name__ == "__main__":
    sys.exit(main())
