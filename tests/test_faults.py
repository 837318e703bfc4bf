"""Faults and bad input through the whole pipeline (docs/reliability.md's table points here):
train.py killed with SIGKILL three times and resumed, a second train.py on the same --out, a
disk that fills during a checkpoint, corrupt files, a learner that diverges, eval.py killed
while writing its results, and the agent runtime against a loopback server that misbehaves.

Kills need processes: train.py and eval.py run as `main(argv)` in children forked from a
server process that has imported them once (multiprocessing's forkserver, preloaded), so a
child starts in the time its JAX programs take to trace, not the ten seconds of imports, and
loads their executables from the session's compilation cache, which the uninterrupted
in-process run of the same command line fills. Traps armed in a child (`_arm`) stop it inside
a checkpoint or results write, where the parent kills it.
"""

from __future__ import annotations

import errno
import http.server
import importlib
import io
import itertools
import json
import multiprocessing
import multiprocessing.forkserver
import os
import random
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apex_jax.agent.openai_perception import OpenAIConfig, OpenAIPerception
from apex_jax.agent.perception import Combined, Frame, Goal, PerceptionError
from apex_jax.agent.runtime import Runtime, RuntimeConfig
from apex_jax.agent.world import Outcome
from apex_jax.cli import eval as eval_cli
from apex_jax.cli import train as train_cli
from apex_jax.core import files
from apex_jax.core.geometry import Camera
from apex_jax.experiments import evaluation, training
from apex_jax.experiments.evaluation import EvalConfig
from apex_jax.ppo import checkpoint
from apex_jax.sim.env import EnvConfig

FORK = multiprocessing.get_context("forkserver")
FORK.set_forkserver_preload(["train", "eval"])  # a no-op once the server runs: then slower

UPDATES, EVERY = 8, 2
TRAIN = [
    *("--num-envs", "2", "--num-steps", "2", "--num-epochs", "1", "--num-minibatches", "2"),
    *("--total-steps", str(4 * UPDATES), "--stage1-steps", "8"),
    *("--checkpoint-every", str(EVERY), "--compare-episodes", "0", "--no-progress"),
    *("--backend", "jax"),
]
"""train.py's flags here: 8 updates of 4 env steps (two in stage 1), a checkpoint every 2. The
JAX kernels, not Warp's: a Warp call numbers itself in the program, so two processes that
traced other programs before compile the same run to different programs, and a forked run
would not find this process's compiled update in the cache."""

EVAL = [
    *("--methods", "random", "--seeds", "2", "--max-steps", "2", "--plots", "0"),
    *("--camera", "16", "--detector-camera", "0", "--backend", "jax", "--no-progress"),
]
"""eval.py's flags here: random actions, two seeds, on the tiny suite's two eval tasks."""

TIMING = ("wall_s", "sps", "latency_s")  # measured seconds: the only fields that may differ
WAIT_S = 300.0  # the longest a child may take to reach a point (a slow day of the CI machine)


# ------------------------------------------------------------------------------------------
# Forked CLI runs and the traps armed in them
# ------------------------------------------------------------------------------------------


def _cli_child(cli: str, argv: list[str], log: str, trap: dict | None) -> None:
    """A forked `train.py` or `eval.py` (`cli`) run of `argv`, its output appended to `log`,
    with `trap` armed (`_arm`)."""
    out = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    os.dup2(out, 1)
    os.dup2(out, 2)
    if trap is not None:
        _arm(trap)
    importlib.import_module(cli).main(argv)


