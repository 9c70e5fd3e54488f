"""Mutation testing of the core modules: does a small wrong change make their tests fail?

A small AST mutator (no dependency: mutmut would copy the whole tree per run and pull in its
own packages). For one module at a time it makes every mutant below, writes it into a private
copy of the package, runs *that module's* tests against it (``pytest -x -q``), and counts the
mutant **killed** when the tests fail (or hang past the timeout) and **survived** when they
pass. Survivors are tests that are missing, or mutants that change nothing observable
(equivalent mutants): benchmarks/MUTATION.md says which is which.

Mutations (one per mutant):
  compare   <  <=  >  >=  ==  !=  is  is not  in  not in   -> its neighbour (< to <=, == to !=, ...)
  arith     +  -  *  /  //  %  **  (also in +=, -=, ...)    -> + to -, * to /, // to /, ...
  bool      and / or swapped; ``not x`` -> ``x``; True / False swapped
  number    an int or float constant n -> n + 1
  unary     -x -> x
  builtin   min <-> max, any <-> all
  return    ``return EXPR`` -> ``return None``
  delete    a call statement or an assignment to an item / attribute -> ``pass`` (a lost
            ``fsync``, ``append`` or ``out[mask] = ...``)
Not mutated: docstrings, strings and f-strings (message wording), type annotations.

Usage (from the repository root; niced, one module at a time, only its tests):
  PYTHONPATH=$PWD .venv/bin/python benchmarks/mutation.py metrics
  PYTHONPATH=$PWD .venv/bin/python benchmarks/mutation.py boxio --json /tmp/boxio.json
  PYTHONPATH=$PWD .venv/bin/python benchmarks/mutation.py drotrack_annotate/formats/otb.py -t tests/test_formats.py
Prints the score and every survivor (line, original -> mutant) as Markdown.
"""

from __future__ import annotations

import argparse
import ast
import copy
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

#: The core modules and the tests that own them (what a developer runs after touching one).
MODULES: dict[str, tuple[str, list[str]]] = {
    "metrics": ("drotrack_annotate/metrics.py", ["tests/test_metrics.py"]),
    "boxio": ("drotrack_annotate/boxio.py", ["tests/test_boxio.py"]),
    "review_queue": ("drotrack_annotate/review_queue.py", ["tests/test_queue.py"]),
    "journal": ("drotrack_annotate/store/journal.py", ["tests/test_journal.py", "tests/test_journal_durability.py"]),
    "formats.otb": ("drotrack_annotate/formats/otb.py", ["tests/test_formats.py"]),
    "formats.uav123": ("drotrack_annotate/formats/uav123.py", ["tests/test_formats.py"]),
    "formats.mot": ("drotrack_annotate/formats/mot.py", ["tests/test_formats.py"]),
    "formats.lasot": ("drotrack_annotate/formats/lasot.py", ["tests/test_formats.py"]),
    "formats.got10k": ("drotrack_annotate/formats/got10k.py", ["tests/test_formats.py"]),
    "formats.yolo": ("drotrack_annotate/formats/yolo.py", ["tests/test_formats.py"]),
    "formats.coco": ("drotrack_annotate/formats/coco.py", ["tests/test_formats.py"]),
    "formats.cvat": ("drotrack_annotate/formats/cvat.py", ["tests/test_formats.py"]),
}

_CMP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
        ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}
_BIN = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.FloorDiv: ast.Div,
        ast.Mod: ast.FloorDiv, ast.Pow: ast.Mult}
_BUILTIN = {"min": "max", "max": "min", "any": "all", "all": "any"}


@dataclass(frozen=True)
class Mutant:
    index: int  # position in the module's walk order (stable for one version of the file)
    line: int
    kind: str
    original: str  # the statement as written (unparsed), for the report
    mutated: str


@dataclass(frozen=True)
class Outcome:
    mutant: Mutant
    status: str  # "killed" | "survived" | "timeout" | "error"
    seconds: float


def _skipped_nodes(tree: ast.AST) -> set[int]:
    """ids of nodes not to mutate: docstrings, annotations, f-strings (and all below them)."""
    skip: set[int] = set()

    def mark(node: ast.AST | None) -> None:
        if node is not None:
            skip.update(id(n) for n in ast.walk(node))

    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                mark(body[0])
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            mark(node.returns)
            for a in (*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs, node.args.vararg, node.args.kwarg):
                if a is not None:
                    mark(a.annotation)
        if isinstance(node, ast.AnnAssign):
            mark(node.annotation)
        if isinstance(node, ast.JoinedStr):
            mark(node)
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            mark(node)
    return skip


