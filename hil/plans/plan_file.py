"""Test plans as data: cases, strokes and their declared pass/fail criteria.

A plan says *what* to run and how to judge it; the runner (:mod:`hil.bench.session`) is the
engine that runs it, as in Bluesky, and each stroke carries its limits beside it, as an
OpenHTF phase carries its measurements. The measurement vocabulary, :class:`Limit` and
:class:`Judgement` live in :mod:`hil.plans.criteria` and are re-exported here.

A plan file is either TOML data (``*.toml``) or a Python script (``*.py``).

TOML plan format::

    [plan]
    name = "six-case"            # required; letters, digits, "_", "-", "." (log names)
    description = "..."          # optional
    settle_s = 0.5               # optional (default 0.5): wait after the supply reaches
                                 # CV before each stroke [s], 0..60

    [defaults]                   # optional; every key may also be set per case
    current_limit_a = 30.0       # supply ISET [A], 0 < I <= 50
    stroke_timeout_s = 40.0      # a stroke not at its end stop by then is stopped [s],
                                 # 0 < t <= 600
    strokes = ["extend", "retract"]   # the default: one extension, then one retraction
    ambient_c = 20.0             # ambient temperature [degC], -40..70 (default 20, the
                                 # lab); another one is a climatic chamber's soak

    [defaults.criteria]          # limits for every stroke of every case
    completed = { equals = 1 }
    force_tracking_rms_pct = { max = 3.0 }

    [[case]]                     # one table per case, run in file order
    name = "nominal"             # required, unique
    nz = 1.0                     # required: vertical load factor, 0 < Nz <= 10
    vdc = 28.0                   # required: supply voltage [V], 0 < V <= 60 (HP 6032A)
    current_limit_a = 30.0       # required here unless given in [defaults]
    stroke_timeout_s = 40.0      # required here unless given in [defaults]
    strokes = ["extend"]         # optional: overrides [defaults].strokes
    ambient_c = -20.0            # optional: overrides [defaults].ambient_c
    [case.criteria]              # merged over [defaults.criteria], case wins per key
    stroke_time_s = { max = 9.0 }
    stroke_mm = { min = 230, max = 236 }
    peak_phase_current_arms = [  # a list: one limit per direction of stroke
        { max = 12.0, direction = "extend" },
        { max = 8.0, direction = "retract" },
    ]

A limit is ``{ min = .. }``, ``{ max = .. }``, ``{ min = .., max = .. }`` (bounds
inclusive) or ``{ equals = .. }`` (sugar for min = max), with an optional
``direction = "extend" | "retract"`` restricting it to strokes of that direction. The
key is a measurement name of :data:`MEASUREMENTS`. A case's entry for a measurement
replaces the default entry for it as a whole (a list included).

Optional safety tables (:mod:`hil.plans.safety`): ``[[fault]]`` (a simulated fault at an
exact run time) and ``[interlocks.<name>]`` (the bench's interlocks, only made stricter).

Script plan format: a ``.py`` file defining ``def run(bench) -> None`` (called by the
runner with its bench API object) and optionally ``NAME`` and ``DESCRIPTION`` strings;
:mod:`hil.plans.script_plan` says what checking one means (it is never executed by a
check) and how one is loaded to run.

Every problem with a plan file is a :class:`PlanError` naming the file, the key path
(e.g. ``[[case]] #3 "critical-low".vdc``), the bad value and what is allowed.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.file_kinds import wrong_kind
from drivers.ranges import Range, check_number, key_text, quoted, type_name
from hil.plans.criteria import MEASUREMENTS, Judgement, Limit, Measurement, judge_all
from hil.plans.rules import DIRECTIONS, MEANINGS, NAME_RE, RANGES, PlanError, check_range
from hil.plans.safety import Fault, InterlockSetting, parse_faults, parse_interlocks
from hil.plans.script_plan import (
    SCRIPT_CHECKS,
    ScriptOutline,
    ScriptPlan,
    check_script,
    load_script,
)

# Re-exported: the names a plan's reader needs, from the modules that define them.
__all__ = ["MEASUREMENTS", "DIRECTIONS", "MEANINGS", "NAME_RE", "RANGES", "Case", "Judgement",
           "Limit", "Measurement", "Plan", "PlanError", "ScriptOutline", "ScriptPlan", "Stroke",
           "check_plan", "check_range", "inspect_plan", "load_plan", "plan_report"]

DEFAULT_SETTLE_S = 0.5  # s: long enough for the 6032A's CV loop to settle on the bus


@dataclass(frozen=True)
class Stroke:
    """One move of a case: ``direction`` is ``"extend"`` (gear down) or ``"retract"``;
    ``timeout_s`` [s] from the move command; ``limits`` judge it (already filtered to
    this direction)."""

    direction: str
    timeout_s: float
    limits: tuple[Limit, ...]

    def judge(self, values: Mapping[str, float]) -> tuple[Judgement, ...]:
        """Judge the stroke's measured ``values`` (name -> value; missing = fail)."""
        return judge_all(self.limits, values)


