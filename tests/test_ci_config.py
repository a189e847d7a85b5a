"""CI runs what the README says, lints, and cannot go green by skipping."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command_with_ci_set():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    commands = re.findall(r'^pip install "\.\[test\]" && (python -m pytest[^#\n]*)', readme, re.M)
    assert len(commands) == 1, commands
    pytest_command = commands[0].strip()
    assert "-rs" in pytest_command.split()
    lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()]
    assert any(line.startswith("pip install") and line.endswith(f"&& {pytest_command}") for line in lines), pytest_command
    assert 'export CI="${CI:-true}"' in lines
    assert any(line.startswith("ruff check") for line in lines)


def test_the_test_extra_has_what_ci_runs():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    extra = " ".join(project["project"]["optional-dependencies"]["test"])
    for package in ("pytest", "ruff", "meshcat", "playwright", "example-robot-data"):
        assert package in extra, package
    assert "slow" in " ".join(project["tool"]["pytest"]["ini_options"]["markers"])


def test_every_package_of_the_tree_is_installed():
    """A sub-package pyproject's patterns miss imports from the source tree in the tests
    but not from an installed wheel (the example scripts run installed)."""
    import tomllib

    from setuptools import find_packages

    root = Path(__file__).resolve().parents[1]
    find = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    listed = set(find_packages(str(root), include=find["include"]))
    found = {
        ".".join(path.parent.relative_to(root).parts)
        for top in ("delta_pin", "identification", "viz")
        for path in (root / top).rglob("__init__.py")
    }
    assert found <= listed, sorted(found - listed)
