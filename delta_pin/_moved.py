"""Old import paths kept for one release: each warns and hands over the new module or name.

The built-in robots left the core for :mod:`delta_pin.robots`. Nothing in the core imports them:
the tables below are strings, resolved only when old code asks for an old name. The packages'
public names are resolved the same way (:func:`export_lazily`), so that importing a package (the
command line's ``--help``) loads neither Pinocchio nor SciPy. This module imports nothing heavy.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from collections.abc import Callable, Mapping, Sequence
from types import ModuleType
from typing import Any

#: Old module -> new module.
MOVED_MODULES = {
    "delta_pin.builtin_robots": "delta_pin.robots.registry",
    "delta_pin.delta_geometry": "delta_pin.robots.delta4",
    "delta_pin.delta_parameters": "delta_pin.robots.delta4",
    "delta_pin.hexapod": "delta_pin.robots.hexapod",
    "delta_pin.linear_delta": "delta_pin.robots.linear_delta",
}

#: Names ``delta_pin`` exported before the split -> the module that holds them now.
MOVED_NAMES = {
    "BUILTIN_ROBOTS": "delta_pin.robots",
    "DELTA_CALIBRATION_KEYS": "delta_pin.robots",
    "DeltaGeometry": "delta_pin.robots",
    "HexapodGeometry": "delta_pin.robots",
    "LinearDeltaGeometry": "delta_pin.robots",
    "OFFSET_KEYS": "delta_pin.robots",
    "SENSOR_KEYS": "delta_pin.robots",
    "delta_closed_form_ik": "delta_pin.robots",
    "delta_parameters": "delta_pin.robots",
    "delta_urdf": "delta_pin.robots",
    "hexapod_urdf": "delta_pin.robots",
    "linear_delta_urdf": "delta_pin.robots",
}


def moved_name(package: str, name: str, table: Mapping[str, str] = MOVED_NAMES) -> Any:
    """The object an old ``package.name`` now is, with a :class:`DeprecationWarning`.

    Raises:
        AttributeError: ``name`` never was one of ``package``'s names.
    """
    if name not in table:
        raise AttributeError(f"module {package!r} has no attribute {name!r}")
    warnings.warn(
        f"{package}.{name} moved to {table[name]}.{name}; import it from there",
        DeprecationWarning, stacklevel=3,
    )
    return getattr(importlib.import_module(table[name]), name)


#: Names the core's ``load_robot`` took before the built-in robots moved out.
FORMER_BUILTIN_NAMES = ("delta4", "linear_delta", "hexapod")


def former_builtin(name: str) -> Any:
    """The built-in record of a name the core once knew, with a warning; None for another name."""
    if name not in FORMER_BUILTIN_NAMES:
        return None
    warnings.warn(
        f"load_robot({name!r}): built-in robots moved to delta_pin.robots; use delta_pin.robots.load_robot({name!r})",
        DeprecationWarning, stacklevel=3,
    )
    return importlib.import_module("delta_pin.robots.registry").builtin_robot(name)


def export_lazily(
    package: str, modules: Mapping[str, Sequence[str]], fallback: Callable[[str, str], Any] | None = None
) -> None:
    """Give ``package`` its public names, each imported from its module when first asked for.

    Args:
        package: The package's dotted name (its ``__init__`` calls this with ``__name__``).
        modules: Module -> the names the package exports from it.
        fallback: ``(package, name) -> value`` for any other name (old names that warn).
    """
    where = {name: module for module, names in modules.items() for name in names}

    class _LazyPackage(ModuleType):
        def __getattr__(self, name: str) -> Any:
            if name in where:
                value = getattr(importlib.import_module(where[name]), name)
                setattr(self, name, value)
                return value
            if fallback is not None:
                return fallback(package, name)
            raise AttributeError(f"module {package!r} has no attribute {name!r}")

        def __setattr__(self, name: str, value: Any) -> None:
            # importing a subpackage named like an exported name (identification.fit beside the
            # function fit) must not hide the name, as the eager import used to overwrite it
            if name in where and isinstance(value, ModuleType) and value.__name__ == f"{package}.{name}":
                return
            super().__setattr__(name, value)

        def __dir__(self) -> list[str]:
            return sorted({*super().__dir__(), *where})

    sys.modules[package].__class__ = _LazyPackage


class _AliasLoader(importlib.abc.Loader):
    def __init__(self, old: str, new: str) -> None:
        self.old, self.new = old, new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(
            f"module {self.old} moved to {self.new}; import it from there", DeprecationWarning, stacklevel=2
        )
        module = importlib.import_module(self.new)
        self._spec = module.__spec__
        return module

    def exec_module(self, module: ModuleType) -> None:
        # the import system stamped the alias's spec on the real module: give it its own back
        module.__spec__ = self._spec
        sys.modules[self.old] = module


class ModuleAliasFinder(importlib.abc.MetaPathFinder):
    """Finds an old module path and hands over the module that replaced it.

    Args:
        moved: Old dotted module name -> new dotted module name.
    """

    def __init__(self, moved: Mapping[str, str]) -> None:
        self.moved = dict(moved)

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> importlib.machinery.ModuleSpec | None:
        if fullname not in self.moved:
            return None
        return importlib.machinery.ModuleSpec(fullname, _AliasLoader(fullname, self.moved[fullname]))


def install(moved: Mapping[str, str]) -> None:
    """Let ``import old.path`` keep working for every old path of ``moved``."""
    if not any(isinstance(f, ModuleAliasFinder) and f.moved == dict(moved) for f in sys.meta_path):
        sys.meta_path.append(ModuleAliasFinder(moved))


install(MOVED_MODULES)