def _edits(node: ast.AST) -> Iterator[tuple[str, object]]:
    """(kind, edit) pairs for one node; ``edit(node)`` mutates it in place."""
    if isinstance(node, ast.Compare):
        for k, op in enumerate(node.ops):
            if type(op) in _CMP:
                yield "compare", lambda n, k=k: n.ops.__setitem__(k, _CMP[type(n.ops[k])]())
    elif isinstance(node, (ast.BinOp, ast.AugAssign)) and type(node.op) in _BIN:
        yield "arith", lambda n: setattr(n, "op", _BIN[type(n.op)]())
    elif isinstance(node, ast.BoolOp):
        yield "bool", lambda n: setattr(n, "op", ast.Or() if isinstance(n.op, ast.And) else ast.And())
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.Not, ast.USub)):
        yield ("bool" if isinstance(node.op, ast.Not) else "unary"), "unwrap"
    elif isinstance(node, ast.Constant):
        v = node.value
        if isinstance(v, bool):
            yield "bool", lambda n: setattr(n, "value", not n.value)
        elif isinstance(v, (int, float)):
            yield "number", lambda n: setattr(n, "value", n.value + 1)
    elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _BUILTIN:
        yield "builtin", lambda n: setattr(n.func, "id", _BUILTIN[n.func.id])
    elif isinstance(node, ast.Return) and node.value is not None and not (
            isinstance(node.value, ast.Constant) and node.value.value is None):
        yield "return", lambda n: setattr(n, "value", ast.Constant(None))
    elif isinstance(node, ast.Expr) and isinstance(node.value, ast.Call):
        yield "delete", "pass"
    elif isinstance(node, (ast.Assign, ast.AugAssign)) and all(
            isinstance(t, (ast.Subscript, ast.Attribute)) for t in getattr(node, "targets", [getattr(node, "target", None)])):
        yield "delete", "pass"


class _Replace(ast.NodeTransformer):
    """Replaces one node (by id) with ``pass`` or with its operand."""

    def __init__(self, target: int, how: str) -> None:
        self.target, self.how = target, how

    def visit(self, node: ast.AST) -> ast.AST:  # type: ignore[override]
        if id(node) == self.target:
            return ast.Pass() if self.how == "pass" else node.operand  # type: ignore[attr-defined]
        return super().visit(node)


def _one_line(node: ast.AST | None) -> str:
    text = ast.unparse(node) if node is not None else "?"
    text = " ".join(text.split())
    return text if len(text) <= 160 else text[:157] + "..."


def mutants(source: str) -> Iterator[tuple[Mutant, str]]:
    """Every mutant of ``source``: (description, the mutated module's source)."""
    tree = ast.parse(source)
    skip = _skipped_nodes(tree)
    index = 0
    for pos, node in enumerate(ast.walk(tree)):
        if id(node) in skip:
            continue
        for kind, edit in _edits(node):
            new = copy.deepcopy(tree)
            twin = next(n for k, n in enumerate(ast.walk(new)) if k == pos)
            line = getattr(node, "lineno", 0)
            before = _one_line(node)
            if edit == "pass":
                new, after = _Replace(id(twin), edit).visit(new), "pass"
            elif edit == "unwrap":
                new, after = _Replace(id(twin), edit).visit(new), _one_line(twin.operand)  # type: ignore[attr-defined]
            else:
                edit(twin)  # type: ignore[operator]
                after = _one_line(twin)
            ast.fix_missing_locations(new)
            yield Mutant(index, line, kind, before, after), ast.unparse(new)
            index += 1


def _copy_tree(work: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "node_modules", ".hypothesis")
    for part in ("drotrack_annotate", "tests"):
        shutil.copytree(REPO / part, work / "repo" / part, ignore=ignore, symlinks=True)
    shutil.copy(REPO / "pyproject.toml", work / "repo" / "pyproject.toml")
    shared = REPO.parent / "shared"
    if shared.exists():
        (work / "shared").symlink_to(shared)  # the tests find ../shared beside the copy


#: Third-party modules imported once by the parent: every mutant's test run is a fork of it,
#: so it pays only for importing drotrack_annotate (never imported by the parent) and the
#: tests, not numpy / OpenCV / torch / pytest each time (seconds per mutant on a loaded box).
_PRELOAD = ("numpy", "cv2", "torch", "torchvision", "matplotlib", "mcap.reader", "mcap.writer", "click", "tqdm",
            "hypothesis", "pytest", "google.protobuf.message", "foxglove_schemas_protobuf", "viser", "PIL.Image")


def _preload() -> None:
    import importlib

    os.environ.setdefault("MPLBACKEND", "Agg")
    for name in _PRELOAD:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - not installed: the child imports what it needs
            pass


