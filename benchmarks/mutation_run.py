"""Mutation run over the statistics modules: which small bugs does a test selection miss?

A small hand-written AST mutator (no dependency beyond the test extra). Each mutant changes one
thing inside a function of a target module: an arithmetic operator (``+ -``, ``* /``, ``** *``),
a comparison (``< <=``, ``== !=``, ...), ``and``/``or``, a dropped unary minus or ``not``, an
integer ``n -> n + 1`` or a float ``x -> 1.1 x`` (a 10 % error; ``0.0 -> 1.0``). Error messages
(f-strings, ``raise``) are not mutated. The module is rewritten with ``ast.unparse`` and the test
selection is run on it with ``-x`` in a forked child (numpy, scipy, pinocchio and pytest are
imported once by the parent), with a timeout; a mutant the tests pass is a *survivor*.

Run it in a scratch git worktree, never in the shared work tree (other people edit there)::

    python benchmarks/mutation_run.py                  # makes /tmp/delta-pin-mutation-<pid>
    python benchmarks/mutation_run.py --worktree /tmp/mutwt --tests tests/test_statistics.py
    python benchmarks/mutation_run.py --tests tests/test_identification.py --new-tests tests/test_statistics.py

With ``--new-tests`` the new tests run after the others (``-x``): a mutant that only they kill
counts as a survivor *before* them, so one run gives the surviving count before and after.

The worktree is a detached checkout of HEAD made (and removed) by the script unless
``--worktree`` names an existing one. The script prints every survivor, then the counts.
"""

from __future__ import annotations

import argparse
import ast
import copy
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: Module -> functions to mutate (a regular expression on ``Class.function`` names).
DEFAULT_TARGETS = {
    "identification/fit/least_squares.py": r"^(fit|_alias_report|_statistics|_covariance.*|_weights.*)$",
    "identification/delta4/plane_stage.py": (
        r"^(_weights|group_plane_readings|PlaneStage\.(__init__|evaluate|noise_std|spread_chi_square))$"
    ),
    "identification/delta4/noise_models.py": r"^NoiseModel\.(std|sample)$",
    "identification/measurements/measurement.py": r"^Measurement\.(sigma|noise_stated)$",
}
#: Tests that read these statistics directly (fast: seconds).
DEFAULT_TESTS = ("tests/test_statistics.py",)

_BINOP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.Pow: ast.Mult,
          ast.FloorDiv: ast.Div, ast.Mod: ast.Mult, ast.MatMult: None}
_CMPOP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
          ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}
_SYMBOL = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**", ast.FloorDiv: "//",
           ast.Mod: "%", ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==",
           ast.NotEq: "!=", ast.Is: "is", ast.IsNot: "is not", ast.In: "in", ast.NotIn: "not in",
           ast.And: "and", ast.Or: "or"}


@dataclass(frozen=True)
class Mutant:
    """One change: the module, the index of the candidate node, and where and what it is."""

    module: str
    index: int
    line: int
    function: str
    description: str


#: Calls that start the part of a function worth mutating (what comes after them).
SOLVER_CALLS = ("least_squares",)


def _calls(statement: ast.stmt, names: tuple[str, ...]) -> bool:
    return any(
        isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", None)) in names
        for node in ast.walk(statement)
    )


