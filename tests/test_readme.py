"""The README's examples run as written: its first Python block is executed (the mapping
kernels; the simulator example needs a dataset and is exercised by tests/test_env.py), and every
command of its shell blocks names an entry point that exists with flags that entry point takes
(each entry point's parser asked for its help in this process)."""

from __future__ import annotations

import contextlib
import importlib
import io
import re
import shlex
from pathlib import Path

import pytest

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()
SCRIPTS = {"train.py": "apex_jax.cli.train", "eval.py": "apex_jax.cli.eval"}
SUBCOMMANDS = {"apex_jax.cli.tasks": ("build", "import-scene", "info", "stats")}


def test_readme_python_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    assert blocks, "README has no python example"
    exec(compile(blocks[0], "README.md", "exec"), {})
    printed = capsys.readouterr().out.split("\n")
    assert "voxels visible" in printed[0]
    assert int(printed[0].split()[0]) > 0


def readme_commands() -> list[list[str]]:
    """The `python ...` commands of the README's bash blocks, as argument lists (comments and
    `...` placeholders dropped, `&&` chains split)."""
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", README, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            for part in line.split("#")[0].split("&&"):
                words = [w for w in shlex.split(part) if w != "..."]
                if words[:1] == ["python"]:
                    commands.append(words[1:])
    return commands


def entry_point(words: list[str]) -> tuple[str, list[str]]:
    """(module, arguments) of a command's words after `python`."""
    if words[0] == "-m":
        return words[1], words[2:]
    return SCRIPTS[words[0]], words[1:]


def help_text(module: str, arguments: list[str]) -> str:
    """What `module`'s parser prints for --help (of the subcommand the arguments name)."""
    sub = [a for a in arguments[:1] if a in SUBCOMMANDS.get(module, ())]
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        importlib.import_module(module).main([*sub, "--help"])
    return out.getvalue()


@pytest.mark.parametrize("words", readme_commands(), ids=" ".join)
def test_readme_commands_name_real_entry_points_and_flags(words):
    if words[0] == "-m" and words[1] == "pytest":
        return
    module, arguments = entry_point(words)
    text = help_text(module, arguments)
    flags = [a.split("=")[0] for a in arguments if a.startswith("--")]
    missing = [flag for flag in flags if flag not in text]
    assert not missing, f"{module} takes no {missing}"
