"""The repository's habits, checked in CI: ruff lint, ruff format and basedpyright (basic mode,
configured in pyproject.toml) all pass over the checkout, and every command's --help opens with
a whole sentence."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from apex_jax.core.config import doc_summary

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "command",
    [["ruff", "check", "."], ["ruff", "format", "--check", "."], ["basedpyright"]],
    ids=["ruff-check", "ruff-format", "basedpyright"],
)
def test_tool_passes(command):
    result = subprocess.run(
        [sys.executable, "-m", *command], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]


def cli_scripts() -> list[Path]:
    """The project's files whose command-line description is their docstring's summary."""
    files = [*ROOT.glob("*.py"), *ROOT.glob("benchmarks/*.py"), *ROOT.glob("apex_jax/**/*.py")]
    return sorted(path for path in files if "doc_summary(__doc__)" in path.read_text())


def test_doc_summary_is_the_first_paragraph_on_one_line():
    doc = "Train a policy on the batched\nsimulator (two stages).\n\n    python train.py\n"
    assert doc_summary(doc) == "Train a policy on the batched simulator (two stages)."
    assert doc_summary(None) == ""


@pytest.mark.parametrize("path", cli_scripts(), ids=lambda path: path.name)
def test_each_command_describes_itself_in_a_whole_sentence(path):
    summary = doc_summary(ast.get_docstring(ast.parse(path.read_text()), clean=False))
    assert summary.endswith("."), f"{path.relative_to(ROOT)}: --help says {summary!r}"
