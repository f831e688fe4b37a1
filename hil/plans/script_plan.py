"""Plans as Python scripts: what checking one means, and loading one to run it.

A script plan is a ``.py`` file defining ``def run(bench)`` at its top level (the runner
calls it with its bench API object, :mod:`hil.api`) and optionally ``NAME`` and
``DESCRIPTION`` strings.

**Checking a script** (``hil plan check``, and the first step of ``hil run``) never
executes any of it, so it cannot open a device, write a file or take time. It means
(:data:`SCRIPT_CHECKS`): the file is parsed and compiled; ``run`` is defined with ``def``
at the top level as a plain function of one argument; ``NAME`` and ``DESCRIPTION`` are
valid where they are literals; every package it imports is installed (found, not
imported); and every call of the bench API with literal arguments (``bench.wait(1e9)``,
``bench.stroke("extend", nz=12)``...) is checked against the plan ranges, and then
against the bench (:mod:`hil.bench.feasibility`). What the script computes when it runs
is checked then, by the same bench API, before it reaches a device.

**Loading a script to run it** checks it as above, then executes the module body in a
module of its own; ``sys.path`` is not changed, so a script imports installed packages
(``hil``, ``drivers``...) but not its neighbours.
"""

from __future__ import annotations

import ast
import importlib.util
import inspect
import itertools
import re
import sys
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.ranges import check_number, quoted, type_name
from hil.plans.rules import DIRECTIONS, NAME_RE, RANGES, PlanError

SCRIPT_CHECKS = (
    "parsed and compiled, never executed (no device is opened, no module code runs)",
    "run(bench) defined with def at the top level: a plain function of one argument",
    "NAME and DESCRIPTION, where they are literals",
    "every imported package is installed (found, not imported)",
    "every bench.supply/stroke/wait/ambient call with literal arguments, against the plan ranges "
    "and this bench",
)
# The bench API's calls a check reads (hil.bench.session.BenchSession): positional
# parameters in order, and the plan range of each numeric parameter.
POSITIONAL = {"wait": ("seconds",), "stroke": ("direction", "nz"),
              "supply": ("vdc", "current_limit_a", "settle_s"), "ambient": ("ambient_c",)}
RANGE_OF = {"seconds": "wait_s", "nz": "nz", "timeout_s": "stroke_timeout_s", "vdc": "vdc",
            "current_limit_a": "current_limit_a", "settle_s": "settle_s",
            "ambient_c": "ambient_c"}


@dataclass(frozen=True)
class BenchCall:
    """A call of the bench API found in the script without running it: its ``line``,
    ``method`` ("supply", "stroke", "wait" or "ambient") and the values of its literal arguments by
    parameter name (e.g. {"direction": "extend", "nz": 1.0})."""

    line: int
    method: str
    args: dict[str, Any]


@dataclass(frozen=True)
class ScriptOutline:
    """What checking a script found: ``name`` (NAME, or the file's stem), ``description``,
    the literal bench ``calls``, and ``computed``: NAME/DESCRIPTION set by an expression
    that only running the script evaluates."""

    name: str
    description: str
    source: Path
    text: str
    calls: tuple[BenchCall, ...]
    computed: tuple[str, ...] = ()


@dataclass(frozen=True)
class ScriptPlan:
    """A validated Python plan: ``run(bench)`` does the whole plan through the bench API.
    ``text`` is the source exactly as executed; ``calls`` its literal bench calls."""

    name: str
    description: str
    source: Path
    text: str
    run: Callable[[Any], None]
    calls: tuple[BenchCall, ...] = ()
    faults: tuple = ()  # hil.plans.safety.Fault: simulated faults (set by a caller; a
    # script declares none of its own)
    interlocks: tuple = ()  # hil.plans.safety.InterlockSetting


def _fail(source: str, msg: str) -> PlanError:
    return PlanError(f"{source}: {msg}")


def _nested_free(node: ast.AST) -> Iterator[ast.AST]:
    """The nodes of a function's body, not descending into nested functions/classes."""
    todo = list(ast.iter_child_nodes(node))
    while todo:
        n = todo.pop()
        yield n
        if not isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda |
                          ast.ClassDef):
            todo.extend(ast.iter_child_nodes(n))


