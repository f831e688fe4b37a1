"""Plans as data: the shipped six-case plan, criteria merging, every refusal, limits and
scripted plans. All fast: nothing here runs a stroke."""

from __future__ import annotations

import math
import sys
import textwrap
from pathlib import Path

import pytest

import hil.plans.plan_file
from hil.plans.plan_file import (
    MEASUREMENTS,
    Judgement,
    Limit,
    Plan,
    PlanError,
    ScriptPlan,
    check_plan,
    load_plan,
)

SIX_CASE = Path(__file__).resolve().parents[1] / "plans" / "six_case.toml"

BASE = """\
[plan]
name = "t"
[defaults]
current_limit_a = 30.0
stroke_timeout_s = 40.0
[defaults.criteria]
completed = { equals = 1 }
stroke_time_s = { max = 12.0 }
[[case]]
name = "a"
nz = 1.0
vdc = 28.0
[[case]]
name = "critical-low"
nz = 3.5
vdc = 20.5
"""


def write(tmp_path: Path, text: str, name: str = "p.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def refusal(path: Path) -> str:
    with pytest.raises(PlanError) as info:
        load_plan(path)
    # `raise ... from None`: the operator sees one line, not a chained traceback
    assert info.value.__cause__ is None
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    assert "Traceback" not in msg
    return msg


# --- the shipped plan -------------------------------------------------------------------

def test_six_case_plan_loads_with_the_seed_cases():
    plan = load_plan(SIX_CASE)
    assert isinstance(plan, Plan)
    assert plan.name == "six-case"
    assert len(plan.cases) == 6 and plan.n_strokes == 12
    assert [(c.nz, c.vdc) for c in plan.cases] == [
        (1.0, 28.0), (1.5, 22.0), (1.5, 30.3), (3.5, 20.5), (3.5, 32.2), (3.5, 14.0)]
    assert plan.text == SIX_CASE.read_text()
    for case in plan.cases:
        assert [s.direction for s in case.strokes] == ["extend", "retract"]
        # inside the 6032A's 1 kW envelope at every case voltage
        assert case.current_limit_a * case.vdc <= 1000.0
        for stroke in case.strokes:
            names = {lim.measurement for lim in stroke.limits}
            assert {"completed", "force_tracking_rms_pct", "stroke_time_s", "stroke_mm",
                    "peak_phase_current_arms"} <= names
            assert all(lim.applies_to(stroke.direction) for lim in stroke.limits)
            # the stroke-time limit must be reachable before the stroke is cut off
            (t_lim,) = [lim for lim in stroke.limits if lim.measurement == "stroke_time_s"]
            assert t_lim.high < stroke.timeout_s


def test_six_case_plan_limits_cover_the_model_figures():
    plan = load_plan(SIX_CASE)
    # model stroke times (hil simulate, averaged fidelity): all must pass with margin
    model = {("critical-low", "retract"): 10.05, ("limit", "retract"): 18.72}
    for case in plan.cases:
        for stroke in case.strokes:
            t = model.get((case.name, stroke.direction), 7.6)
            values = {"completed": 1, "force_tracking_rms_pct": 1.0, "stroke_mm": 231.0,
                      "peak_phase_current_arms": 25.2, "stroke_time_s": t,
                      "loop_missed_pct": 0.0}  # virtual time: no deadline is ever missed
            assert all(j.passed for j in stroke.judge(values)), (case.name, stroke)
            # The timing bound is declared, and a real-time run that breaks it fails.
            bad = {**values, "loop_missed_pct": 0.5}
            failed = [j.name for j in stroke.judge(bad) if not j.passed]
            assert failed == ["loop_missed_pct"], (case.name, failed)
    limit = plan.case("limit")
    assert limit.strokes[1].timeout_s == 60.0
    (t_retract,) = [lim for lim in limit.strokes[1].limits
                    if lim.measurement == "stroke_time_s"]
    assert t_retract.high == 25.0


def test_check_plan_summarises():
    summary = check_plan(SIX_CASE)
    assert summary["kind"] == "data"
    assert (summary["n_cases"], summary["n_strokes"]) == (6, 12)
    nominal = summary["cases"][0]
    assert (nominal["name"], nominal["nz"], nominal["vdc"], nominal["current_limit_a"]) == (
        "nominal", 1.0, 28.0, 30.0)
    assert [s["direction"] for s in nominal["strokes"]] == ["extend", "retract"]
    assert "completed == 1" in nominal["strokes"][0]["criteria"]
    assert "stroke_time_s <= 10 s" in nominal["strokes"][0]["criteria"]


def test_measurement_vocabulary():
    assert list(MEASUREMENTS) == [
        "stroke_time_s", "stroke_mm", "completed", "peak_phase_current_arms",
        "plateau_speed_rpm", "peak_speed_rpm", "brake_speed_rpm", "force_tracking_rms_pct",
        "force_tracking_max_n", "peak_force_n", "peak_supply_current_a", "min_bus_voltage_v",
        "mode_switches", "grounded_fraction_pct", "energy_j", "loop_lateness_p99_us",
        "loop_missed_pct", "loop_overruns"]
    assert MEASUREMENTS["stroke_time_s"].unit == "s"
    assert MEASUREMENTS["completed"].kind == "bool"
    assert all(m.description for m in MEASUREMENTS.values())


def test_docstring_example_is_a_valid_plan(tmp_path):
    # the format as documented in hil/plans/plan_file.py must load as written
    block = hil.plans.plan_file.__doc__.split("TOML plan format::\n")[1].split("\nA limit is")[0]
    plan = load_plan(write(tmp_path, textwrap.dedent(block)))
    (stroke,) = plan.cases[0].strokes
    assert stroke.direction == "extend"
    assert "peak_phase_current_arms <= 12 A (extend)" in [lim.text for lim in stroke.limits]


# --- merging ----------------------------------------------------------------------------

def test_criteria_merge_case_wins_key_by_key(tmp_path):
    text = BASE.replace('name = "a"\nnz = 1.0\nvdc = 28.0\n', """\
name = "a"
nz = 1.0
vdc = 28.0
strokes = ["extend"]
current_limit_a = 20.0
[case.criteria]
stroke_time_s = { max = 9.0 }
peak_force_n = { max = 5000, direction = "retract" }
""") + """\
strokes = ["retract", "extend"]
stroke_timeout_s = 60.0
[case.criteria]
peak_force_n = [{ max = 5000, direction = "extend" }, { max = 7000, direction = "retract" }]
"""
    plan = load_plan(write(tmp_path, text))
    a, b = plan.cases
    assert a.current_limit_a == 20.0 and b.current_limit_a == 30.0
    assert [s.direction for s in a.strokes] == ["extend"]
    assert a.strokes[0].timeout_s == 40.0
    # case override replaces the default stroke_time_s; the retract-only limit is dropped
    assert a.strokes[0].limits == (Limit("completed", 1.0, 1.0), Limit("stroke_time_s", None,
                                                                        9.0))
    assert [s.direction for s in b.strokes] == ["retract", "extend"]
    assert b.strokes[0].timeout_s == 60.0
    ret = {lim.measurement: lim for lim in b.strokes[0].limits}
    ext = {lim.measurement: lim for lim in b.strokes[1].limits}
    assert ret["stroke_time_s"].high == 12.0  # inherited from [defaults.criteria]
    assert (ret["peak_force_n"].high, ext["peak_force_n"].high) == (7000.0, 5000.0)
    assert plan.settle_s == 0.5  # the default


def test_ambient_is_the_labs_unless_a_case_or_the_defaults_state_one(tmp_path):
    plan = load_plan(write(tmp_path, BASE))
    assert {c.ambient_c for c in plan.cases} == {None}  # not stated: the lab's 20 C
    text = BASE.replace("current_limit_a = 30.0\n", "current_limit_a = 30.0\nambient_c = -20\n",
                        1).replace("vdc = 20.5", "vdc = 20.5\nambient_c = 45.5")
    a, b = load_plan(write(tmp_path, text)).cases
    assert (a.ambient_c, b.ambient_c) == (-20.0, 45.5)
    assert [c["ambient_c"] for c in check_plan(write(tmp_path, text))["cases"]] == [-20.0, 45.5]


# --- refusals ---------------------------------------------------------------------------

CASE2 = '[[case]] #2 "critical-low"'
REFUSALS = {
    "missing key": (BASE.replace("vdc = 20.5\n", ""),
                    ["missing key", f"{CASE2}.vdc", "0 < vdc <= 60 V"]),
    "missing case name": (BASE.replace('name = "critical-low"\n', ""),
                          ["missing key [[case]] #2.name"]),
    "missing plan name": (BASE.replace('name = "t"\n', ""), ["missing key [plan].name"]),
    "missing current limit": (BASE.replace("current_limit_a = 30.0\n", ""),
                              ['[[case]] #1 "a".current_limit_a', "[defaults]",
                               "0 < current_limit_a <= 50 A"]),
    "vdc 70 V": (BASE.replace("vdc = 20.5", "vdc = 70.0"),
                 [f"{CASE2}.vdc = 70.0", "out of range", "0 < vdc <= 60 V"]),
    "negative nz": (BASE.replace("nz = 3.5", "nz = -3.5"),
                    [f"{CASE2}.nz = -3.5", "0 < nz <= 10"]),
    "zero timeout": (BASE.replace("stroke_timeout_s = 40.0", "stroke_timeout_s = 0"),
                     ["[defaults].stroke_timeout_s = 0", "0 < stroke_timeout_s <= 600 s"]),
    "current 60 A": (BASE.replace("vdc = 20.5", "vdc = 20.5\ncurrent_limit_a = 60"),
                     [f"{CASE2}.current_limit_a = 60", "0 < current_limit_a <= 50 A"]),
    "negative settle": (BASE.replace('name = "t"', 'name = "t"\nsettle_s = -1'),
                        ["[plan].settle_s = -1", "0 <= settle_s <= 60 s"]),
    "unknown field": (BASE.replace("vdc = 20.5", "vdc = 20.5\nvdc_max = 30"),
                      [f"unknown key {CASE2}.vdc_max", "known keys: name, nz, vdc"]),
    "unknown top-level table": (BASE + "[plans]\nx = 1\n", ["unknown top-level key plans",
                                                            "plan, defaults, case"]),
    "unknown limit key": (BASE.replace("{ equals = 1 }", "{ equal = 1 }"),
                          ["unknown key [defaults.criteria].completed.equal",
                           "min, max, equals, direction"]),
    "string for nz": (BASE.replace("nz = 3.5", 'nz = "3.5"'),
                      [f"{CASE2}.nz must be a number", "a string", "0 < nz <= 10"]),
    "bool for vdc": (BASE.replace("vdc = 20.5", "vdc = true"),
                     [f"{CASE2}.vdc must be a number", "a boolean"]),
    "inf vdc": (BASE.replace("vdc = 20.5", "vdc = inf"),
                [f"{CASE2}.vdc = inf is out of range", "allowed 0 < vdc <= 60 V"]),
    "unknown measurement": (BASE + "[case.criteria]\nstroke_secs = { max = 9 }\n",
                            [f"unknown measurement {CASE2}.criteria.stroke_secs",
                             "allowed: stroke_time_s, stroke_mm"]),
    "min > max": (BASE + "[case.criteria]\nstroke_mm = { min = 240, max = 230 }\n",
                  [f"{CASE2}.criteria.stroke_mm", "min = 240 > max = 230"]),
    "equals with max": (BASE.replace("{ equals = 1 }", "{ equals = 1, max = 1 }"),
                        ["[defaults.criteria].completed", "either equals or min/max"]),
    "no bound": (BASE.replace("{ equals = 1 }", '{ direction = "extend" }'),
                 ["[defaults.criteria].completed sets no bound"]),
    "bool measurement not 0/1": (BASE.replace("{ equals = 1 }", "{ equals = 2 }"),
                                 ["[defaults.criteria].completed.equals = 2", "0 or 1"]),
    "bare number limit": (BASE.replace("{ max = 12.0 }", "12.0"),
                          ["[defaults.criteria].stroke_time_s must be a table",
                           "{ max = 12.0 }"]),
    "bad limit direction": (BASE.replace("{ max = 12.0 }", '{ max = 12, direction = "up" }'),
                            ["[defaults.criteria].stroke_time_s.direction = 'up'",
                             "'extend' or 'retract'"]),
    "two limits one direction": (
        BASE.replace("{ max = 12.0 }", '[{ max = 12 }, { max = 9, direction = "extend" }]'),
        ["[defaults.criteria].stroke_time_s", "more than one limit applies to extend"]),
    "bad stroke direction": (BASE.replace("vdc = 28.0", 'vdc = 28.0\nstrokes = ["down"]'),
                             ['[[case]] #1 "a".strokes[0]', "'extend' or 'retract'"]),
    "empty strokes": (BASE.replace("vdc = 28.0", "vdc = 28.0\nstrokes = []"),
                      ['[[case]] #1 "a".strokes must be a non-empty array']),
    "bad case name": (BASE.replace('name = "a"', 'name = "a b"'),
                      ["[[case]] #1.name = 'a b' is not a valid name"]),
    "duplicate name": (BASE.replace('name = "critical-low"', 'name = "a"'),
                       ['duplicate case name [[case]] #2.name = "a"', "[[case]] #1"]),
    "empty plan": (BASE.split("[[case]]")[0], ["no cases", "[[case]]"]),
    "case not an array": (BASE.split("[[case]]")[0] + "[case]\nname = 'a'\n",
                          ["[case] must be an array of tables", "[[case]]"]),
    "missing [plan]": (BASE.replace('[plan]\nname = "t"\n', ""), ["missing table [plan]"]),
    "ambient 90 C": (BASE.replace("vdc = 20.5", "vdc = 20.5\nambient_c = 90"),
                     [f"{CASE2}.ambient_c = 90", "out of range", "-40 <= ambient_c <= 70 degC"]),
    "ambient default -50 C": (BASE.replace("current_limit_a = 30.0\n",
                                           "current_limit_a = 30.0\nambient_c = -50\n", 1),
                              ["[defaults].ambient_c = -50", "-40 <= ambient_c <= 70 degC"]),
    "bad TOML": (BASE.replace("nz = 3.5", "nz = 3.5.1"),
                 ["not valid TOML", "line 15"]),
}


@pytest.mark.parametrize("text,expected", REFUSALS.values(), ids=REFUSALS.keys())
def test_refusals_name_file_key_and_allowed(tmp_path, text, expected):
    msg = refusal(write(tmp_path, text))
    for part in expected:
        assert part in msg, f"{part!r} not in {msg!r}"


CASE_LINES = {"name": '"a"', "nz": "1.0", "vdc": "28.0", "current_limit_a": "30.0",
              "stroke_timeout_s": "40.0", "strokes": '["extend"]', "ambient_c": "-20.0",
              "criteria": "{ completed = { equals = 1 } }"}


@pytest.mark.parametrize("key", [*CASE_LINES, "settle_s"])
@pytest.mark.parametrize("value", ["true", '"x"', "[]", "{}", "-1", "nan", "[1, 2]", "[{}]",
                                   "{ max = 1 }", "{ stroke_mm = [] }", "1979-05-27"])
def test_any_bad_value_is_a_plan_error(tmp_path, key, value):
    # whatever lands in a key, the loader answers with a PlanError naming it, never with
    # another exception (a few of these values happen to be valid for some keys)
    lines = {**CASE_LINES, key: value}
    head = f"settle_s = {value}" if key == "settle_s" else ""
    body = "\n".join(f"{k} = {v}" for k, v in lines.items() if k != "settle_s")
    text = f'[plan]\nname = "t"\n{head}\n[[case]]\n{body}\n'
    try:
        load_plan(write(tmp_path, text))
    except PlanError as exc:
        assert str(exc).startswith(f"{tmp_path}"), exc
        assert key in str(exc), exc


def test_missing_unreadable_and_unknown_files(tmp_path):
    assert "plan file not found" in refusal(tmp_path / "nope.toml")
    (tmp_path / "d.toml").mkdir()
    assert "is a directory" in refusal(tmp_path / "d.toml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe[plan]")
    assert "not UTF-8" in refusal(tmp_path / "bin.toml")
    assert "a .toml data file or a .py script" in refusal(write(tmp_path, BASE, "p.yaml"))


# --- limits -----------------------------------------------------------------------------

def test_limit_judge():
    lim = Limit("stroke_mm", 230.0, 236.0)
    assert lim.judge(233.0) == Judgement("stroke_mm", 233.0, "mm", 230.0, 236.0, True)
    assert lim.judge(230.0).passed and lim.judge(236.0).passed  # bounds are inclusive
    assert not lim.judge(229.9).passed and not lim.judge(236.1).passed
    nan = lim.judge(math.nan)
    assert not nan.passed and math.isnan(nan.value)
    assert not lim.judge(None).passed
    assert nan.as_dict() == {"name": "stroke_mm", "value": None, "unit": "mm", "low": 230.0,
                             "high": 236.0, "passed": False}
    assert "not measured" in nan.text and "FAIL" in nan.text
    assert Limit("stroke_time_s", high=10.0).judge(8.12).text == (
        "stroke_time_s = 8.12 s (<= 10 s): PASS")
    assert Limit("min_bus_voltage_v", low=12.0).judge(11.0).passed is False
    done = Limit("completed", 1.0, 1.0)
    assert done.judge(True).passed and not done.judge(0).passed
    assert done.text == "completed == 1"


def test_stroke_judge_fails_a_missing_measurement():
    stroke = load_plan(SIX_CASE).cases[0].strokes[0]
    judged = {j.name: j for j in stroke.judge({"completed": 1, "stroke_time_s": 7.2})}
    assert judged["completed"].passed and judged["stroke_time_s"].passed
    assert not judged["stroke_mm"].passed and math.isnan(judged["stroke_mm"].value)


# --- scripted plans ---------------------------------------------------------------------

GOOD_SCRIPT = """\
from dataclasses import dataclass
NAME = "scripted"
DESCRIPTION = "one nominal extension"
LOADED = []
LOADED.append(1)  # the body runs once, at load


@dataclass
class Step:
    nz: float


def run(bench):
    bench.append(Step(1.0))
"""


def test_script_plan_loads_and_runs(tmp_path):
    path = write(tmp_path, GOOD_SCRIPT, "s.py")
    before = set(sys.modules)
    plan = load_plan(path)
    assert isinstance(plan, ScriptPlan)
    assert (plan.name, plan.description, plan.source, plan.text) == (
        "scripted", "one nominal extension", path, GOOD_SCRIPT)
    assert set(sys.modules) == before  # loaded in isolation, nothing left behind
    calls: list = []
    plan.run(calls)
    assert [c.nz for c in calls] == [1.0]
    assert plan.run.__globals__["LOADED"] == [1]
    assert check_plan(path)["kind"] == "script"
    # two loads are two independent modules
    assert load_plan(path).run.__globals__ is not plan.run.__globals__


def test_script_plan_name_defaults_to_file_stem(tmp_path):
    plan = load_plan(write(tmp_path, "def run(bench):\n    pass\n", "my_plan.py"))
    assert (plan.name, plan.description) == ("my_plan", "")


SCRIPT_REFUSALS = {
    "no run": ("x = 1\n", ["defines no run(bench)"]),
    "run not callable": ("run = 3\n", ["run must be a function", "an integer"]),
    "run without argument": ("def run():\n    pass\n", ["exactly one argument", "run()"]),
    "run with two arguments": ("def run(bench, case):\n    pass\n",
                               ["exactly one argument", "run(bench, case)"]),
    "async run": ("async def run(bench):\n    pass\n", ["plain function"]),
    "generator run": ("def run(bench):\n    yield 1\n", ["plain function"]),
    "import fails": ("x = 1\ny = 1 / 0\ndef run(bench):\n    pass\n",
                     ["failed to import", "line 2", "ZeroDivisionError: division by zero"]),
    "missing module": ("import no_such_module_here\ndef run(bench):\n    pass\n",
                       ["line 1", "ModuleNotFoundError", "no_such_module_here"]),
    "syntax error": ("def run(bench)\n    pass\n", ["not valid Python", "line 1",
                                                    "SyntaxError"]),
    "exits": ("raise SystemExit(3)\ndef run(bench):\n    pass\n",
              ["failed to import", "SystemExit: 3"]),
    "run in a block": ("if 1:\n    def run(bench):\n        pass\n",
                       ["defines no run(bench) function at its top level"]),
    "run is a lambda": ("run = lambda bench: None\n",
                        ["defined with def at the top level", "line 1"]),
    "relative import": ("from . import helpers\ndef run(bench):\n    pass\n",
                        ["line 1", "relative import"]),
    "wait(1e9)": ("def run(bench):\n    bench.wait(1e9)\n",
                  ["line 2", "bench.wait(1e9): seconds = 1000000000.0 is out of range",
                   "0 <= wait_s <= 600 s"]),
    "400-digit nz": ("def run(bench):\n    bench.stroke('extend', nz=1" + "0" * 400 + ")\n",
                     ["line 2", "nz = 1000000000", "is out of range", "0 < nz <= 10"]),
    "bad direction": ("def run(b):\n    b.stroke('sideways', 1.0)\n",
                      ["line 2", "direction = 'sideways' is not a direction"]),
    "bad vdc": ("def run(bench):\n    bench.supply(99, current_limit_a=30)\n",
                ["line 2", "vdc = 99 is out of range", "0 < vdc <= 60 V"]),
    "bad ambient": ("def run(bench):\n    bench.ambient(-60)\n",
                    ["line 2", "ambient_c = -60 is out of range", "-40 <= ambient_c <= 70 degC"]),
    "NUL byte": ("def run(bench):\n    pass\n\0", ["not valid Python"]),
    "bad NAME": ("NAME = 5\ndef run(bench):\n    pass\n", ["NAME = 5", "not a valid name"]),
    "bad DESCRIPTION": ("DESCRIPTION = 5\ndef run(bench):\n    pass\n",
                        ["DESCRIPTION must be a string"]),
}


@pytest.mark.parametrize("text,expected", SCRIPT_REFUSALS.values(), ids=SCRIPT_REFUSALS.keys())
def test_bad_script_plans_are_refused(tmp_path, text, expected):
    msg = refusal(write(tmp_path, text, "bad.py"))
    for part in expected:
        assert part in msg, f"{part!r} not in {msg!r}"
    assert not [m for m in sys.modules if m.startswith("_hil_plan_script_")]