@dataclass(frozen=True)
class Case:
    """One operating condition: load factor ``nz`` (x F_1g), supply ``vdc`` [V] and its
    current limit ``current_limit_a`` [A], the ambient temperature ``ambient_c`` [degC]
    (None: not stated, the lab's 20 C), and the strokes run at it in order."""

    name: str
    nz: float
    vdc: float
    current_limit_a: float
    strokes: tuple[Stroke, ...]
    ambient_c: float | None = None


@dataclass(frozen=True)
class Plan:
    """A validated TOML plan. ``text`` is the file exactly as parsed (for the run log);
    ``settle_s`` [s] is the wait after the supply reaches CV before each stroke."""

    name: str
    description: str
    source: Path
    text: str
    cases: tuple[Case, ...]
    settle_s: float
    faults: tuple[Fault, ...] = ()  # [[fault]]: simulated faults (hil.plans.safety)
    interlocks: tuple[InterlockSetting, ...] = ()  # [interlocks.<name>]: refinements

    @property
    def n_strokes(self) -> int:
        return sum(len(c.strokes) for c in self.cases)

    def case(self, name: str) -> Case:
        for c in self.cases:
            if c.name == name:
                return c
        raise KeyError(f"plan {self.name!r} has no case {name!r}; cases: "
                       f"{', '.join(c.name for c in self.cases)}")


_TOP_KEYS = ("plan", "defaults", "case", "fault", "interlocks")
_PLAN_KEYS = ("name", "description", "settle_s")
_DEFAULT_KEYS = ("current_limit_a", "stroke_timeout_s", "strokes", "ambient_c", "criteria")
_CASE_KEYS = ("name", "nz", "vdc", "current_limit_a", "stroke_timeout_s", "strokes",
              "ambient_c", "criteria")
ANY_NUMBER = Range(-math.inf, math.inf)  # a criterion's bound: any finite number
_LIMIT_KEYS = ("min", "max", "equals", "direction")


