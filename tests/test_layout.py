"""The layout's one rule: the core never imports its clients, and dependencies run one way.

``delta_pin`` (the model) <- ``viz`` (drawing) <- ``identification`` (calibration). Inside
``delta_pin`` the built-in robots (``delta_pin/robots/``) are a client of the core; inside
``identification`` the Delta 4 campaign (``delta4/``) and the printer (``linear_delta/``) are
clients of the core (``measurements/``, ``fit/``, ``project/``, ``outputs/``, ``report/``,
``commands/`` and the top-level modules), and only the command line (``cli.py``) composes them.
Every import statement is read, lazy ones inside functions included; a second check imports the
core in a fresh interpreter and looks at what was loaded.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, text: str | None = None) -> list[tuple[int, str]]:
    """Every module an import statement of ``path`` (or of ``text`` as if it were there) names,
    relative imports resolved."""
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text() if text is None else text, str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.append((node.lineno, name))
            # `from package import module` names the module too
            found += [(node.lineno, f"{name}.{alias.name}") for alias in node.names]
    return found


def _files(folder: str, exclude: tuple[str, ...] = ()) -> list[Path]:
    return sorted(
        p for p in (ROOT / folder).rglob("*.py")
        if not any(str(p.relative_to(ROOT)).startswith(e) for e in exclude)
    )


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


#: (files, the packages they must not import, why)
RULES = [
    (_files("delta_pin", exclude=("delta_pin/robots",)), ("delta_pin.robots",),
     "the model core never imports the built-in robots"),
    (_files("delta_pin"), ("identification", "viz"), "the model knows nothing of drawing or calibration"),
    (_files("viz"), ("identification",), "the viewer knows nothing of calibration"),
    (_files("identification", exclude=("identification/delta4", "identification/linear_delta", "identification/cli.py")),
     ("identification.delta4", "identification.linear_delta"), "the calibration core never imports its clients"),
    (_files("identification/delta4"), ("identification.linear_delta",), "one client does not import another"),
    (_files("identification/linear_delta"), ("identification.delta4",), "one client does not import another"),
]


@pytest.mark.parametrize("files, forbidden, why", RULES, ids=[rule[2] for rule in RULES])
def test_no_import_runs_back_up(files, forbidden, why):
    assert files, "no files matched: the layout moved without this test"
    offending = [
        f"{path.relative_to(ROOT)}:{line} imports {name}"
        for path in files for line, name in _imports(path)
        if any(_within(name, package) for package in forbidden)
    ]
    assert not offending, f"{why}: " + "; ".join(offending)


def test_the_rule_sees_a_lazy_relative_import():
    """The reader must catch the imports a careless edit would add: inside a function, relative."""
    probe = ROOT / "identification" / "project" / "probe.py"
    text = "def f():\n    from ..delta4 import setup\n    from . import problem\n    import identification.linear_delta\n"
    found = _imports(probe, text)
    assert (2, "identification.delta4") in found and (2, "identification.delta4.setup") in found
    assert (3, "identification.project.problem") in found
    assert (4, "identification.linear_delta") in found


def test_importing_the_core_loads_no_client():
    core = [
        _module_name(p) for p in _files("delta_pin", exclude=("delta_pin/robots",))
    ] + [
        _module_name(p) for p in _files("identification", exclude=(
            "identification/delta4", "identification/linear_delta", "identification/cli.py"))
    ]
    code = (
        "import importlib, json, sys\n"
        f"for name in {core!r}:\n"
        "    importlib.import_module(name)\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    loaded = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                       check=True, cwd=ROOT).stdout)
    clients = [m for m in loaded if any(_within(m, c) for c in ("identification.delta4", "identification.linear_delta"))]
    assert not clients, f"importing the calibration core loaded its clients: {clients}"
    model_only = subprocess.run(
        [sys.executable, "-c", "import json, sys, delta_pin, delta_pin.closed_chain, delta_pin.calibrated_urdf, "
         "delta_pin.inverse_kinematics; print(json.dumps(sorted(sys.modules)))"],
        capture_output=True, text=True, check=True, cwd=ROOT,
    ).stdout
    assert not [m for m in json.loads(model_only) if _within(m, "delta_pin.robots")]


def test_the_top_of_identification_stays_small():
    loose = sorted(p.name for p in (ROOT / "identification").glob("*.py"))
    assert len(loose) <= 8, f"{len(loose)} loose modules at the top of identification/: {loose}"


def test_old_import_paths_warn_and_give_the_new_module():
    import importlib
    import warnings

    from delta_pin._moved import MOVED_MODULES as model_moves
    from identification._moved import MOVED_MODULES as calibration_moves

    for old, new in {**model_moves, **calibration_moves}.items():
        sys.modules.pop(old, None)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            module = importlib.import_module(old)
        assert module is importlib.import_module(new), old
        assert module.__spec__.name == new, f"{old}: the new module's spec was overwritten"
        assert any(issubclass(w.category, DeprecationWarning) and new in str(w.message) for w in caught), old
        sys.modules.pop(old, None)


def test_old_names_of_the_model_package_warn():
    import delta_pin
    import delta_pin.robots

    with pytest.warns(DeprecationWarning, match="delta_pin.robots"):
        assert delta_pin.DeltaGeometry is delta_pin.robots.DeltaGeometry
    with pytest.warns(DeprecationWarning, match=r"delta_pin.robots.load_robot\('hexapod'\)"):
        robot = delta_pin.load_robot("hexapod")
    assert robot.source == "hexapod" and robot.named_parameters
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        delta_pin.no_such_name  # noqa: B018


def test_docs_layout_names_every_module_and_no_missing_one():
    import re

    text = (ROOT / "docs" / "layout.md").read_text()
    named = set(re.findall(r"`((?:delta_pin|viz|identification)/[\w/]+\.py)`", text))
    modules = {
        str(p.relative_to(ROOT)) for top in ("delta_pin", "viz", "identification") for p in (ROOT / top).rglob("*.py")
        if p.name not in ("__init__.py", "_moved.py") and p.parent.name != "__pycache__"
    }
    assert not modules - named - {"identification/cli.py", "identification/errors.py"}, \
        f"docs/layout.md does not name {sorted(modules - named)}"
    missing = {n for n in named - modules if not n.endswith("/_moved.py")}
    assert not missing, f"docs/layout.md names modules that do not exist: {sorted(missing)}"