def _pytest(repo: Path, tests: list[str], timeout: float) -> tuple[str, float, str]:
    """Run ``tests`` on the copy in a forked child; (status, seconds, the output's tail)."""
    log_path = repo.parent / "pytest.log"
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:  # the child: the copy first on the path, its own output file
        code = 4
        try:
            fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            os.chdir(repo)
            sys.path[:] = [str(repo)] + [p for p in sys.path if p and Path(p).resolve() not in (REPO, REPO / "benchmarks")]
            os.environ["PYTHONPATH"] = str(repo)  # subprocesses of the tests (the CLI) use the copy too
            os.environ["PYTHONDONTWRITEBYTECODE"] = "1"
            os.environ.pop("DROTRACK_CI_NO_SKIP", None)
            sys.dont_write_bytecode = True
            import pytest

            code = int(pytest.main(["-x", "-q", "-p", "no:cacheprovider", "--timeout", str(int(timeout)), *tests]))
        except BaseException:  # noqa: BLE001 - whatever happens, the child must not return
            code = 4
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    end = t0 + timeout + 30
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() > end:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return "timeout", time.monotonic() - t0, ""
        time.sleep(0.05)
    dt = time.monotonic() - t0
    tail = log_path.read_text(errors="replace")[-3000:] if log_path.exists() else ""
    rc = os.waitstatus_to_exitcode(status)
    if rc == 0:
        return "survived", dt, tail
    if "Timeout" in tail:
        return "timeout", dt, tail
    if rc == 1:
        return "killed", dt, tail
    return ("killed" if rc in (2, 3) else "error"), dt, tail  # 2/3: an import-time crash is a kill


def run(module_path: str, tests: list[str], limit: int | None = None, only: list[int] | None = None) -> tuple[list[Outcome], float]:
    src_path = REPO / module_path
    source = src_path.read_text()
    with tempfile.TemporaryDirectory(prefix="mutation-") as tmp:
        work = Path(tmp)
        _copy_tree(work)
        repo = work / "repo"
        target = repo / module_path
        status, base, tail = _pytest(repo, tests, 900)
        if status != "survived":
            raise SystemExit(f"error: {tests} do not pass on the unmutated code ({status}); fix that first:\n{tail}")
        timeout = max(60.0, 5 * base)
        out: list[Outcome] = []
        for m, text in mutants(source):
            if only is not None and m.index not in only:
                continue
            if limit is not None and len(out) >= limit:
                break
            target.write_text(text)
            st, dt, _ = _pytest(repo, tests, timeout)
            out.append(Outcome(m, st, dt))
            print(f"  [{len(out)}] L{m.line} {m.kind:8s} {st:8s} {dt:5.1f}s  {m.mutated[:90]}", file=sys.stderr, flush=True)
        target.write_text(source)
        return out, base


def markdown(name: str, module_path: str, tests: list[str], outcomes: list[Outcome], base: float) -> str:
    killed = sum(o.status in ("killed", "timeout") for o in outcomes)
    errors = sum(o.status == "error" for o in outcomes)
    total = len(outcomes) - errors
    score = 100.0 * killed / total if total else float("nan")
    lines = [f"### {name} (`{module_path}`)", "",
             f"Tests: `{' '.join(tests)}` ({base:.1f} s unmutated). Mutants: {len(outcomes)}; "
             f"killed {killed} ({sum(o.status == 'timeout' for o in outcomes)} by timeout); "
             f"survived {total - killed}; errors {errors}. **Score {score:.1f} %**.", ""]
    surv = [o for o in outcomes if o.status == "survived"]
    if surv:
        lines += ["| # | line | kind | original | mutant |", "|---|---|---|---|---|"]
        for o in surv:
            m = o.mutant
            lines.append(f"| {m.index} | {m.line} | {m.kind} | `{m.original.replace('|', '¦')}` | `{m.mutated.replace('|', '¦')}` |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("module", help=f"one of {', '.join(MODULES)}, or a path under drotrack_annotate/ (with -t)")
    ap.add_argument("-t", "--tests", nargs="+", help="test files to run (default: the module's own)")
    ap.add_argument("--limit", type=int, help="stop after this many mutants (a quick look)")
    ap.add_argument("--only", type=int, nargs="+", help="only these mutant numbers (re-check survivors)")
    ap.add_argument("--list", action="store_true", help="list the mutants without running anything")
    ap.add_argument("--json", type=Path, help="also write every outcome to this file")
    a = ap.parse_args()
    if a.module in MODULES:
        path, tests = MODULES[a.module]
    else:
        path, tests = a.module, []
    tests = a.tests or tests
    if not tests:
        ap.error("give the module's tests with -t")
    if a.list:
        for m, _ in mutants((REPO / path).read_text()):
            print(f"{m.index:4d} L{m.line:<4d} {m.kind:8s} {m.original}  ->  {m.mutated}")
        return
    os.nice(10)  # a shared machine: never compete with interactive work
    _preload()
    # A kill (SIGTERM) still removes the private copy and restores nothing half-written.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    outcomes, base = run(path, tests, a.limit, a.only)
    if a.json:
        a.json.write_text(json.dumps({"module": path, "tests": tests, "baseline_s": base,
                                      "outcomes": [{**asdict(o.mutant), "status": o.status, "seconds": o.seconds} for o in outcomes]}, indent=1))
    print(markdown(a.module, path, tests, outcomes, base))


if __name__ == "__main__":
    main()