class _Reader:
    """Validation helpers bound to one file, so every message starts with its name."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, msg: str) -> PlanError:
        return PlanError(f"{self.source}: {msg}")

    def table(self, where: str, value: Any) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(f"{where} must be a table, got {type_name(value)} {quoted(value)}")
        return value

    def known(self, where: str, table: dict[str, Any], keys: tuple[str, ...]) -> None:
        """Refuse a key not in ``keys`` (``where`` = "" for the top level)."""
        for key in table:
            if key not in keys:
                what = (f"key {where}.{key_text(key)}" if where else
                        f"top-level key {key_text(key)}")
                raise self.fail(f"unknown {what}; known keys: {', '.join(keys)}")

    def number(self, where: str, value: Any) -> float:
        """Any finite number (a criterion's bound)."""
        return check_number(value, ANY_NUMBER, where=f"{self.source}: {where}",
                            key=where.rsplit(".", 1)[-1], error=PlanError)

    def ranged(self, where: str, key: str, value: Any) -> float:
        return check_number(value, RANGES[key], where=f"{self.source}: {where}", key=key,
                            error=PlanError)

    def name(self, where: str, value: Any) -> str:
        if not isinstance(value, str) or not NAME_RE.fullmatch(value):
            raise self.fail(f"{where} = {quoted(value)} is not a valid name; use 1-64 letters, "
                            "digits, '_', '-' or '.', starting with a letter or digit")
        return value

    def text(self, where: str, value: Any) -> str:
        if not isinstance(value, str):
            raise self.fail(f"{where} must be a string, got {type_name(value)} {quoted(value)}")
        return value

    def directions(self, where: str, value: Any) -> tuple[str, ...]:
        allowed = " or ".join(map(repr, DIRECTIONS))
        if not isinstance(value, list) or not value:
            raise self.fail(f"{where} must be a non-empty array of {allowed}, got "
                            f"{type_name(value)} {quoted(value)}")
        for i, d in enumerate(value):
            if d not in DIRECTIONS:
                raise self.fail(f"{where}[{i}] = {d!r} is not a direction; allowed {allowed}")
        return tuple(value)

    def limit(self, where: str, meas: Measurement, entry: Any) -> Limit:
        if not isinstance(entry, dict):
            raise self.fail(f"{where} must be a table such as {{ max = 12.0 }}, "
                            f"{{ min = 200, max = 240 }} or {{ equals = 1 }}, got "
                            f"{type_name(entry)} {quoted(entry)}")
        self.known(where, entry, _LIMIT_KEYS)
        b = {k: self.number(f"{where}.{k}", entry[k]) for k in ("min", "max", "equals")
             if k in entry}
        if "equals" in b and ("min" in b or "max" in b):
            raise self.fail(f"{where}: give either equals or min/max, not both")
        if not b:
            raise self.fail(f"{where} sets no bound; give min, max or equals")
        low, high = (b["equals"], b["equals"]) if "equals" in b else (b.get("min"),
                                                                       b.get("max"))
        if low is not None and high is not None and low > high:
            raise self.fail(f"{where}: min = {low:g} > max = {high:g}; min must not "
                            "exceed max")
        if meas.kind == "bool":
            for k, v in b.items():
                if v not in (0.0, 1.0):
                    raise self.fail(f"{where}.{k} = {v:g}, but {meas.name} is 0 or 1 "
                                    "(1 = true)")
        direction = entry.get("direction")
        if direction is not None and direction not in DIRECTIONS:
            raise self.fail(f"{where}.direction = {direction!r} is not a direction; "
                            f"allowed {' or '.join(map(repr, DIRECTIONS))}")
        return Limit(meas.name, low, high, direction)

    def criteria(self, where: str, value: Any) -> dict[str, tuple[Limit, ...]]:
        """``where`` names the table, e.g. ``[defaults.criteria]``."""
        out: dict[str, tuple[Limit, ...]] = {}
        for key, entry in self.table(where, value).items():
            kw = f"{where}.{key_text(key)}"
            meas = MEASUREMENTS.get(key)
            if meas is None:
                raise self.fail(f"unknown measurement {kw}; allowed: "
                                f"{', '.join(MEASUREMENTS)}")
            entries = entry if isinstance(entry, list) else [entry]
            if not entries:
                raise self.fail(f"{kw} is an empty array; give at least one limit")
            limits = tuple(self.limit(f"{kw}[{i}]" if isinstance(entry, list) else kw,
                                      meas, e) for i, e in enumerate(entries))
            for d in DIRECTIONS:
                if sum(lim.applies_to(d) for lim in limits) > 1:
                    raise self.fail(f"{kw}: more than one limit applies to {d} strokes; "
                                    "give each limit its own direction")
            out[key] = limits
        return out


def _case(r: _Reader, n: int, raw: Any, defaults: dict[str, Any],
          default_criteria: dict[str, tuple[Limit, ...]]) -> Case:
    where = f"[[case]] #{n}"
    tab = r.table(where, raw)
    if "name" not in tab:
        raise r.fail(f"missing key {where}.name (a unique case name)")
    name = r.name(f"{where}.name", tab["name"])
    where = f'{where} "{name}"'
    r.known(where, tab, _CASE_KEYS)
    vals: dict[str, float] = {}
    for key in ("nz", "vdc", "current_limit_a", "stroke_timeout_s"):
        if key in tab:
            vals[key] = r.ranged(f"{where}.{key}", key, tab[key])
        elif key in defaults:
            vals[key] = defaults[key]
        else:
            also = " (or in [defaults])" if key in _DEFAULT_KEYS else ""
            raise r.fail(f"missing key {where}.{key}{also}: the {MEANINGS[key]}, a "
                         f"number with {RANGES[key].text(key)}")
    directions = (r.directions(f"{where}.strokes", tab["strokes"]) if "strokes" in tab
                  else defaults["strokes"])
    merged = dict(default_criteria)
    if "criteria" in tab:
        merged.update(r.criteria(f"{where}.criteria", tab["criteria"]))
    strokes = tuple(
        Stroke(d, vals["stroke_timeout_s"],
               tuple(lim for lims in merged.values() for lim in lims if lim.applies_to(d)))
        for d in directions)
    ambient = (r.ranged(f"{where}.ambient_c", "ambient_c", tab["ambient_c"])
               if "ambient_c" in tab else defaults.get("ambient_c"))
    return Case(name, vals["nz"], vals["vdc"], vals["current_limit_a"], strokes, ambient)


def _parse_toml(source: str, path: Path, text: str) -> Plan:
    r = _Reader(source)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:  # its message carries "(at line L, column C)"
        raise r.fail(f"not valid TOML: {exc}") from None
    other = wrong_kind(source, doc, "plan")
    if other is not None:
        raise PlanError(other)
    r.known("", doc, _TOP_KEYS)
    if "plan" not in doc:
        raise r.fail("missing table [plan] (with at least name = \"...\")")
    head = r.table("[plan]", doc["plan"])
    r.known("[plan]", head, _PLAN_KEYS)
    if "name" not in head:
        raise r.fail("missing key [plan].name (the plan's name, used in log file names)")
    name = r.name("[plan].name", head["name"])
    description = r.text("[plan].description", head.get("description", ""))
    settle = (r.ranged("[plan].settle_s", "settle_s", head["settle_s"])
              if "settle_s" in head else DEFAULT_SETTLE_S)

    dtab = r.table("[defaults]", doc.get("defaults", {}))
    r.known("[defaults]", dtab, _DEFAULT_KEYS)
    defaults: dict[str, Any] = {k: r.ranged(f"[defaults].{k}", k, dtab[k])
                                for k in ("current_limit_a", "stroke_timeout_s", "ambient_c")
                                if k in dtab}
    defaults["strokes"] = (r.directions("[defaults].strokes", dtab["strokes"])
                           if "strokes" in dtab else DIRECTIONS)
    default_criteria = (r.criteria("[defaults.criteria]", dtab["criteria"])
                        if "criteria" in dtab else {})

    raw_cases = doc.get("case", [])
    if isinstance(raw_cases, dict):  # written [case] instead of [[case]]
        raise r.fail("[case] must be an array of tables: write [[case]] for each case")
    if not isinstance(raw_cases, list) or not raw_cases:
        raise r.fail("the plan has no cases; add at least one [[case]] table")
    cases: list[Case] = []
    seen: dict[str, int] = {}
    for n, raw in enumerate(raw_cases, start=1):
        case = _case(r, n, raw, defaults, default_criteria)
        if case.name in seen:
            raise r.fail(f'duplicate case name [[case]] #{n}.name = "{case.name}" (also '
                         f"[[case]] #{seen[case.name]}); case names must be unique")
        seen[case.name] = n
        cases.append(case)
    faults = parse_faults(source, doc["fault"], PlanError) if "fault" in doc else ()
    interlocks = (parse_interlocks(source, doc["interlocks"], PlanError, allow_disable=False)
                  if "interlocks" in doc else ())
    return Plan(name, description, path, text, tuple(cases), settle, faults, interlocks)


def _read(path: str | Path) -> tuple[str, Path, str]:
    """(source as the user wrote it, path, text) of a plan file; PlanError if unreadable."""
    p = Path(path)
    source = str(path)
    if p.suffix not in (".toml", ".py"):
        raise PlanError(f"{source}: unknown plan type {p.suffix or '(no suffix)'!r}; a plan "
                        "is a .toml data file or a .py script")
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise PlanError(f"{source}: plan file not found") from None
    except IsADirectoryError:
        raise PlanError(f"{source}: is a directory, not a plan file") from None
    except UnicodeDecodeError as exc:
        raise PlanError(f"{source}: not UTF-8 text ({exc.reason} at byte {exc.start})"
                        ) from None
    except OSError as exc:
        raise PlanError(f"{source}: cannot read plan file: {exc.strerror or exc}") from None
    return source, p, text


def load_plan(path: str | Path) -> Plan | ScriptPlan:
    """Read and validate a plan file to run it: ``*.toml`` gives a :class:`Plan`, ``*.py``
    a :class:`ScriptPlan` (checked, then its module body executed). Raises
    :class:`PlanError` (never anything else) on any fault."""
    source, p, text = _read(path)
    if p.suffix == ".py":
        return load_script(source, p, text)
    return _parse_toml(source, p, text)


def inspect_plan(path: str | Path) -> Plan | ScriptOutline:
    """Validate a plan without running any of it: a TOML plan is parsed as for a run, a
    script is checked without being executed (:data:`SCRIPT_CHECKS`). PlanError on any
    fault."""
    source, p, text = _read(path)
    if p.suffix == ".py":
        return check_script(source, p, text)
    return _parse_toml(source, p, text)


def check_plan(path: str | Path) -> dict[str, Any]:
    """``plan_report(inspect_plan(path))``: a plan validated and summarised, never run."""
    return plan_report(inspect_plan(path))


def plan_report(plan: Plan | ScriptOutline) -> dict[str, Any]:
    """A checked plan as plain (JSON-ready) data for ``hil plan check``.

    A TOML plan gives ``kind = "data"``, name, description, source, ``settle_s`` [s],
    ``n_cases``, ``n_strokes`` and per case its nz, vdc [V], current_limit_a [A],
    ambient_c [degC] (None: not stated) and strokes (direction, timeout_s [s], criteria
    as text). A script gives ``kind = "script"`` with ``n_cases``/``n_strokes``/``cases``
    = None (it decides them as it runs), ``checked`` (what checking it meant),
    ``bench_calls`` (its literal bench calls) and ``computed`` (NAME/DESCRIPTION only a
    run evaluates).
    """
    if isinstance(plan, ScriptOutline):
        return {"kind": "script", "name": plan.name, "description": plan.description,
                "source": str(plan.source), "n_cases": None, "n_strokes": None,
                "cases": None, "checked": list(SCRIPT_CHECKS),
                "bench_calls": [{"line": c.line, "method": c.method, "args": c.args}
                                for c in plan.calls],
                "computed": list(plan.computed)}
    return {
        "kind": "data", "name": plan.name, "description": plan.description,
        "source": str(plan.source), "settle_s": plan.settle_s,
        "n_cases": len(plan.cases), "n_strokes": plan.n_strokes,
        "cases": [{
            "name": c.name, "nz": c.nz, "vdc": c.vdc, "current_limit_a": c.current_limit_a,
            "ambient_c": c.ambient_c,
            "strokes": [{"direction": s.direction, "timeout_s": s.timeout_s,
                         "criteria": [lim.text for lim in s.limits]} for s in c.strokes],
        } for c in plan.cases],
    }