def _arm(trap: dict) -> None:
    """Stop this process at a point, touching trap["marker"] first so the parent knows:
    "hold": before the run compiles (its directory checked, nothing of it written yet), until
    trap["go"] exists;
    "checkpoint": numpy.savez of the training checkpoint of update trap["update"] writes half
    its bytes, then waits (the background writer's thread; training goes on meanwhile);
    "results": json.dumps of eval.py's episode row of trap["seed"] and trap["task"] waits
    (the results files are then being written)."""
    marker = Path(trap["marker"])

    def wait(until: Callable[[], bool] = lambda: False) -> None:
        marker.touch()
        deadline = time.monotonic() + WAIT_S
        while not until() and time.monotonic() < deadline:
            time.sleep(0.01)

    if trap["kind"] == "hold":
        compile_stage = training.compile_stage

        def holding_compile(*args, **kwargs):
            wait(Path(trap["go"]).exists)
            return compile_stage(*args, **kwargs)

        training.compile_stage = holding_compile
    elif trap["kind"] == "checkpoint":
        savez = np.savez

        def halting_savez(handle, *args, **arrays):
            meta = json.loads(str(arrays["header"]))["meta"]
            if meta.get("stage") is None or meta.get("update") != trap["update"]:
                return savez(handle, *args, **arrays)
            whole = io.BytesIO()
            savez(whole, *args, **arrays)
            handle.write(whole.getvalue()[: len(whole.getvalue()) // 2])
            handle.flush()
            wait()

        np.savez = halting_savez
    else:
        dumps = json.dumps

        def halting_dumps(value, *args, **kwargs):
            if isinstance(value, dict) and "method" in value:
                if (value.get("seed"), value.get("task")) == (trap["seed"], trap["task"]):
                    wait()
            return dumps(value, *args, **kwargs)

        json.dumps = halting_dumps


class Children:
    """The forked runs of one test module, each killed at teardown if still alive."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.running: list[multiprocessing.process.BaseProcess] = []

    def start(self, cli: str, argv: list[str], name: str, trap: dict | None = None):
        """A forked `cli` run of `argv`, logging to folder/name.log."""
        process = FORK.Process(
            target=_cli_child, args=(cli, argv, str(self.log(name)), trap), name=name
        )
        process.log = self.log(name)  # for wait_until's message
        process.start()
        self.running.append(process)
        return process

    def log(self, name: str) -> Path:
        return self.folder / f"{name}.log"

    def kill_all(self) -> None:
        for process in self.running:
            if process.is_alive():
                process.kill()
            process.join()


def wait_until(condition: Callable[[], bool], process, what: str) -> None:
    """Poll `condition` (every 10 ms) until it holds; fail, quoting the end of the child's
    log, if `process` ends or WAIT_S pass first."""
    deadline = time.monotonic() + WAIT_S
    while not condition():
        if not process.is_alive() or time.monotonic() > deadline:
            tail = process.log.read_text()[-2000:]
            pytest.fail(f"{process.name} (exit {process.exitcode}): no {what}; its log:\n{tail}")
        time.sleep(0.01)


def kill(process) -> None:
    """SIGKILL `process` and reap it."""
    process.kill()
    process.join()
    assert process.exitcode == -signal.SIGKILL, (process.name, process.exitcode)


def rows(path: Path) -> list[dict]:
    """The JSONL rows of `path` without their TIMING fields."""
    lines = path.read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k not in TIMING} for line in lines]


def last_update(out: Path) -> int:
    """The update of the newest complete metrics row in a run directory (0: none yet)."""
    path = out / "metrics.jsonl"
    complete = path.read_text().split("\n")[:-1] if path.is_file() else []
    return json.loads(complete[-1])["update"] if complete else 0


def saved_update(out: Path) -> int:
    """The update checkpoint.npz holds (0: no checkpoint yet)."""
    path = out / "checkpoint.npz"
    return checkpoint.read_meta(path)["update"] if path.is_file() else 0


def assert_same_npz(path: Path, expected: Path) -> None:
    """Every array and the header of two checkpoint files are equal, bit for bit."""
    with np.load(path) as got, np.load(expected) as want:
        assert sorted(got.files) == sorted(want.files)
        header = json.loads(str(got["header"]))
        assert header == json.loads(str(want["header"]))
        for name in want.files:
            np.testing.assert_array_equal(got[name], want[name], err_msg=f"{path}: {name}")


def one_line_error(code: object, *parts: str) -> str:
    """The SystemExit code of a CLI that failed cleanly: one line (exit status 1) holding every
    one of `parts`."""
    assert isinstance(code, str) and "\n" not in code, code
    for part in parts:
        assert part in code, (part, code)
    return code


def snapshot(*folders: Path) -> dict[Path, bytes]:
    """Every file's bytes under `folders` (run lock files aside: a run rewrites its pid)."""
    return {
        path: path.read_bytes()
        for folder in folders
        for path in sorted(folder.rglob("*"))
        if path.is_file() and path.name != training.LOCK_FILE
    }


@pytest.fixture(scope="module")
def children(tmp_path_factory) -> Iterator[Children]:
    """The module's forked runs; the server they fork from starts now, importing train.py and
    eval.py while this process compiles the reference run."""
    multiprocessing.forkserver.ensure_running()
    forked = Children(tmp_path_factory.mktemp("children"))
    yield forked
    forked.kill_all()


# ------------------------------------------------------------------------------------------
# train.py: kills, a second run, a full disk, corrupt files, divergence
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def reference(trainable_dir, children, tmp_path_factory) -> Path:
    """The uninterrupted run of TRAIN, in this process (it fills the compilation cache that
    the forked runs load from, and later in-process runs reuse its compiled update)."""
    out = tmp_path_factory.mktemp("reference") / "run"
    train_cli.main([*TRAIN, "--dataset", str(trainable_dir), "--out", str(out)])
    return out


@pytest.fixture(scope="module")
def contested(reference, trainable_dir, children, tmp_path_factory) -> dict:
    """TRAIN on a fresh --out, held before it compiles (its directory checked, nothing of the
    run written), while a second train.py on the same --out runs; then released. Returns the
    first run's process and --out, and what the second did."""
    out = tmp_path_factory.mktemp("killed") / "run"
    argv = [*TRAIN, "--dataset", str(trainable_dir), "--out", str(out)]
    held, go = children.folder / "held", children.folder / "go"
    hold = {"kind": "hold", "marker": str(held), "go": str(go)}
    first = children.start("train", argv, "first", hold)
    wait_until(held.is_file, first, "its directory checked")
    written = sorted(path.name for path in out.iterdir())
    second = children.start("train", argv, "second")
    second.join(WAIT_S)
    seen = {"second": (second.exitcode, children.log("second").read_text(), first.is_alive())}
    go.touch()
    return {**seen, "before the second": written, "first": first, "out": out, "argv": argv}


@pytest.fixture(scope="module")
def killed_run(contested, children) -> dict:
    """The `contested` run, SIGKILLed three times at seeded random points and resumed:
    1. during an update after its first checkpoint; 2. during a background checkpoint write
    (half of it on disk); 3. during an update again; then resumed in this process to the end.
    Returns what each step saw."""
    rng = random.Random(32)
    first, out, argv = contested["first"], contested["out"], contested["argv"]
    seen: dict = {"out": out}
    after = rng.choice([EVERY + 2, EVERY + 3])  # then into the next update (or its checkpoint)
    wait_until(lambda: last_update(out) >= after, first, f"update {after}")
    time.sleep(rng.uniform(0.0, 0.05))
    seen["kill 1 after update"] = last_update(out)
    kill(first)

    resumed = saved_update(out)
    marker = children.folder / "trap"
    trap = {"kind": "checkpoint", "update": resumed + EVERY, "marker": str(marker)}
    halted = children.start("train", [*argv, "--resume"], "halted", trap)
    wait_until(marker.is_file, halted, f"checkpoint write of update {resumed + EVERY}")
    kill(halted)
    seen["kill 2"] = (resumed, saved_update(out), sorted(p.name for p in out.glob("*.tmp")))

    # The resumed run replaces metrics.jsonl (dropping the rows past its checkpoint) before its
    # first update: a new file holding a row past the checkpoint is its own progress.
    logged = (out / "metrics.jsonl").stat().st_ino
    third = children.start("train", [*argv, "--resume"], "third")

    def progressed() -> bool:
        path = out / "metrics.jsonl"
        return path.stat().st_ino != logged and last_update(out) > saved_update(out)

    wait_until(progressed, third, "an update")
    time.sleep(rng.uniform(0.0, 0.05))
    seen["kill 3 after update"] = last_update(out)
    kill(third)

    train_cli.main([*argv, "--resume"])
    return seen


def test_train_killed_three_times_resumes_to_the_uninterrupted_run(killed_run, reference):
    """SIGKILL at any point loses nothing: the resumed run's checkpoint, policy and metrics are
    the uninterrupted run's bit for bit (env states checkpointed, the default), with no
    temporary file left and no lock held."""
    out = killed_run["out"]
    resumed, kept, leftovers = killed_run["kill 2"]
    assert kept == resumed and leftovers, "the halted write left its half, not checkpoint.npz"
    assert_same_npz(out / "checkpoint.npz", reference / "checkpoint.npz")
    assert_same_npz(out / "policy.npz", reference / "policy.npz")
    assert rows(out / "metrics.jsonl") == rows(reference / "metrics.jsonl")
    assert len((out / "metrics.csv").read_text().splitlines()) == UPDATES + 1
    assert not list(out.glob("*.tmp"))
    with files.exclusive_lock(out / training.LOCK_FILE, "the run directory"):
        pass  # three kills, and nothing holds the directory


def test_a_second_run_on_the_same_out_is_refused(contested):
    """While a run prepares (nothing of it written yet, so no run to see in its directory),
    another train.py on its --out exits at once with one error line; the first goes on (and
    ends as the uninterrupted run: the test above)."""
    code, log, first_alive = contested["second"]
    assert code == 1 and first_alive, log[-2000:]
    assert contested["before the second"] == [training.LOCK_FILE]
    lines = log.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("train.py: error: run directory"), log
    assert "is in use by another process" in lines[0]


@pytest.mark.parametrize("failing", ["checkpoint", "policy"])
def test_a_full_disk_keeps_the_last_checkpoint_and_stops_in_one_line(
    reference, trainable_dir, tmp_path, monkeypatch, failing
):
    """The write of update 4's checkpoint.npz, or of its policy.npz, fails half-written with
    ENOSPC: train.py stops with one line naming the checkpoint kept, which is update 2's,
    whole: a resumed run loads it (and resumes bit-exactly: the kill test)."""
    out = tmp_path / "run"
    argv = [*TRAIN, "--dataset", str(trainable_dir), "--out", str(out)]
    savez = np.savez

    def full_disk(handle, *args, **arrays):
        meta = json.loads(str(arrays["header"]))["meta"]
        kind = "policy" if "policy" in meta else "checkpoint"
        if kind == failing and meta["update"] == 2 * EVERY:
            handle.write(b"\0" * 1000)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return savez(handle, *args, **arrays)

    monkeypatch.setattr(np, "savez", full_disk)
    with pytest.raises(SystemExit) as stopped:
        train_cli.main(argv)
    one_line_error(stopped.value.code, "No space left on device", f"update {EVERY}", "--resume")
    assert saved_update(out) == EVERY and not list(out.glob("*.tmp"))
    monkeypatch.setattr(np, "savez", savez)
    config = training.TrainConfig.from_json(json.loads((reference / "config.json").read_text()))
    quiet = {"progress": False, "log": lambda *_: None}
    state, _ = training.train(config, out, trainable_dir, resume=True, until_update=EVERY, **quiet)
    assert int(state.update) == EVERY


def test_a_metrics_line_a_kill_cut_short_is_dropped_on_resume(reference, trainable_dir, tmp_path):
    """An append cut short leaves half a row at the end of metrics.jsonl: --resume drops it
    and rewrites the file whole."""
    shutil.copytree(reference, tmp_path / "run")
    with (tmp_path / "run" / "metrics.jsonl").open("a") as log:
        log.write('{"update": 9, "stage": 2, "env_st')
    argv = [*TRAIN, "--dataset", str(trainable_dir), "--out", str(tmp_path / "run")]
    train_cli.main([*argv, "--resume"])
    assert rows(tmp_path / "run" / "metrics.jsonl") == rows(reference / "metrics.jsonl")


def poison_parameters(state, metrics):
    """Every parameter inf (host arrays: no new compile)."""
    params = jax.tree.map(lambda x: np.full(x.shape, np.inf, x.dtype), state.params)
    return state._replace(params=params), metrics


def poison_loss(state, metrics):
    """The value loss NaN."""
    return state, {**metrics, "value_loss": np.full_like(metrics["value_loss"], np.nan)}


@pytest.mark.parametrize(
    ("poison", "named"), [(poison_parameters, "parameters"), (poison_loss, "value_loss")]
)
def test_a_diverging_learner_stops_and_keeps_the_last_finite_checkpoint(
    trainable_dir, tmp_path, monkeypatch, poison, named
):
    """Update 3 turns the parameters to inf, or the value loss to NaN (what a far too large
    learning rate does; the largest train.py takes, --lr 1, only collapses this tiny run's
    policy): the run stops with one line at that update, before it is logged or
    checkpointed, and checkpoint.npz keeps update 2, all finite."""
    out = tmp_path / "run"
    compiled = training.compile_stage

    def diverging(ppo, policy, mesh=None):
        update, init = compiled(ppo, policy, mesh)  # the reference run's compiled update

        def blown_up(env, state):
            state, metrics = update(env, state)
            return poison(state, metrics) if int(state.update) == EVERY + 1 else (state, metrics)

        return blown_up, init

    monkeypatch.setattr(training, "compile_stage", diverging)
    with pytest.raises(SystemExit) as stopped:
        train_cli.main([*TRAIN, "--dataset", str(trainable_dir), "--out", str(out)])
    one_line_error(
        stopped.value.code, f"diverged at update {EVERY + 1}: {named}", f"update {EVERY}"
    )
    assert saved_update(out) == EVERY and last_update(out) == EVERY
    assert checkpoint.read_meta(out / "policy.npz")["update"] == EVERY
    with np.load(out / "policy.npz") as saved:  # the parameters and observation statistics
        assert all(np.isfinite(saved[name]).all() for name in saved.files if name != "header")


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def scramble(path: Path) -> None:
    """Flip 64 bytes two thirds into the file (inside a checkpoint: an array's data)."""
    data = bytearray(path.read_bytes())
    start = 2 * len(data) // 3
    data[start : start + 64] = bytes(b ^ 0xFF for b in data[start : start + 64])
    path.write_bytes(bytes(data))


def nest(path: Path) -> None:
    path.write_text("[" * 100_000)


def overflow(path: Path) -> None:
    """The first yaw a number of 400 digits (beyond float range)."""
    text = path.read_text()
    start = text.index('"yaw": ') + len('"yaw": ')
    end = min(text.index(",", start), text.index("\n", start))
    path.write_text(text[:start] + "9" * 400 + text[end:])


def unknown_compression(path: Path) -> None:
    """The first zip directory entry's compression method a number no reader knows."""
    data = bytearray(path.read_bytes())
    entry = data.index(b"PK\x01\x02")
    data[entry + 10 : entry + 12] = (99).to_bytes(2, "little")
    path.write_bytes(bytes(data))


CORRUPT = [
    ("run", "checkpoint.npz", truncate),
    ("run", "checkpoint.npz", scramble),
    ("run", "config.json", truncate),
    ("run", "policy.npz", truncate),
    ("data", "meta.json", truncate),
    ("data", "tasks.json", nest),
    ("data", "tasks.json", overflow),
    ("data", "scenes.npz", scramble),
    ("data", "scenes.npz", unknown_compression),
    ("data", "offline_train.npz", truncate),
    ("eval", "episodes.jsonl", truncate),
]


@pytest.mark.parametrize(
    ("where", "name", "damage"), CORRUPT, ids=[f"{n}-{d.__name__}" for _, n, d in CORRUPT]
)
def test_a_corrupt_file_is_one_line_naming_it_and_nothing_is_written(
    reference, trainable_dir, tmp_path, where, name, damage
):
    """train.py --resume (eval.py for a policy or an evaluation to resume) on a damaged file:
    exit status 1 with one line naming the file, and every file of the run, the dataset and
    the evaluation as it was."""
    run, data, evaluated = tmp_path / "run", tmp_path / "data", tmp_path / "eval"
    shutil.copytree(reference, run)
    shutil.copytree(trainable_dir, data)
    evaluated.mkdir()
    row = {"method": "random", "seed": 0, "task": 0, "success": False}
    (evaluated / "episodes.jsonl").write_text(f"{json.dumps(row)}\n" * 3)
    damage({"run": run, "data": data, "eval": evaluated}[where] / name)
    before = snapshot(run, data, evaluated)
    evaluate = [*EVAL, "--dataset", str(data), "--out", str(evaluated)]
    with pytest.raises(SystemExit) as stopped:
        if name == "policy.npz":
            apex = ["--methods", "apex", "--checkpoint", str(run), "--out", str(tmp_path / "apex")]
            eval_cli.main([*evaluate, *apex])
        elif where == "eval":
            eval_cli.main([*evaluate, "--resume"])
        else:
            train_cli.main([*TRAIN, "--dataset", str(data), "--out", str(run), "--resume"])
    one_line_error(stopped.value.code, name)
    assert snapshot(run, data, evaluated) == before


# ------------------------------------------------------------------------------------------
# eval.py killed while it writes a method's results
# ------------------------------------------------------------------------------------------


def test_eval_killed_mid_method_resumes_to_the_same_episodes(tiny_dir, children, tmp_path):
    """Killed while writing the results of the method's second seed: the first seed's rows
    are on disk whole (nothing lost), and --resume flies the second seed alone and ends with
    the uninterrupted run's episodes."""
    argv = [*EVAL, "--dataset", str(tiny_dir)]
    out, marker = tmp_path / "killed", tmp_path / "trap"
    trap = {"kind": "results", "seed": 1, "task": 1, "marker": str(marker)}
    halted = children.start("eval", [*argv, "--out", str(out)], "eval", trap)
    wait_until(marker.is_file, halted, "the write of seed 1's episodes")
    kill(halted)
    eval_cli.main([*argv, "--out", str(tmp_path / "straight")])  # loads what the child compiled
    want = rows(tmp_path / "straight" / "episodes.jsonl")
    assert rows(out / "episodes.jsonl") == [row for row in want if row["seed"] == 0]
    eval_cli.main([*argv, "--out", str(out), "--resume"])
    assert rows(out / "episodes.jsonl") == want


# ------------------------------------------------------------------------------------------
# The agent runtime against a loopback server that misbehaves
# ------------------------------------------------------------------------------------------

CAMERA = Camera(width=16, height=16, fov_deg=90.0, max_depth=100.0)
OBJECTS = '{"objects": [{"name": "tent", "score": 0.8}]}'
MALFORMED = [
    "[" * 100_000,  # nested past the JSON parser
    '{"objects": [{"name": "tent", "score": ' + "9" * 400 + "}]}",  # beyond float range
    '{"objects": [{"name": "tent", "score": NaN}]}',
    '{"objects": [{"name": "tent", "score": -Infinity}]}',
    '{"objects": [{"name": ["tent"], "score": 0.5}]}',  # a wrong type
    '{"objects": {"name": "tent"}}',
    '{"boxes": [{"bbox_2d": [1e400, 0, 3, 4]}]}',
    '{"boxes": [{"bbox_2d": [0, 0, 3, ' + "7" * 400 + "]}]}",
    '{"boxes": [{"bbox_2d": "0 0 3 4"}]}',
    "x" * 100_000,
]
ENVELOPES = [
    '{"choices": []}',
    '{"choices": [{"message": {"content": ' + "[" * 5000 + "]" * 5000 + "}}]}",
    '{"choices": [{"message": {"content": null}}]}',
    "[" * 100_000,
    "\udcff not text",
]


class Server(http.server.HTTPServer):
    """A one-thread chat-completions server whose `script(handler, body)` answers each
    request; `release` ends any handler waiting on it (at teardown)."""

    script: Callable
    release: threading.Event


class Handler(http.server.BaseHTTPRequestHandler):
    server: Server

    def do_POST(self) -> None:
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        self.server.script(self, body)

    def answer(self, status: int, text: str, wrap: bool = True) -> None:
        """`text` as the reply's message content (wrap) or as the whole body."""
        content = json.dumps({"choices": [{"message": {"content": text}}]}) if wrap else text
        data = content.encode("utf-8", "surrogateescape")
        try:
            self.send_response(status)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)
        except OSError:  # the client gave up first
            pass

    def log_message(self, format: str, *args: object) -> None:
        pass


@pytest.fixture
def server(monkeypatch) -> Iterator[Server]:
    """A running `Server` (its thread starts before any test counts threads)."""
    monkeypatch.setenv("no_proxy", "*")  # an environment proxy would route 127.0.0.1 away
    served = Server(("127.0.0.1", 0), Handler)
    served.release = threading.Event()
    thread = threading.Thread(target=served.serve_forever, args=(0.02,), daemon=True)
    thread.start()
    yield served
    served.release.set()
    served.shutdown()
    served.server_close()
    thread.join(timeout=5)


def url(server: Server) -> str:
    return f"http://127.0.0.1:{server.server_address[1]}/v1"


def frame(index: int = 0) -> Frame:
    rgb = np.zeros((CAMERA.height, CAMERA.width, 3), np.uint8)
    depth = np.full((CAMERA.height, CAMERA.width), 30.0, np.float32)
    return Frame(rgb, depth, np.zeros(3, np.float32), 0.0, CAMERA, index)


@pytest.mark.parametrize("reply", MALFORMED, ids=range(len(MALFORMED)))
def test_a_malformed_reply_is_a_perception_error_quoting_a_bounded_excerpt(server, reply):
    server.script = cycling([(200, reply)])
    adapter = OpenAIPerception(OpenAIConfig(base_url=url(server), timeout_s=5.0))
    role = "detect" if "boxes" in reply else "describe"
    with pytest.raises(PerceptionError) as caught:
        getattr(adapter, role)(frame(), Goal("tent"))
    message = str(caught.value)
    assert len(message) < 600 and repr(reply[:20])[1:-1] in message, message[:300]


def test_boxes_out_of_the_frame_are_dropped_or_clipped(server):
    """Boxes that parse are kept inside the frame: one wholly outside (however far) is
    dropped, one across its edge clipped to it; nothing raises but `PerceptionError`."""
    far = [1e300, -1e300, 2e300, 4e300]
    server.script = cycling(
        [(200, json.dumps({"boxes": [{"bbox_2d": far}, {"bbox_2d": [-50, 10, 8, 1e9]}]}))]
    )
    adapter = OpenAIPerception(OpenAIConfig(base_url=url(server), timeout_s=5.0))
    [box] = adapter.detect(frame(), Goal("tent"))
    assert box.bounds == (10, 0, CAMERA.height - 1, 8)


@pytest.mark.parametrize("body", ENVELOPES, ids=range(len(ENVELOPES)))
def test_a_reply_that_is_no_chat_completion_is_a_perception_error(server, body):
    server.script = cycling([(200, body)], wrap=False)
    adapter = OpenAIPerception(OpenAIConfig(base_url=url(server), timeout_s=5.0))
    with pytest.raises(PerceptionError, match="describe") as caught:
        adapter.describe(frame(), Goal("tent"))
    assert len(str(caught.value)) < 600


def hang(handler: Handler, body: dict) -> None:
    """A server script: answer nothing until teardown."""
    handler.server.release.wait()


def cycling(replies: list[tuple[int, str]], wrap: bool = True) -> Callable:
    """A server script answering (status, text) `replies` in turn, round and round; the text
    of a 200 is the message content when `wrap`, else (and for errors) the whole body."""
    turn = itertools.cycle(replies)

    def script(handler: Handler, body: dict) -> None:
        status, text = next(turn)
        handler.answer(status, text, wrap=wrap and status == 200)

    return script


def slowly(handler: Handler, body: dict) -> None:
    """A server script: a valid reply to each role, a tenth of a second late."""
    time.sleep(0.1)
    describe = "Locate" not in body["messages"][0]["content"][1]["text"]
    handler.answer(200, OBJECTS if describe else '{"boxes": []}')


def test_close_ends_a_backoff_sleep_and_a_hanging_call(server):
    """close() from another thread ends a call within moments, whether it sleeps between
    attempts (a 60 s backoff after a 500) or waits on a server that never answers (the
    defaults: 3 attempts of 30 s); the closed adapter refuses calls until prepare."""
    for script, config in (
        (cycling([(500, "busy")]), OpenAIConfig(base_url=url(server), backoff_s=60.0)),
        (hang, OpenAIConfig(base_url=url(server))),
    ):
        server.script = script
        adapter = OpenAIPerception(config)
        closer = threading.Timer(0.3, adapter.close)
        closer.start()
        started = time.perf_counter()
        with pytest.raises(PerceptionError, match=r"cut short by close\(\)"):
            adapter.describe(frame(), Goal("tent"))
        assert time.perf_counter() - started < 2.0
        closer.join()
        with pytest.raises(PerceptionError, match="cut short"):  # closed until prepare
            adapter.detect(frame(), Goal("tent"))


class StillWorld:
    """A `World` that hovers: the same frames under new indices, moves of `flight_s` seconds."""

    def __init__(self, flight_s: float) -> None:
        self.flight_s, self.index = flight_s, 0

    def observe(self) -> tuple[Frame, Frame]:
        return frame(self.index), frame(self.index)

    def act(self, action: int) -> Outcome:
        time.sleep(self.flight_s)
        self.index += 1
        return Outcome(np.zeros(3, np.float32), 0.0, False, False, 0.0, self.flight_s)

    def fly_to(self, point: np.ndarray) -> Outcome:
        return Outcome(np.asarray(point, np.float32), 0.0, False, False, 0.0, 0.0)


class NoMasks:
    """SEG without a model: one empty mask per caption."""

    def segment(self, frame: Frame, captions) -> np.ndarray:
        return np.zeros((len(captions), *frame.depth.shape), bool)


def hover(obs: dict) -> tuple[jax.Array, jax.Array]:
    """A policy that always takes action 0."""
    batch = obs["state"].shape[0]
    return jnp.zeros((batch, 6)), jnp.zeros(batch)


class Stuck:
    """A backend without close(): describe blocks until `release` is set."""

    def __init__(self) -> None:
        self.release = threading.Event()

    def describe(self, frame: Frame, goal: Goal) -> list:
        self.release.wait()
        return []

    def segment(self, frame: Frame, captions) -> np.ndarray:
        return np.zeros((len(captions), *frame.depth.shape), bool)

    def detect(self, frame: Frame, goal: Goal) -> list:
        return []


def runtime_of(perception, config: RuntimeConfig = RuntimeConfig(max_steps=6, retry_s=0.05)):
    """An async runtime of 6 moves of a tenth of a second over `StillWorld`."""
    return Runtime(
        StillWorld(flight_s=0.1),
        perception,
        jax.tree_util.Partial(hover),
        Goal("tent"),
        # the JAX map kernels: Warp's CPU launches keep a thread pool for the process
        evaluation.eval_env_config(
            EvalConfig(camera=CAMERA, detector_camera=None), EnvConfig(backend="jax")
        ),
        config,
    )


def test_a_call_still_running_after_the_stop_wait_is_an_error():
    """A backend that close() cannot reach: stop gives up after its wait and counts the call
    in flight as an error of the episode (its worker ends when the call does)."""
    stuck = Stuck()
    runtime = runtime_of(stuck, RuntimeConfig(max_steps=3, retry_s=0.05, stop_timeout_s=0.2))
    try:
        episode = runtime.run()
    finally:
        stuck.release.set()
    assert [(worker, message.split(" after ")[0]) for worker, _, message in episode.errors] == [
        ("mapping", "TimeoutError: describe still running")
    ]
    for thread in threading.enumerate():
        if thread.name.startswith("apex-"):
            thread.join(5.0)
    assert not [thread for thread in threading.enumerate() if thread.name.startswith("apex-")]


@pytest.mark.parametrize(
    ("script", "fails", "answers"),
    [
        (lambda: slowly, False, True),
        (lambda: cycling([(200, reply) for reply in MALFORMED]), True, False),
        (lambda: cycling([(500, "internal error"), (429, "slow down")]), True, False),
        (lambda: hang, False, False),
    ],
    ids=["slow", "malformed", "500-429", "hanging"],
)
def test_the_runtime_against_a_misbehaving_server_leaves_no_thread(server, script, fails, answers):
    """Runtime.run() (async, the default stop wait) with describe and detect served by the
    adapter at its default timeout and retries (a short backoff, so that failing calls end
    within the episode): it flies its budget, returns within a second of its last move and
    leaves the threads as it found them. Every call that failed is an error of the episode,
    and so is each call the end cut short (at most one per worker): a server that hangs all
    episode long shows as one error per worker."""
    server.script = script()
    adapter = OpenAIPerception(OpenAIConfig(base_url=url(server), backoff_s=0.05))
    runtime = runtime_of(Combined(describe=adapter, segment=NoMasks(), detect=adapter))
    before = sorted(thread.name for thread in threading.enumerate())
    episode = runtime.run()
    assert episode.steps == 6 and not episode.detected
    assert sorted(thread.name for thread in threading.enumerate()) == before
    assert threading.active_count() == len(before)
    assert episode.wall_s - episode.action_times[-1] < 1.0
    assert all(message.startswith("PerceptionError: ") for _, _, message in episode.errors)
    cut = [worker for worker, _, message in episode.errors if "cut short by close()" in message]
    assert len(set(cut)) == len(cut), episode.errors
    assert (len(episode.errors) > len(cut)) == fails, episode.errors
    assert bool(episode.timings["mapping"]) == answers
    if script() is hang:
        assert sorted(cut) == ["grounding", "mapping"]
