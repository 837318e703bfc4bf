"""`core.files` on its own: `write_atomic`'s whole-or-nothing writes, the temporaries it names
and `remove_stale_temporaries` deletes, and `exclusive_lock` against a second holder in this
process and in another one (`test_faults.py` drives them through train.py and eval.py)."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from apex_jax.core import files
from apex_jax.core.files import InUseError, exclusive_lock, remove_stale_temporaries, write_atomic

ROOT = Path(__file__).resolve().parents[1]


def temporaries(folder: Path) -> list[str]:
    """The names of the *.tmp files in `folder`."""
    return sorted(path.name for path in folder.glob("*.tmp"))


def child(code: str) -> subprocess.Popen:
    """A Python process running `code` after `from apex_jax.core import files` (no JAX), its
    stdin and stdout piped."""
    return subprocess.Popen(
        [sys.executable, "-c", f"import sys\nfrom apex_jax.core import files\n{code}"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


# ------------------------------------------------------------------------------------------
# write_atomic
# ------------------------------------------------------------------------------------------


def test_write_atomic_writes_text_and_binary_and_creates_the_folder(tmp_path):
    """Text ("w") and binary ("wb", the default) writes replace the file whole, in a folder
    made for them, return the path and leave no temporary."""
    path = tmp_path / "a" / "b" / "out.json"
    assert write_atomic(path, lambda handle: handle.write("first\n"), "w") == path
    assert path.read_text() == "first\n"
    data = bytes(range(256)) * 3  # not UTF-8: only a binary handle takes it
    assert write_atomic(path, lambda handle: handle.write(data)) == path
    assert path.read_bytes() == data
    write_atomic(str(path), lambda handle: handle.write("é\n"), "w")  # a str path too
    assert path.read_text() == "é\n"
    assert [p.name for p in path.parent.iterdir()] == ["out.json"]  # no temporary left


def test_write_atomic_writes_beside_the_target_under_the_stale_name(tmp_path):
    """The writer gets a fresh file in the target's folder named <target name>...tmp (what
    `remove_stale_temporaries` looks for) while the target still holds the old bytes."""
    path = tmp_path / "checkpoint.npz"
    path.write_bytes(b"old")
    seen = {}

    def write(handle):
        handle.write(b"new")
        handle.flush()
        [name] = seen["temporaries"] = temporaries(tmp_path)
        seen["same file"] = os.fstat(handle.fileno()).st_ino == (tmp_path / name).stat().st_ino
        seen["target"] = path.read_bytes()

    write_atomic(path, write)
    [name] = seen["temporaries"]
    assert seen["same file"] and seen["target"] == b"old"
    assert name.startswith("checkpoint.npz") and name.endswith(".tmp")
    assert name != "checkpoint.npz.tmp"  # a random middle part: writers do not collide
    assert path.read_bytes() == b"new" and temporaries(tmp_path) == []


def _raise():
    raise KeyboardInterrupt


@pytest.mark.parametrize(
    ("mode", "fail", "error"),
    [
        ("wb", lambda handle: (handle.write(b"half"), 1 / 0), ZeroDivisionError),
        ("w", lambda handle: (handle.write("half"), handle.flush(), _raise()), KeyboardInterrupt),
        ("wb", lambda handle: handle.write("text into a binary file"), TypeError),
        ("w", lambda handle: handle.write(b"bytes into a text file"), TypeError),
    ],
    ids=["error", "keyboard-interrupt", "text-to-wb", "bytes-to-w"],
)
def test_a_failing_writer_leaves_the_old_file_and_no_temporary(tmp_path, mode, fail, error):
    """A writer that raises (any exception, KeyboardInterrupt too, or the wrong type for the
    mode) leaves the old file's bytes, or no file where there was none, and no temporary;
    the error reaches the caller unchanged."""
    path = tmp_path / "summary.json"
    with pytest.raises(error):
        write_atomic(path, fail, mode)
    assert list(tmp_path.iterdir()) == []
    path.write_bytes(b'{"old": 1}\n')
    with pytest.raises(error):
        write_atomic(path, fail, mode)
    assert path.read_bytes() == b'{"old": 1}\n'
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]


def test_a_killed_writer_leaves_a_temporary_that_remove_stale_temporaries_deletes(tmp_path):
    """A writer process that dies mid-write (os._exit: no handler runs, as under SIGKILL)
    leaves the old file whole and its half-written temporary; remove_stale_temporaries
    deletes exactly that one."""
    path = tmp_path / "metrics.jsonl"
    path.write_text("old\n")
    neighbour = tmp_path / "metrics.csv"
    neighbour.write_text("kept\n")
    killed = child(
        "import os\n"
        "def write(handle):\n    handle.write('half'); handle.flush(); os._exit(9)\n"
        f"files.write_atomic({str(path)!r}, write, 'w')\n"
    )
    assert killed.wait(60) == 9
    [leftover] = temporaries(tmp_path)
    assert leftover.startswith("metrics.jsonl") and (tmp_path / leftover).read_text() == "half"
    assert path.read_text() == "old\n"
    assert remove_stale_temporaries(path) == [tmp_path / leftover]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.csv", "metrics.jsonl"]
    assert path.read_text() == "old\n" and neighbour.read_text() == "kept\n"


# ------------------------------------------------------------------------------------------
# remove_stale_temporaries
# ------------------------------------------------------------------------------------------


def test_remove_stale_temporaries_deletes_only_the_targets_temporaries(tmp_path):
    """Only <target name><8 of a-z0-9_>.tmp files beside the target go (sorted, returned); the
    target, other files' temporaries (also of a target whose name starts with this one's), other
    suffixes or lengths, a directory of that name and the same names in a subfolder stay."""
    path = tmp_path / "policy.npz"
    stale = ["policy.npzk3j_x9ab.tmp", "policy.npz00000001.tmp"]
    kept = [
        "policy.npz",
        "checkpoint.npzk3j_x9ab.tmp",  # another file's temporary
        "policy.npzk3j_x9ab.tmp.bak",
        "policy.npzk3j_x9ab.TMP",
        "policy.npz.tmp",
        "policy.npz0001.tmp",
        "policy.npz.jsonk3j_x9ab.tmp",  # the temporary of a target named policy.npz.json
        "xpolicy.npz1234.tmp",
        "policy.tmp",
        "sub",
        "policy.npzdirectry.tmp",
    ]
    for name in stale + kept[:-2]:
        (tmp_path / name).write_text(name)
    for folder in kept[-2:]:
        (tmp_path / folder).mkdir()
    (tmp_path / "sub" / stale[0]).write_text("deeper")
    removed = remove_stale_temporaries(path)
    assert removed == [tmp_path / name for name in sorted(stale)]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(kept)
    assert (tmp_path / "sub" / stale[0]).read_text() == "deeper"
    assert remove_stale_temporaries(path) == []  # nothing left to remove
    assert remove_stale_temporaries(tmp_path / "absent" / "policy.npz") == []  # no folder


def test_a_name_with_glob_characters_finds_its_own_temporaries(tmp_path):
    """The target's name is matched literally: brackets, stars and question marks are no
    pattern."""
    path = tmp_path / "run[1]*?.json"
    (tmp_path / "run[1]*?.jsonabcdefgh.tmp").write_text("left")
    (tmp_path / "run1.jsonabcdefgh.tmp").write_text("another's")
    assert remove_stale_temporaries(path) == [tmp_path / "run[1]*?.jsonabcdefgh.tmp"]
    assert [p.name for p in tmp_path.iterdir()] == ["run1.jsonabcdefgh.tmp"]


# ------------------------------------------------------------------------------------------
# exclusive_lock
# ------------------------------------------------------------------------------------------


def test_the_lock_refuses_a_second_holder_naming_what_the_pid_and_the_file(tmp_path):
    """Inside the block a second `exclusive_lock` of the file (another open file: flock
    refuses it even in the same process) raises InUseError naming `what`, the holder's pid
    and the lock file; the refusal leaves the holder's lock and pid in place."""
    path = tmp_path / "run" / "lock"
    with exclusive_lock(path, "run directory run"):
        assert path.read_text() == f"{os.getpid()}\n"  # the folder and file made, pid written
        for _ in range(2):  # the refused attempt closed its file: the first still holds
            with pytest.raises(InUseError) as caught:
                with exclusive_lock(path, "the second run"):
                    pytest.fail("a second holder entered the block")
            message = str(caught.value)
            assert message.startswith("the second run is in use by another process")
            assert f"(pid {os.getpid()}; lock file {path})" in message
            assert path.read_text() == f"{os.getpid()}\n"
    assert isinstance(caught.value, RuntimeError) and files.InUseError is InUseError