class _Mutator(ast.NodeTransformer):
    """Counts mutation candidates in the selected functions; applies candidate ``target``."""

    def __init__(self, functions: re.Pattern, target: int = -1) -> None:
        self.functions = functions
        self.target = target
        self.found: list[tuple[int, str, str]] = []
        self._scope: list[str] = []
        self._active = 0

    # -- scopes
    def _scoped(self, node, name):
        self._scope.append(name)
        qualified = ".".join(self._scope)
        selected = isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and self.functions.search(qualified)
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            # not the decorators or annotations; in a function that calls the solver, only what
            # follows the call (the statistics): the set-up before it is the solver's
            body = list(node.body)
            first = next((i for i, stmt in enumerate(body) if _calls(stmt, SOLVER_CALLS)), -1) + 1 if selected else 0
            node.body = [self.visit(stmt) for stmt in body[:first]]
            self._active += bool(selected)
            node.body += [self.visit(stmt) for stmt in body[first:]]
        else:
            self._active += bool(selected)
            self.generic_visit(node)
        self._active -= bool(selected)
        self._scope.pop()
        return node

    def visit_ClassDef(self, node):
        return self._scoped(node, node.name)

    def visit_FunctionDef(self, node):
        return self._scoped(node, node.name)

    visit_AsyncFunctionDef = visit_FunctionDef

    # -- never mutated: messages
    def visit_JoinedStr(self, node):
        return node

    def visit_Raise(self, node):
        return node

    # -- candidates
    def _candidate(self, node, description) -> bool:
        """Record a candidate; True if it is the one to apply."""
        index = len(self.found)
        self.found.append((getattr(node, "lineno", 0), ".".join(self._scope), description))
        return index == self.target

    def visit_BinOp(self, node):
        self.generic_visit(node)
        new = _BINOP.get(type(node.op))
        if self._active and new is not None:
            if self._candidate(node, f"{_SYMBOL[type(node.op)]} -> {_SYMBOL[new]}"):
                node.op = new()
        return node

    def visit_AugAssign(self, node):
        self.generic_visit(node)
        new = _BINOP.get(type(node.op))
        if self._active and new is not None:
            if self._candidate(node, f"{_SYMBOL[type(node.op)]}= -> {_SYMBOL[new]}="):
                node.op = new()
        return node

    def visit_Compare(self, node):
        self.generic_visit(node)
        if self._active and len(node.ops) == 1 and type(node.ops[0]) in _CMPOP:
            old = type(node.ops[0])
            if self._candidate(node, f"{_SYMBOL[old]} -> {_SYMBOL[_CMPOP[old]]}"):
                node.ops = [_CMPOP[old]()]
        return node

    def visit_BoolOp(self, node):
        self.generic_visit(node)
        if self._active:
            new = ast.Or if isinstance(node.op, ast.And) else ast.And
            if self._candidate(node, f"{_SYMBOL[type(node.op)]} -> {_SYMBOL[new]}"):
                node.op = new()
        return node

    def visit_UnaryOp(self, node):
        self.generic_visit(node)
        if self._active and isinstance(node.op, (ast.USub, ast.Not)):
            if self._candidate(node, "drop unary " + ("-" if isinstance(node.op, ast.USub) else "not")):
                return node.operand
        return node

    def visit_Constant(self, node):
        value = node.value
        if self._active and isinstance(value, (int, float)) and not isinstance(value, bool):
            if isinstance(value, int):
                new, text = value + 1, f"{value} -> {value + 1}"
            elif value == 0.0:
                new, text = 1.0, "0.0 -> 1.0"
            else:
                new, text = value * 1.1, f"{value!r} -> 1.1 * {value!r}"
            if self._candidate(node, text):
                return ast.copy_location(ast.Constant(new), node)
        return node


def mutants_of(module: str, source: str, functions: str) -> list[Mutant]:
    """Every candidate change of ``module`` within the functions matching ``functions``."""
    mutator = _Mutator(re.compile(functions))
    mutator.visit(ast.parse(source))
    return [Mutant(module, i, line, function, text) for i, (line, function, text) in enumerate(mutator.found)]


def mutated_source(source: str, mutant: Mutant, functions: str) -> str:
    """The module's source with one candidate applied."""
    mutator = _Mutator(re.compile(functions), mutant.index)
    tree = mutator.visit(copy.deepcopy(ast.parse(source)))
    return ast.unparse(ast.fix_missing_locations(tree)) + "\n"


class _FirstFailure:
    """A pytest plugin that writes the node id of the first failing test to a file."""

    def __init__(self, path: str) -> None:
        self.path = path

    def pytest_runtest_logreport(self, report) -> None:
        if report.failed and not os.path.exists(self.path):
            Path(self.path).write_text(report.nodeid)

    def pytest_collectreport(self, report) -> None:
        if report.failed and not os.path.exists(self.path):
            Path(self.path).write_text(f"collection of {report.nodeid}")


