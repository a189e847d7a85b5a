"""Mutation testing of the figures a user reads: mutmut, each module against its own tests.

mutmut 3 runs each mutant against the tests that call the mutated function; run over the whole
suite, a mutant of the fit would wait for every campaign that fits. Here each module runs in its
own work folder (``mutants/<name>/``) with its own test selection (:data:`MODULES`), the rest of
the configuration from ``[tool.mutmut]`` in pyproject.toml; as many modules at once as there are
cores (``--jobs``), each running one mutant at a time (``--children``), the longest first. Run it
from the clone's root, in a work tree nobody else edits::

    pip install -e ".[test]"
    python benchmarks/mutation_modules.py                       # every module, then the table
    python benchmarks/mutation_modules.py fit.statistics project.noise  # some modules
    python benchmarks/mutation_modules.py --table               # the table of the last runs

Each module's survivors, with their diffs, go to ``mutants/<name>/survivors.txt``; a survivor not
listed as equivalent in docs/testing.md is reported as such. docs/testing.md says what the
figures mean and how to kill a survivor."""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: mutmut's work folders, one per module (``--work`` for another, under the clone's root)
WORK = ROOT / "mutants"
EQUIVALENTS = ROOT / "docs" / "testing.md"
#: mutmut's statuses of a mutant the tests caught (a test failed, or the tests did not end in time)
KILLED = ("killed", "timeout")


@dataclass(frozen=True)
class Target:
    """One module: the file, the functions mutated and the tests that judge them.

    Attributes:
        path: The module's file.
        functions: mutmut's name patterns of the functions mutated (:func:`_names`).
        tests: Test files (mutmut runs, of these, the tests that call the mutated function).
        deselect: Tests left out (a ``-k`` expression): campaigns too slow to run once per mutant,
            whose figures faster tests check.
        disable: mutmut's mutation types left out for this module.
    """

    path: str
    functions: tuple[str, ...]
    tests: tuple[str, ...]
    deselect: str = ""
    disable: tuple[str, ...] = ()


def _names(path: str, *functions: str) -> tuple[str, ...]:
    """mutmut's mutant name patterns of ``functions`` (``name`` or ``Class.name``; none: all) at ``path``."""
    module = path.removesuffix(".py").replace("/", ".")
    if not functions:
        return (f"{module}.*__mutmut_*",)
    out = []
    for function in functions:
        owner, _, name = function.rpartition(".")
        out.append(f"{module}.x\u01c1{owner}\u01c1{name}__mutmut_*" if owner else f"{module}.x_{name}__mutmut_*")
    return tuple(out)


def _target(path: str, functions: tuple[str, ...], tests: tuple[str, ...], deselect: str = "",
            disable: tuple[str, ...] = ()) -> Target:
    return Target(path, _names(path, *functions), tests, deselect, disable)


_STATISTICS = ("tests/test_fit_statistics.py",)
_PROJECT = ("tests/test_real_data_noise.py", "tests/test_project_statistics.py")
#: the fit of Jacobians too large to copy, against the dense one
_LARGE = ("tests/test_large_jacobians.py",)
#: campaigns of several seconds each (their figures have faster tests beside them)
_SLOW = {
    "tests/test_fit_statistics.py": "delta_page",
    "tests/test_real_data_noise.py": "validate_and_folds",
    "tests/test_model_selection.py": "candidate_equal_to_identify or calibrate_select or resolve_of_a_selected",
    "tests/test_absorption.py": "table_stated_20_mm or tracker_placed_wrong or swapped_columns_are_named",
    "tests/test_report.py": "results_numbers or chromium or identify_report",
    "tests/test_large_jacobians.py": "holds_few_jacobians",
}


def _slow(*files: str) -> str:
    return " and ".join(f"not ({_SLOW[f]})" for f in files if f in _SLOW)


