"""The training log: metrics rows in JSONL, CSV and TensorBoard event files."""

from __future__ import annotations

import csv
import json
import struct

import pytest

from apex_jax.experiments.logs import MetricsLog

event_pb2 = pytest.importorskip("tensorboardX.proto.event_pb2")

ROWS = [
    {"update": 1, "stage": 1, "env_steps": 64, "episode_return": -3.5, "env/path_length": 12.0},
    {"update": 2, "stage": 2, "env_steps": 128, "episode_return": 1.25, "env/path_length": 20.5},
]


def read_records(path) -> list[bytes]:
    """The records of a TFRecord file: each is a little-endian uint64 length, a 4-byte CRC of
    it, the data and a 4-byte CRC of the data; the file holds nothing else."""
    data, records, at = path.read_bytes(), [], 0
    while at < len(data):
        (length,) = struct.unpack_from("<Q", data, at)
        records.append(data[at + 12 : at + 12 + length])
        at += 12 + length + 4
    assert at == len(data)
    return records


def scalars(directory) -> list[tuple[int, str, float]]:
    """(step, tag, value) of every scalar in the event files of `directory`, in file order."""
    out = []
    for path in sorted(directory.glob("events.out.tfevents.*")):
        records = read_records(path)
        assert event_pb2.Event.FromString(records[0]).file_version == "brain.Event:2"
        for record in records[1:]:
            event = event_pb2.Event.FromString(record)
            out += [(event.step, value.tag, value.simple_value) for value in event.summary.value]
    return out


def expected(rows) -> list[tuple[int, str, float]]:
    return [(row["env_steps"], name, value) for row in rows for name, value in row.items()]


def test_each_row_is_in_every_file(tmp_path):
    log = MetricsLog(tmp_path, resume=False)
    for row in ROWS:
        log.write(row)
    assert scalars(tmp_path / "tb") == expected(ROWS)  # flushed with each row, before close
    log.close()
    assert [json.loads(line) for line in (tmp_path / "metrics.jsonl").open()] == ROWS
    with (tmp_path / "metrics.csv").open() as handle:
        assert [{k: float(v) for k, v in row.items()} for row in csv.DictReader(handle)] == ROWS
    assert log.rows == ROWS


def test_a_resumed_log_adds_an_event_file_and_keeps_the_rows(tmp_path):
    first = MetricsLog(tmp_path, resume=False)
    first.write(ROWS[0])
    first.close()
    resumed = MetricsLog(tmp_path, resume=True, upto=1)
    assert resumed.rows == ROWS[:1]
    resumed.write(ROWS[1])
    resumed.close()
    assert scalars(tmp_path / "tb") == expected(ROWS)


def test_a_process_without_files_writes_nothing(tmp_path):
    log = MetricsLog(tmp_path, resume=False, files=False)
    log.write(ROWS[0])
    log.close()
    assert log.rows == ROWS[:1]
    assert list(tmp_path.iterdir()) == []