def _binds(stmt: ast.stmt, name: str) -> bool:
    if isinstance(stmt, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
        return stmt.name == name
    if isinstance(stmt, ast.Import | ast.ImportFrom):
        return any((a.asname or a.name.split(".")[0]) == name for a in stmt.names)
    targets = (stmt.targets if isinstance(stmt, ast.Assign) else
               [stmt.target] if isinstance(stmt, ast.AnnAssign | ast.AugAssign) else [])
    return any(isinstance(n, ast.Name) and n.id == name for t in targets for n in ast.walk(t))


def _parse(source: str, path: Path, text: str) -> ast.Module:
    try:
        tree = ast.parse(text, filename=str(path))
        compile(tree, str(path), "exec")  # what only the compiler checks ('return' outside)
    except SyntaxError as exc:
        raise _fail(source, f"not valid Python: line {exc.lineno}: SyntaxError: {exc.msg}"
                    ) from None
    except (ValueError, RecursionError, MemoryError) as exc:  # NUL bytes, deep nesting
        raise _fail(source, f"not valid Python: {type(exc).__name__}: {exc}") from None
    return tree


def _run_def(source: str, tree: ast.Module) -> ast.FunctionDef:
    """The top-level ``def run`` (the last binding of ``run`` must be one)."""
    binding = next((s for s in reversed(tree.body) if _binds(s, "run")), None)
    if binding is None:
        nested = any(isinstance(n, ast.FunctionDef) and n.name == "run"
                     for s in tree.body for n in ast.walk(s))
        raise _fail(source, "plan script defines no run(bench) function" + (
            " at its top level (a run defined inside a block is defined only if that "
            "block runs, which a check cannot know)" if nested else ""))
    if isinstance(binding, ast.AsyncFunctionDef):
        raise _fail(source, "run must be a plain function: the runner calls run(bench) and "
                    "expects it to do the whole plan before returning (no async, no yield)")
    if not isinstance(binding, ast.FunctionDef):
        value = getattr(binding, "value", None)
        what = (f"{type_name(value.value)} {quoted(value.value)}"
                if isinstance(value, ast.Constant) else
                {ast.ClassDef: "a class", ast.Import: "an import", ast.ImportFrom: "an import"}
                .get(type(binding), "an expression"))
        raise _fail(source, f"run must be a function run(bench) defined with def at the top "
                    f"level; line {binding.lineno} binds it to {what}")
    if any(isinstance(n, ast.Yield | ast.YieldFrom) for n in _nested_free(binding)):
        raise _fail(source, "run must be a plain function: the runner calls run(bench) and "
                    "expects it to do the whole plan before returning (no async, no yield)")
    a = binding.args
    positional = a.posonlyargs + a.args
    required_kw = [k.arg for k, d in zip(a.kwonlyargs, a.kw_defaults, strict=True) if d is None]
    if (len(positional) - len(a.defaults) > 1 or not (positional or a.vararg)
            or required_kw):
        raise _fail(source, f"run must take exactly one argument (the bench); it is "
                    f"run({ast.unparse(a)})")
    return binding


def _literal_text(source: str, tree: ast.Module, name: str) -> str | None | bool:
    """A top-level ``NAME = "..."``: its string; None when not assigned; False when set
    by an expression only running the script evaluates."""
    stmt = next((s for s in reversed(tree.body) if _binds(s, name)), None)
    if stmt is None:
        return None
    value = getattr(stmt, "value", None)
    if isinstance(stmt, ast.Assign) and isinstance(value, ast.Constant):
        if name == "NAME" and not (isinstance(value.value, str)
                                   and NAME_RE.fullmatch(value.value)):
            raise _fail(source, f"NAME = {quoted(value.value)} is not a valid name; use 1-64 "
                        "letters, digits, '_', '-' or '.', starting with a letter or digit")
        if not isinstance(value.value, str):
            raise _fail(source, f"{name} must be a string, got {type_name(value.value)} "
                        f"{quoted(value.value)}")
        return value.value
    return False


def _imports(source: str, tree: ast.Module) -> None:
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            raise _fail(source, f"line {node.lineno}: a relative import; a plan script is "
                        "loaded as a module of its own and cannot import its neighbours")
        names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                 [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
        for full in names:
            top = full.split(".")[0]
            try:
                found = importlib.util.find_spec(top) is not None
            except (ImportError, ValueError):
                found = False
            if not found:
                raise _fail(source, f"line {node.lineno}: import {full}: ModuleNotFoundError: "
                            f"no module named {top!r} is installed")


def _calls(source: str, text: str, tree: ast.Module, bench: str) -> tuple[BenchCall, ...]:
    """Every ``bench.<method>(...)`` call, its literal arguments checked (PlanError)."""
    out = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id in (bench, "bench")
                and node.func.attr in POSITIONAL):
            continue
        method = node.func.attr
        given = dict(zip(POSITIONAL[method], node.args, strict=False))
        given.update({k.arg: k.value for k in node.keywords if k.arg})
        snippet = (ast.get_source_segment(text, node) or f"bench.{method}(...)")
        snippet = snippet if len(snippet) <= 60 else snippet[:57] + "..."
        where = f"{source}: line {node.lineno}: {snippet}"
        args: dict[str, Any] = {}
        for param, expr in given.items():
            try:
                value = ast.literal_eval(expr)
            except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
                continue  # computed: checked by the bench API when the script runs
            if param == "direction":
                if value not in DIRECTIONS:
                    raise PlanError(f"{where}: direction = {quoted(value)} is not a "
                                    f"direction; allowed {' or '.join(map(repr, DIRECTIONS))}")
            elif param in RANGE_OF:
                value = check_number(value, RANGES[RANGE_OF[param]], where=f"{where}: {param}",
                                     key=RANGE_OF[param], error=PlanError)
            args[param] = value
        out.append(BenchCall(node.lineno, method, args))
    return tuple(sorted(out, key=lambda c: c.line))


def check_script(source: str, path: Path, text: str) -> ScriptOutline:
    """Check a script plan without executing any of it (see the module docstring);
    PlanError naming the file, the line or name, and the reason."""
    tree = _parse(source, path, text)
    run = _run_def(source, tree)
    _imports(source, tree)
    name, description = _literal_text(source, tree, "NAME"), _literal_text(
        source, tree, "DESCRIPTION")
    bench = (run.args.posonlyargs + run.args.args)[0].arg if (
        run.args.posonlyargs + run.args.args) else "bench"
    return ScriptOutline(name if isinstance(name, str) else path.stem,
                         description if isinstance(description, str) else "", path, text,
                         _calls(source, text, tree, bench),
                         tuple(k for k, v in (("NAME", name), ("DESCRIPTION", description))
                               if v is False))


_script_ids = itertools.count(1)


def _exception_line(exc: BaseException, path: str) -> str:
    """``line N: Type: message`` for an exception raised while executing ``path``."""
    last = traceback.format_exception_only(type(exc), exc)[-1].strip()
    lineno = getattr(exc, "lineno", None) if isinstance(exc, SyntaxError) else None
    for frame in traceback.extract_tb(exc.__traceback__):
        if frame.filename == path:
            lineno = frame.lineno  # the deepest line of the script itself
    return f"line {lineno}: {last}" if lineno else last


def load_script(source: str, path: Path, text: str) -> ScriptPlan:
    """Check the script (:func:`check_script`), then execute its module body to get
    ``run``; PlanError (never anything else) on any fault."""
    outline = check_script(source, path, text)
    stem = re.sub(r"\W", "_", path.stem)
    modname = f"_hil_plan_script_{next(_script_ids)}_{stem}"  # unique: no clash, no reuse
    spec = importlib.util.spec_from_file_location(modname, path)
    if spec is None:
        raise _fail(source, "cannot be imported as a Python module")
    module = importlib.util.module_from_spec(spec)
    # Compile the text we read (not the file again) so the logged text is what ran.
    # The module sits in sys.modules only while its body runs (dataclasses and pickling
    # inside the body look it up there), then is removed: loading leaves nothing behind.
    sys.modules[modname] = module
    try:
        exec(compile(text, str(path), "exec"), module.__dict__)
    except (Exception, SystemExit) as exc:
        raise _fail(source, f"plan script failed to import: {_exception_line(exc, str(path))}"
                    ) from None
    finally:
        sys.modules.pop(modname, None)

    run = module.__dict__.get("run")
    if run is None:
        raise _fail(source, "plan script defines no run(bench) function")
    if not callable(run):
        raise _fail(source, f"run must be a function run(bench), got {type_name(run)} "
                    f"{quoted(run)}")
    if inspect.iscoroutinefunction(run) or inspect.isgeneratorfunction(run):
        raise _fail(source, "run must be a plain function: the runner calls run(bench) and "
                    "expects it to do the whole plan before returning (no async, no yield)")
    try:
        inspect.signature(run).bind(object())
    except TypeError:
        raise _fail(source, f"run must take exactly one argument (the bench); it is "
                    f"run{inspect.signature(run)}") from None
    except ValueError:  # no signature available (a C callable): trust it
        pass
    name = module.__dict__.get("NAME", path.stem)
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise _fail(source, f"NAME = {quoted(name)} is not a valid name; use 1-64 letters, "
                    "digits, '_', '-' or '.', starting with a letter or digit")
    description = module.__dict__.get("DESCRIPTION", "")
    if not isinstance(description, str):
        raise _fail(source, f"DESCRIPTION must be a string, got {type_name(description)} "
                    f"{quoted(description)}")
    return ScriptPlan(name, description, path, text, run, outline.calls)