#: Module name -> what is mutated and the tests that judge it.
MODULES: dict[str, Target] = {
    "fit.least_squares": _target(
        "identification/fit/least_squares.py", (),
        ("tests/test_statistics.py", *_STATISTICS, "tests/test_least_squares.py", "tests/test_fit_threads.py", *_LARGE,
         "tests/test_project_statistics.py"),
        _slow(*_STATISTICS, *_LARGE)),
    "fit.large_jacobians": _target(
        "identification/fit/large_jacobians.py", ("gram_factor",), (*_LARGE, "tests/test_least_squares.py"),
        _slow(*_LARGE)),
    "fit.observability": _target(
        "identification/fit/observability.py", (),
        ("tests/test_statistics.py", "tests/test_observability.py", *_LARGE), _slow(*_LARGE)),
    "fit.statistics": _target("identification/fit/statistics.py", (), _STATISTICS, _slow(*_STATISTICS)),
    "fit.variance_components": _target(
        "identification/fit/variance_components.py", (), (*_STATISTICS, *_LARGE), _slow(*_STATISTICS, *_LARGE)),
    "project.noise": _target("identification/project/noise.py", (), _PROJECT, _slow(*_PROJECT)),
    "project.problem": _target(
        "identification/project/problem.py",
        ("CalibrationSolution.outliers", "CalibrationProblem.evaluate", "CalibrationProblem._evaluated",
         "CalibrationProblem._closed", "CalibrationProblem._fit_noise",
         "CalibrationProblem.used_noise", "CalibrationProblem.component_rows", "CalibrationProblem.set_noise_scale",
         "unit_rms", "Validation.verdict"),
        (*_PROJECT, *_LARGE, "tests/test_evaluation_cost.py"), _slow(*_PROJECT, *_LARGE)),
    "project.restarts": _target(
        "identification/project/problem.py", ("CalibrationProblem._restart",),
        ("tests/test_calibration_checks.py",), "restarts"),
    "project.selection": _target(
        "identification/project/selection.py", (), ("tests/test_model_selection.py", "tests/test_resampling.py"),
        _slow("tests/test_model_selection.py")),
    "project.resampling": _target(
        "identification/project/resampling.py", (), ("tests/test_resampling.py",)),
    "project.absorption": _target(
        "identification/project/absorption.py", (), ("tests/test_absorption.py", *_LARGE),
        _slow("tests/test_absorption.py", *_LARGE)),
    "report.report_page": _target(
        "identification/report/report_page.py",
        ("project_report_data", "_section_parameters", "_section_residuals", "_section_misfit", "_section_noise",
         "_section_held_out", "_section_cross_validation", "_section_selection", "_histogram_svg",
         "histogram_bins", "_decimals", "_interval", "_number", "_rms", "_max_abs", "_absorbed", "_noise_in_use",
         "_unit_rows", "MisfitTest.of"),
        ("tests/test_report.py",), _slow("tests/test_report.py"), disable=("string",)),
}


def _run_module(name: str, children: int) -> int:
    """One module's mutmut run, in this process (the driver starts one process per module)."""
    from mutmut.configuration import config

    target = MODULES[name]
    cfg = config()  # [tool.mutmut] of pyproject.toml; the module's own fields set in place
    cfg.only_mutate = [target.path]
    # a test file yet to be written is left out (the run before it shows what it adds)
    tests = [t for t in target.tests if (ROOT / t).exists()]
    cfg.pytest_add_cli_args_test_selection = tests + (["-k", target.deselect] if target.deselect else [])
    cfg.disable_mutation_types = list(target.disable)
    cfg.mutants_dir = WORK.relative_to(ROOT) / name
    cfg.resolved_mutated_source_paths = [(ROOT / cfg.mutants_dir / p).resolve() for p in cfg.source_paths]
    cfg.log_file_path = str(cfg.mutants_dir / "mutmut-debug.log")
    from mutmut.__main__ import cli

    try:
        cli(["run", "--max-children", str(children), *target.functions], standalone_mode=False)
    except SystemExit as done:
        if done.code:
            return int(done.code)
    return _write_survivors(name)


def _statuses(name: str) -> dict[str, str]:
    """``{mutant: status}`` of a module's last run (mutmut's meta file), its functions only."""
    from fnmatch import fnmatch

    from mutmut.stats import status_by_exit_code

    target = MODULES[name]
    meta = WORK / name / (target.path + ".meta")
    if not meta.exists():
        return {}
    codes = json.loads(meta.read_text())["exit_code_by_key"]
    return {k: status_by_exit_code[v] for k, v in codes.items() if any(fnmatch(k, p) for p in target.functions)}


def _equivalents() -> dict[str, str]:
    """``{mutant: why}`` of docs/testing.md's tables: a row ``| `name` `name` ... | change | why |``."""
    if not EQUIVALENTS.exists():
        return {}
    out = {}
    for line in EQUIVALENTS.read_text().splitlines():
        if line.startswith("| `identification."):
            cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
            for name in re.findall(r"`(identification\.[^`]+__mutmut_\d+)`", cells[0]):
                out[name] = cells[-1]
    return out


def _differ(path: str):
    """A mutant's diff, as mutmut's ``get_diff_for_mutant`` gives it, the mutated file parsed once
    (mutmut parses it again for each mutant: minutes for a long module)."""
    from difflib import unified_diff

    import libcst as cst
    from mutmut.mutation.diff_apply import read_mutant_function, read_mutants_module, read_original_function

    module = read_mutants_module(path)

    def diff(key: str) -> str:
        functions = (read_original_function(module, key), read_mutant_function(module, key))
        old, new = (cst.Module([f]).code.strip().split("\n") for f in functions)
        return "\n".join(unified_diff(old, new, fromfile=path, tofile=path, lineterm=""))

    return diff


