"""CI runs what the README says, lints, and cannot go green by skipping."""

from __future__ import annotations

import re
import sys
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


def _mutation_modules():
    import importlib.util

    spec = importlib.util.spec_from_file_location("mutation_modules", ROOT / "benchmarks" / "mutation_modules.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up while being defined
    spec.loader.exec_module(module)
    return module


def test_the_mutation_run_and_its_configuration_agree():
    """[tool.mutmut] mutates the modules benchmarks/mutation_modules.py runs, against their test files;
    each of those exists; docs/testing.md has a row per module, and every mutant it lists as equivalent
    is a mutant of one of them."""
    modules = _mutation_modules().MODULES
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["mutmut"]
    assert config["only_mutate"] == sorted({t.path for t in modules.values()})
    assert config["pytest_add_cli_args_test_selection"] == sorted({f for t in modules.values() for f in t.tests})
    for target in modules.values():
        assert (ROOT / target.path).is_file() and all((ROOT / f).is_file() for f in target.tests), target
    text = (ROOT / "docs" / "testing.md").read_text(encoding="utf-8")
    for name in modules:
        assert re.search(rf"^\| `{re.escape(name)}` \|", text, re.M), name
    listed = re.findall(r"`(identification\.[\w.]+)\.x[_\u01c1][^`]*__mutmut_\d+`", text)
    assert listed and {m.removesuffix(".py").replace("/", ".") for m in (t.path for t in modules.values())} >= set(listed)
    assert "mutants/" in (ROOT / ".gitignore").read_text(encoding="utf-8")
