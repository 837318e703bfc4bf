"""What a training run writes while it runs: per-update rows (JSONL, CSV, TensorBoard) and a
progress line."""

from __future__ import annotations

import csv
import json
import sys
import time
from pathlib import Path

from apex_jax.core.files import write_atomic

__all__ = ["MetricsLog", "ProgressBar"]


class MetricsLog:
    """Append-only per-update rows to metrics.jsonl, metrics.csv and TensorBoard (if tensorboardX
    is installed: one scalar per column at step env_steps, in tb/). The TensorBoard events are
    written and flushed in the calling thread, one record each: tensorboardX's SummaryWriter
    hands them to a writer thread through a bounded multiprocessing queue, and on the GPU
    machine its close took 19 s of a 54 s training process (`schedule_bench --profile`).
    With files=False (the processes of a multi-process run other than the first) the rows are
    kept in memory only: the resumed run's rows are read, nothing is written. A resumed run
    keeps the rows up to its checkpoint's update (`upto`): the rows of updates after the last
    checkpoint (a run killed between two) are dropped, since the resumed run redoes them, as is
    a last line that a kill cut short; both files are then replaced whole (a kill meanwhile
    leaves the old ones)."""

    def __init__(self, out_dir: Path, resume: bool, files: bool = True, upto: int | None = None):
        self.jsonl = out_dir / "metrics.jsonl"
        self.csv = out_dir / "metrics.csv"
        self.files = files
        self.tb = None
        if files and not resume:
            self.jsonl.unlink(missing_ok=True)
            self.csv.unlink(missing_ok=True)
        rows, torn = _read_rows(self.jsonl) if self.jsonl.is_file() else ([], False)
        self.rows = [row for row in rows if upto is None or row["update"] <= upto]
        if not files:
            return
        if torn or len(self.rows) < len(rows):
            self._rewrite()
        try:
            self.tb = _EventFile(out_dir / "tb")
        except ImportError:
            pass

    def write(self, row: dict) -> None:
        self.rows.append(row)
        if not self.files:
            return
        with self.jsonl.open("a") as handle:
            handle.write(json.dumps(row) + "\n")
        new = not self.csv.is_file()
        with self.csv.open("a", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(row), extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow(row)
        if self.tb is not None:
            self.tb.write(row)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()

    def _rewrite(self) -> None:
        """metrics.jsonl and metrics.csv holding `self.rows` alone, each replaced whole."""
        rows = self.rows
        if not rows:
            self.jsonl.unlink(missing_ok=True)
            self.csv.unlink(missing_ok=True)
            return

        def table(handle) -> None:
            writer = csv.DictWriter(handle, fieldnames=list(rows[0]), extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)

        write_atomic(self.jsonl, lambda handle: handle.writelines(_lines(rows)), "w")
        write_atomic(self.csv, table, "w")


def _lines(rows: list[dict]):
    """The JSONL lines of `rows`."""
    return (json.dumps(row) + "\n" for row in rows)


def _read_rows(path: Path) -> tuple[list[dict], bool]:
    """(rows, torn) of a metrics.jsonl: torn when its last line has no newline, the mark of an
    append a kill cut short (that line is left out). Another line that is not JSON is a
    ValueError naming the file and line."""
    text = path.read_text()
    lines = text.split("\n")
    torn = lines[-1] != ""  # a whole file ends with a newline: the last piece is empty
    rows = []
    for number, line in enumerate(lines[:-1], 1):
        try:
            rows.append(json.loads(line))
        except ValueError as error:
            raise ValueError(f"{path}: line {number} is not a metrics row ({error})") from error
    return rows, torn


class _EventFile:
    """A new TensorBoard event file in `directory` (tensorboardX's record format; numbered after
    the files there, which a resumed run keeps), written and flushed in the calling thread;
    raises ImportError without tensorboardX."""

    def __init__(self, directory: Path):
        from tensorboardX.event_file_writer import EventsWriter
        from tensorboardX.proto.event_pb2 import Event  # pyright: ignore[reportAttributeAccessIssue]
        from tensorboardX.summary import scalar

        directory.mkdir(exist_ok=True)
        number = len(list(directory.glob("events.out.tfevents.*")))
        self.file = EventsWriter(str(directory / "events"), filename_suffix=f".{number}")
        self.event, self.scalar = Event, scalar

    def write(self, row: dict) -> None:
        """One scalar per column of `row`, at step row["env_steps"]."""
        step, wall_time = row["env_steps"], time.time()
        for name, value in row.items():
            summary = self.scalar(name, value)
            self.file.write_event(self.event(wall_time=wall_time, step=step, summary=summary))
        self.file.flush()

    def close(self) -> None:
        self.file.close()


class ProgressBar:
    """One self-overwriting line on stderr: steps, SPS, return, success, stage."""

    def __init__(self, total: int, enabled: bool = True, width: int = 24):
        self.total, self.enabled, self.width = total, enabled, width

    def show(self, steps: int, row: dict) -> None:
        if not self.enabled:
            return
        done = min(steps / self.total, 1.0)
        bar = "#" * round(done * self.width)
        sys.stderr.write(
            f"\r[{bar:<{self.width}}] {done:4.0%} {steps}/{self.total} steps | "
            f"{row['sps']:8.0f} SPS | return {row['episode_return']:8.2f} | "
            f"success {row['success_rate']:.2f} | stage {row['stage']}"
        )
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
