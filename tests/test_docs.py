"""Each package's docstring names every module and subpackage in it, so the docs that say
where things live cannot drift from the files."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "apex_jax"
PACKAGES = sorted(p.parent for p in PACKAGE.rglob("__init__.py"))


def _members(package: Path) -> list[str]:
    modules = [p.stem for p in package.glob("*.py") if p.name not in ("__init__.py", "__main__.py")]
    subpackages = [p.parent.name for p in package.glob("*/__init__.py")]
    return sorted(modules + subpackages)


@pytest.mark.parametrize("package", PACKAGES, ids=lambda p: str(p.relative_to(PACKAGE.parent)))
def test_package_docstring_names_its_modules(package):
    doc = ast.get_docstring(ast.parse((package / "__init__.py").read_text())) or ""
    missing = [name for name in _members(package) if f"`{name}`" not in doc]
    assert not missing, f"{package / '__init__.py'}'s docstring does not name {missing}"