def _write_survivors(name: str) -> int:
    """``survivors.txt`` of a module's last run: each survivor's status, whether it is listed, its diff."""
    statuses = _statuses(name)
    equivalent = _equivalents()
    lines = []
    diff_of = _differ(MODULES[name].path)
    for key in sorted(k for k, v in statuses.items() if v not in KILLED):
        status = statuses[key]
        tag = "equivalent: " + equivalent[key] if key in equivalent else "NOT LISTED AS EQUIVALENT"
        diff = [line for line in diff_of(key).splitlines()[2:] if line[:1] in "+-"]
        lines += [f"{key}: {status}; {tag}", *(f"    {line}" for line in diff), ""]
    (WORK / name / "survivors.txt").write_text("\n".join(lines))
    return 0


def _counts(name: str) -> dict[str, int]:
    """Mutants of the module's functions, killed, survived, and of these listed as equivalent or not."""
    statuses = _statuses(name)
    equivalent = _equivalents()
    survived = [k for k, v in statuses.items() if v not in KILLED]
    return {"mutants": len(statuses), "killed": len(statuses) - len(survived), "survived": len(survived),
            "equivalent": sum(k in equivalent for k in survived),
            "not_equivalent": sum(k not in equivalent for k in survived)}


def _table(names: list[str]) -> str:
    """The counts of each module's last run, one line per module."""
    head = f"{'module':<28}{'mutants':>8}{'killed':>8}{'survived':>9}{'equivalent':>11}{'others':>8}"
    rows = [head]
    for name in names:
        c = _counts(name)
        rows.append(f"{name:<28}{c['mutants']:>8}{c['killed']:>8}{c['survived']:>9}{c['equivalent']:>11}"
                    f"{c['not_equivalent']:>8}")
    return "\n".join(rows)


def _order(names: list[str]) -> list[str]:
    """The modules, the longest first (by the wall time of their last run, else by their size), so
    that the last to end is a short one."""
    def weight(name: str) -> float:
        last = WORK / name / "wall_s.txt"
        return float(last.read_text()) if last.exists() else (ROOT / MODULES[name].path).stat().st_size / 100.0

    return sorted(names, key=weight, reverse=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("modules", nargs="*", help=f"modules to run (default: all): {', '.join(MODULES)}")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 2,
                        help="modules run at once (default: one per core)")
    parser.add_argument("--children", type=int, default=1, help="mutants run at once by each module (default: 1)")
    parser.add_argument("--table", action="store_true", help="print the table of the last runs and stop")
    parser.add_argument("--work", default="mutants", help="work folder under the clone's root (default: mutants)")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    global WORK
    WORK = ROOT / args.work
    if args.one:
        return _run_module(args.one, args.children)
    unknown = sorted(set(args.modules) - set(MODULES))
    if unknown:
        parser.error(f"unknown module(s) {', '.join(unknown)}; valid: {', '.join(MODULES)}")
    if args.jobs < 1 or args.children < 1:
        parser.error(f"--jobs {args.jobs} --children {args.children}: both must be at least 1")
    names = args.modules or list(MODULES)
    if args.table:
        print(_table(names))
        return 0
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # mutmut imports the mutated copy
    began = time.perf_counter()
    waiting, running, failed, cpu = _order(names), {}, [], 0.0
    # a module's copy, its test run for coverage and its survivors' diffs use one core: several
    # modules at once keep both cores busy
    while waiting or running:
        while waiting and len(running) < args.jobs:
            name = waiting.pop(0)
            child = subprocess.Popen([sys.executable, __file__, "--one", name, "--children", str(args.children),
                                      "--work", args.work], cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
            running[child.pid] = (name, child, time.perf_counter())
        pid, status, usage = os.wait4(-1, 0)
        if pid not in running:
            continue
        name, child, start = running.pop(pid)
        child.returncode = os.waitstatus_to_exitcode(status)
        wall, used = time.perf_counter() - start, usage.ru_utime + usage.ru_stime
        cpu += used
        (WORK / name).mkdir(parents=True, exist_ok=True)
        (WORK / name / "wall_s.txt").write_text(f"{wall:.0f}")
        print(f"{name}: exit {child.returncode}, wall {wall:.0f} s, user+sys {used:.0f} s", flush=True)
        if child.returncode:
            failed.append(name)
    print(f"all: wall {time.perf_counter() - began:.0f} s, user+sys {cpu:.0f} s")
    print(_table(names))
    return 1 if failed or any(_counts(n)["not_equivalent"] for n in names) else 0


if __name__ == "__main__":
    sys.exit(main())
