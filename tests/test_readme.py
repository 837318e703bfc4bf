"""The README's mapping-kernel example must run as written (it is the documentation users copy;
the simulator example needs a built dataset directory and is exercised by tests/test_env.py)."""

from __future__ import annotations

import re
from pathlib import Path


def test_readme_python_example_runs(capsys):
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, re.S)
    assert blocks, "README has no python example"
    exec(compile(blocks[0], "README.md", "exec"), {})
    printed = capsys.readouterr().out.split("\n")
    assert "voxels visible" in printed[0]
    assert int(printed[0].split()[0]) > 0