def _run_tests(worktree: Path, tests: list[str], timeout: float, markers: str = "not slow") -> tuple[str, str]:
    """('passed' | 'failed' | 'timeout', first failing test) for the selection, in a forked child."""
    record = tempfile.mktemp(prefix="mutation-first-failure-")
    pid = os.fork()
    if pid == 0:  # child: the project is imported fresh from the worktree
        try:
            os.chdir(worktree)
            sys.path.insert(0, str(worktree))
            sys.path.insert(0, str(worktree / "tests"))
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            import pytest

            code = pytest.main(["-x", "-q", "-p", "no:cacheprovider", "-m", markers, *tests],
                               plugins=[_FirstFailure(record)])
        except BaseException:  # noqa: BLE001 - any crash of the child is a failed run
            code = 3
        os._exit(int(code))
    deadline = time.monotonic() + timeout
    finished = False
    try:
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                finished = True
                first = Path(record).read_text() if os.path.exists(record) else ""
                return ("passed" if os.waitstatus_to_exitcode(status) == 0 else "failed"), first
            if time.monotonic() > deadline:
                return "timeout", ""
            time.sleep(0.05)
    finally:
        if not finished:  # timed out, or the run itself was interrupted: no child outlives it
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        if os.path.exists(record):
            os.unlink(record)


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=REPO, check=True, capture_output=True, text=True).stdout


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worktree", type=Path, help="an existing scratch worktree (default: make one of HEAD)")
    parser.add_argument("--tests", nargs="+", default=list(DEFAULT_TESTS), help="test selection (paths, -k ...)")
    parser.add_argument("--module", nargs="+", help="modules to mutate (default: the statistics modules)")
    parser.add_argument("--new-tests", nargs="*", default=[],
                        help="tests run after --tests; a mutant only they kill is counted apart (before/after)")
    parser.add_argument("--shard", default="0/1", help="i/k: run every k-th mutant from the i-th")
    parser.add_argument("--markers", default="not slow", help="pytest -m expression (default: not slow)")
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds per mutant")
    parser.add_argument("--limit", type=int, default=0, help="at most this many mutants per module (0: all)")
    parser.add_argument("--list", action="store_true", help="only list the mutants")
    args = parser.parse_args(argv)

    # a terminated run still restores the mutated module (the finally blocks run)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.dont_write_bytecode = True  # never a stale .pyc of a mutant
    made = None
    worktree = args.worktree
    if worktree is None:
        made = worktree = Path(tempfile.gettempdir()) / f"delta-pin-mutation-{os.getpid()}"
        _git("worktree", "add", "--detach", str(worktree), "HEAD")
    worktree = worktree.resolve()
    if worktree == REPO:
        parser.error("refusing to mutate the shared work tree; give a scratch worktree")
    targets = {m: DEFAULT_TARGETS.get(m, ".") for m in (args.module or DEFAULT_TARGETS)}
    try:
        import numpy  # noqa: F401 - imported once, before the forks
        import pinocchio  # noqa: F401
        import pytest  # noqa: F401
        import scipy.optimize  # noqa: F401

        all_mutants = []
        for module, functions in targets.items():
            source = (worktree / module).read_text()
            found = mutants_of(module, source, functions)
            all_mutants += found[: args.limit] if args.limit else found
        shard, shards = map(int, args.shard.split("/"))
        all_mutants = all_mutants[shard::shards]
        selection = [*args.tests, *args.new_tests]
        print(f"{len(all_mutants)} mutants in {', '.join(targets)} (shard {args.shard}); tests: "
              f"{' '.join(args.tests)}; new tests: {' '.join(args.new_tests) or '-'}", flush=True)
        if args.list:
            for m in all_mutants:
                print(f"  {m.module}:{m.line} {m.function}: {m.description}")
            return 0
        if _run_tests(worktree, selection, args.timeout * 3, args.markers)[0] != "passed":
            print("the test selection fails on the unmutated code; fix that first", file=sys.stderr)
            return 2
        start = time.perf_counter()
        outcome: dict[str, list[Mutant]] = {"failed": [], "passed": [], "timeout": [], "new": []}
        new_files = {t.split("::")[0] for t in args.new_tests}
        for done, mutant in enumerate(all_mutants, 1):
            if done % 20 == 0:
                print(f"... {done} / {len(all_mutants)}, {len(outcome['passed'])} survived so far", flush=True)
            path = worktree / mutant.module
            original = path.read_text()
            try:
                path.write_text(mutated_source(original, mutant, targets[mutant.module]))
                result, first = _run_tests(worktree, selection, args.timeout, args.markers)
            finally:
                path.write_text(original)
            where = f"{mutant.module}:{mutant.line} {mutant.function}: {mutant.description}"
            if result == "failed" and first.split("::")[0] in new_files:
                outcome["new"].append(mutant)
                print(f"KILLED ONLY BY THE NEW TESTS {where} ({first})", flush=True)
            else:
                outcome[result].append(mutant)
            if result == "passed":
                print(f"SURVIVED {where}", flush=True)
        elapsed = time.perf_counter() - start
        print(f"{len(all_mutants)} mutants: {len(outcome['failed'])} killed by --tests, {len(outcome['new'])} "
              f"killed only by --new-tests, {len(outcome['timeout'])} timed out, {len(outcome['passed'])} survived "
              f"({elapsed:.0f} s)")
        if args.new_tests:
            print(f"survivors without the new tests: {len(outcome['passed']) + len(outcome['new'])}; "
                  f"with them: {len(outcome['passed'])}")
        return 0
    finally:
        if made is not None:
            _git("worktree", "remove", "--force", str(made))


if __name__ == "__main__":
    sys.exit(main())