def test_a_holder_that_wrote_no_pid_is_named_unknown(tmp_path):
    """A flock held by a process that wrote no pid into the file: the refusal says pid
    unknown (and does not write its own pid over the holder's file)."""
    path = tmp_path / "lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(InUseError, match=r"\(pid unknown; lock file "):
            with exclusive_lock(path, "x"):
                pass
        assert path.read_bytes() == b""
    finally:
        os.close(fd)


def test_the_lock_is_released_after_the_block_and_after_an_exception(tmp_path):
    """The lock is free once the block ends, normally or by an exception (which propagates
    unchanged); the file stays, holding the last holder's pid alone."""
    path = tmp_path / "lock"
    path.write_text("4194304 and more that a longer pid of an earlier holder left\n")
    with exclusive_lock(path, "first"):
        assert path.read_text() == f"{os.getpid()}\n"  # the earlier pid replaced whole
    with exclusive_lock(path, "second"):  # would raise InUseError if still held
        pass
    with pytest.raises(KeyError, match="inside"):
        with exclusive_lock(path, "third"):
            raise KeyError("inside")
    with exclusive_lock(path, "fourth"):
        with pytest.raises(InUseError):
            with exclusive_lock(path, "fifth"):
                pass
    assert path.is_file() and path.read_text() == f"{os.getpid()}\n"


def test_another_process_holding_the_lock_is_named_and_its_death_frees_it(tmp_path):
    """A child process inside `exclusive_lock`: this one is refused with the child's pid;
    when the child leaves the block this one gets it; a holder killed by SIGKILL leaves
    nothing held either."""
    path = tmp_path / "lock"
    hold = f"with files.exclusive_lock({str(path)!r}, 'child'):\n    print('held', flush=True)\n"
    started = []
    try:
        for wait in ("sys.stdin.readline()", "import time; time.sleep(600)"):
            holder = child(f"{hold}    {wait}\n")
            started.append(holder)
            assert holder.stdout is not None and holder.stdout.readline() == "held\n"
            with pytest.raises(InUseError, match=rf"^the folder is in use .*\(pid {holder.pid}; "):
                with exclusive_lock(path, "the folder"):
                    pytest.fail("entered the block while the child holds the lock")
            if wait.startswith("sys"):
                holder.communicate("go\n", timeout=60)  # it leaves its block and exits
                assert holder.returncode == 0
            else:
                holder.kill()
                assert holder.wait(60) == -signal.SIGKILL
            with exclusive_lock(path, "the folder"):
                assert path.read_text() == f"{os.getpid()}\n"
    finally:
        for process in started:
            if process.poll() is None:
                process.kill()
                process.wait()
