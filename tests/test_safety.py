"""Safety and fault tolerance (issue 14): the fault matrix, the overrun trip, the kill test,
the supply that does not answer OUT 0, and the declared interlocks' rules.

Every verdict is read from the finished log (hil.logs.safety.safety_report), never from
what the runner believes; nothing depends on the wall clock's speed: the overrun burst
sleeps 3 ms in a 1 ms tick, on a clock of the test's own (tests/fake_time.py).
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from fake_time import FakeTime

from hil.bench.config import ConfigError, load_bench
from hil.bench.execute import execute
from hil.bench.fault_matrix import ONSET_S, run_kind, run_matrix, survived_text
from hil.bench.feasibility import PlanBenchMismatch
from hil.bench.safe_state import SAFE_BOUND_S, STEPS, UNLOAD_BOUND_S
from hil.cli import main
from hil.logs.reader import iter_messages, read_log
from hil.plans.plan_file import PlanError, ScriptPlan, load_plan
from hil.plans.safety import FAULT_KINDS, Fault

ROOT = Path(__file__).resolve().parents[1]


def sim_bench():
    cfg = load_bench(None)
    return replace(cfg, simulation=replace(cfg.simulation, fidelity="averaged"))


def _events(log) -> list[str]:
    return [m["message"] for _, _, m in iter_messages(log, ("/events",))]


# --- the fault matrix ----------------------------------------------------------------------

def _problems(row: dict) -> list[str]:
    """What a fault-matrix row fails of the issue's four checks (empty: it survived)."""
    kind, out = row["kind"], []
    # Stopped: the run aborted, or (a stop_case interlock) its one case stopped.
    if not (row["aborted"] or row["stopped"] == ["loaded-extension"]):
        out.append("the run went on as if nothing happened")
    if row["verdict"] != "FAILED":
        out.append(f"verdict {row['verdict']}")
    if not row["right_reason"]:
        out.append(f"detected by {row['detected_by']!r} ({row['message']}), expected one of "
                   f"{row['expected']}")
    if not row["detect_s"] >= 0.0:  # not before its onset: the fault made the trip
        out.append(f"tripped {row['detect_s']} s from the onset")
    if not row["safe_s"] <= SAFE_BOUND_S:
        out.append(f"safe after {row['safe_s']} s")
    if not row["unload_s"] <= UNLOAD_BOUND_S:
        out.append(f"load under 200 N after {row['unload_s']} s")
    if not row["supply_off"]:
        out.append("supply not seen off")
    if not (row["complete"] and read_log(row["log"]).complete):
        out.append("log incomplete")
    events = _events(row["log"])
    if not any(e.startswith(f"interlock {row['detected_by']}") for e in events):
        out.append("no trip event")
    if not any(f"fault inserted (simulation): {kind}" in e for e in events):
        out.append("no fault event")
    if [e.split(":")[0] for e in events if e.startswith("safe state")] != [
            f"safe state {n}/5 {name}" for n, name in enumerate(STEPS, start=1)]:
        out.append("safe-state steps missing or out of order in the events")
    if not row["survived"]:
        out.append("not survived (hil.logs.safety)")
    return out


def overrun_run(folder):
    """The overrun_burst case in real time, paced on the test's own clock: the burst's
    3 ms in every 1 ms tick overruns on any machine, and nothing else is late (a loaded
    machine's stalls, on the real clock, advance the world several ticks at once and let
    the load run away into another interlock first)."""
    return run_kind("overrun_burst", folder, host_clock=FakeTime().host())


def test_the_fault_matrix_every_kind_detected_and_the_bench_made_safe(tmp_path):
    """Every fault kind (~1 s of wall clock each on the averaged plant)."""
    rows = run_matrix(tmp_path, tuple(k for k in FAULT_KINDS if k != "overrun_burst"))
    rows.append(overrun_run(tmp_path / "overrun_burst"))  # real time: see overrun_run
    print(survived_text(rows))
    problems = {r["kind"]: p for r in rows if (p := _problems(r))}
    assert problems == {}
    assert survived_text(rows) == f"faults survived {len(FAULT_KINDS)}/{len(FAULT_KINDS)}"


def one_fault_files(tmp_path, kind: str):
    """A one-extension plan with one ``kind`` fault at 0.9 s, and an averaged sim bench."""
    plan = tmp_path / "f.toml"
    plan.write_text("[plan]\nname='one-fault'\nsettle_s=0.1\n[[case]]\nname='a'\nnz=1.0\n"
                    "vdc=28.0\ncurrent_limit_a=30.0\nstrokes=['extend']\n"
                    f"stroke_timeout_s=1.0\n[[fault]]\nat_s=0.9\nkind='{kind}'\n")
    bench = tmp_path / "bench.toml"
    bench.write_text("[simulation]\nfidelity = 'averaged'\n")
    return plan, bench


def test_hil_run_prints_faults_survived(tmp_path, capsys):
    plan, bench = one_fault_files(tmp_path, "io_fault")
    code = main(["run", str(plan), "--bench", str(bench), "--out", str(tmp_path / "logs")])
    out = capsys.readouterr().out
    assert code == 1
    assert "faults survived 1/1" in out and "io-module-fault" in out


# --- the overrun trip ----------------------------------------------------------------------

def test_an_overrun_trip_in_real_time_logs_every_step_of_the_safe_state(tmp_path):
    row = overrun_run(tmp_path)
    assert row["detected_by"] == "loop-overrun" and "consecutive overruns" in row["message"]
    log = row["log"]
    steps = [m for _, _, m in iter_messages(log, ("/safe_state",))]
    assert [s["step"] for s in steps] == [1, 2, 3, 4, 5] and all(s["ok"] for s in steps)
    # The record goes on after the trip, through the burst's late ticks, to quiet.
    trip_t = steps[0]["trip_t_s"]
    tail = [m for _, _, m in iter_messages(log, ("/load/force", "/ema/state"))
            if m["t_s"] > trip_t]
    assert tail and steps[3]["t_s"] - trip_t >= 0.1
    last = {k: m for m in tail for k in m}
    assert abs(last["actual_n"]["actual_n"]) < 200.0 and last["bypass_open"]["bypass_open"]
    assert last["acu_mode"]["acu_mode"] in ("HALTED", "UP", "DOWN")
    supply = [m for _, _, m in iter_messages(log, ("/supply",)) if m["t_s"] > trip_t]
    assert supply and not {"CV", "CC"} & set(supply[-1]["flags"])


# --- the supply that does not answer OUT 0 -------------------------------------------------

def test_a_supply_not_answering_out_0_still_leaves_the_load_removed_and_says_so(tmp_path):
    def run(bench):
        bench.supply(28.0, 30.0, settle_s=0.1)
        cfg = bench.bench.config.supply
        bench.bench.visa_library.deafen(cfg.address, "OUT 0")  # the unit hangs on OUT 0
        bench.stroke("extend", 1.5, timeout_s=1.0, case="a")

    fault = Fault(ONSET_S, "can_drop", 0.2, "acu")
    plan = ScriptPlan("deaf", "", tmp_path / "deaf.py", "", run, faults=(fault,))
    outcome = execute(plan, sim_bench(), out_dir=tmp_path)
    assert "acu-link" in outcome.aborted
    assert any("supply output off" in f and "OUT 0" in f for f in outcome.safe_failures)
    seq = outcome.safety["sequences"][0]
    assert seq["steps"][1]["ok"] and seq["steps"][2]["ok"] and not seq["steps"][3]["ok"]
    assert "remote inhibit (RI) asserted" in seq["steps"][3]["detail"]
    assert seq["unload_s"] <= UNLOAD_BOUND_S and seq["safe_s"] <= SAFE_BOUND_S
    assert seq["supply_off"]  # by the remote inhibit: the supply reads RI, output off
    events = _events(outcome.log_path)
    assert any("safe state 3/5 supply output off: FAILED" in e for e in events)
    assert any("run aborted" in e and "FAILED: supply output off" in e for e in events)
    tail = {}
    for topic, _, m in iter_messages(outcome.log_path, ("/load/force", "/ema/state")):
        tail[topic] = m
    assert tail["/load/force"]["bypass_open"] and abs(tail["/load/force"]["actual_n"]) < 200
    assert tail["/ema/state"]["acu_mode"] in ("HALTED", "UP", "DOWN")


# --- the kill test -------------------------------------------------------------------------

KILLED_RUN = """
import sys
from pathlib import Path
from hil.bench.config import load_bench
from hil.bench.execute import execute
from hil.plans.plan_file import load_plan
side = open(sys.argv[3], "w")
def progress(p):
    side.write(f"{p['t_s']}\\n")
    side.flush()
execute(load_plan(sys.argv[1]), load_bench(sys.argv[4]), log_path=sys.argv[2],
        progress=progress)
"""


def test_sigkill_loses_at_most_half_a_second_of_run(tmp_path):
    plan = tmp_path / "long.toml"
    plan.write_text("[plan]\nname='long'\nsettle_s=0.1\n[[case]]\nname='a'\nnz=1.0\n"
                    "vdc=28.0\ncurrent_limit_a=30.0\nstroke_timeout_s=20.0\n")
    bench = tmp_path / "bench.toml"
    bench.write_text("[simulation]\nfidelity = 'averaged'\n")
    log, side = tmp_path / "killed.mcap", tmp_path / "progress.txt"
    proc = subprocess.Popen([sys.executable, "-c", KILLED_RUN, str(plan), str(log),
                             str(side), str(bench)], cwd=ROOT, stderr=subprocess.PIPE)
    rng = random.Random()
    kill_at = rng.uniform(1.0, 6.0)  # run time [s]: a random moment of the strokes

    def run_t() -> float:
        lines = side.read_text().split() if side.exists() else []
        return float(lines[-1]) if lines else 0.0

    deadline = time.monotonic() + 600
    while run_t() < kill_at:
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    t_killed = run_t()  # the run had reached at least this when it died
    out = tmp_path / "recovered.mcap"
    assert main(["log", "recover", str(log), "-o", str(out)]) == 0
    assert read_log(out).complete
    last = max(m["t_s"] for _, _, m in iter_messages(out, ("/ema/state",)))
    lost = t_killed - last
    print(f"killed at run time >= {t_killed:.3f} s (aimed {kill_at:.2f} s); recovered to "
          f"{last:.3f} s: lost {lost:.3f} s")
    assert lost <= 0.5


# --- declared interlocks: the bench file, the plan, and their errors -------------------------

def test_a_plan_may_tighten_an_interlock_but_not_loosen_it(tmp_path):
    base = ("[plan]\nname='p'\n[[case]]\nname='a'\nnz=1.0\nvdc=28.0\ncurrent_limit_a=30.0\n"
            "stroke_timeout_s=5.0\n")
    p = tmp_path / "loose.toml"
    p.write_text(base + "[interlocks.force-limit]\nlimit_n = 15000\n")
    with pytest.raises(PlanBenchMismatch, match=r"force-limit\]\.limit_n = 15000 N loosens"):
        from hil.bench.feasibility import check_plan_on_bench
        from sim_targets.ema import load
        check_plan_on_bench(load_plan(p), load_bench(None), load())
    p.write_text(base + "[interlocks.force-tracking]\naction = 'warn'\n")
    with pytest.raises(PlanBenchMismatch, match="weakens the bench's 'stop_case'"):
        check_plan_on_bench(load_plan(p), load_bench(None), load())
    p.write_text(base + "[interlocks.acu-link]\nenabled = false\n")
    with pytest.raises(PlanError, match="a plan cannot switch an interlock off"):
        load_plan(p)


@pytest.mark.parametrize("text, words", [
    ("[[fault]]\nat_s = 3.2\nkind = 'can_explode'\n", ["[[fault]] #1.kind", "can_drop"]),
    ("[[fault]]\nat_s = -1\nkind = 'can_drop'\n", ["[[fault]] #1.at_s", "0 <= at_s <= 600"]),
    ("[[fault]]\nkind = 'can_drop'\n", ["missing key [[fault]] #1.at_s"]),
    ("[[fault]]\nat_s = 1\nkind = 'can_drop'\ndevice = 'psu'\n", ["device", "'acu'"]),
    ("[[fault]]\nat_s = 1\nkind = 'supply_ov'\nvalue_n = 3\n", ["unknown key", "value_n"]),
    ("[interlocks.force-limit]\nlimit_n = 1e9\n", ["limit_n", "20000"]),
    ("[interlocks.nope]\naction = 'warn'\n", ["unknown interlock", "force-limit"]),
    ("[interlocks.force-limit]\naction = 'shout'\n", ["action", "abort_run"]),
])
def test_bad_fault_and_interlock_tables_name_file_key_and_range(tmp_path, capsys, text, words):
    p = tmp_path / "bad.toml"
    p.write_text("[plan]\nname='x'\n[[case]]\nname='a'\nnz=1.0\nvdc=28.0\n"
                 "current_limit_a=30.0\nstroke_timeout_s=5.0\n" + text)
    assert main(["plan", "check", str(p)]) == 3
    err = capsys.readouterr().err
    assert str(p) in err and "Traceback" not in err
    for w in words:
        assert w in err, err


def test_bench_file_interlocks_are_checked_and_applied(tmp_path):
    b = tmp_path / "bench.toml"
    b.write_text("[interlocks.motor-speed]\nmax_rpm = 7000\npriority = 2\n"
                 "[interlocks.force-tracking]\naction = 'abort_run'\n")
    cfg = load_bench(b)
    from hil.bench.interlocks import refine
    armed = {a.name: a for a in refine(cfg.interlocks)}
    assert armed["motor-speed"].th["max_rpm"] == 7000 and armed["motor-speed"].priority == 2
    assert armed["force-tracking"].action == "abort_run"
    b.write_text("[interlocks.motor-speed]\nmax_rpm = 'fast'\n")
    with pytest.raises(ConfigError, match=r"bench.toml: \[interlocks.motor-speed\].max_rpm"):
        load_bench(b)


def test_a_fault_plan_is_refused_on_a_real_bench():
    cfg = load_bench(ROOT / "benches" / "example-real.toml")
    plan = ScriptPlan("x", "", Path("x.py"), "", lambda b: None,
                      faults=(Fault(1.0, "can_drop", 0.2),))
    from hil.bench.feasibility import check_plan_on_bench
    from sim_targets.ema import load
    with pytest.raises(PlanBenchMismatch, match="fault insertion is for the simulated bench"):
        check_plan_on_bench(plan, cfg, load())


def test_a_warn_interlock_reports_once_per_excursion_and_the_run_goes_on(tmp_path):
    b = tmp_path / "bench.toml"
    b.write_text("[simulation]\nfidelity = 'averaged'\n"
                 "[interlocks.motor-speed]\nmax_rpm = 1000\naction = 'warn'\n")

    def run(bench):
        bench.supply(28.0, 30.0, settle_s=0.1)
        bench.stroke("extend", 1.0, timeout_s=1.0, case="a")

    outcome = execute(ScriptPlan("w", "", tmp_path / "w.py", "", run), load_bench(b),
                      out_dir=tmp_path)
    assert not outcome.aborted and len(outcome.results) == 1
    warns = [t for t in outcome.trips if t["interlock"] == "motor-speed"]
    # Once per excursion above the limit (hundreds of ticks each), not once per tick.
    assert 1 <= len(warns) <= 2 and {w["action"] for w in warns} == {"warn"}
    assert "rpm" in warns[0]["message"]


def test_a_stop_case_trip_fails_its_case_and_the_plan_goes_on(tmp_path):
    plan = tmp_path / "two.toml"
    plan.write_text("[plan]\nname='two'\nsettle_s=0.1\n[defaults]\ncurrent_limit_a=30.0\n"
                    "stroke_timeout_s=1.0\nstrokes=['extend']\n"
                    "[[case]]\nname='first'\nnz=1.5\nvdc=28.0\n"
                    "[[case]]\nname='second'\nnz=1.0\nvdc=28.0\n"
                    "[[fault]]\nat_s=0.9\nkind='valve_stuck'\n")
    outcome = execute(load_plan(plan), sim_bench(), out_dir=tmp_path)
    assert not outcome.aborted
    assert [c for c, _ in outcome.stopped_cases] == ["first"]
    assert [r.case for r in outcome.results] == ["second"]
    assert outcome.verdict == "FAILED"
    seqs = outcome.safety["sequences"]
    assert len(seqs) == 2 and seqs[0]["within_bound"]  # the trip's, then the run's end
    assert "force-tracking" in seqs[0]["reason"]


def test_the_emergency_stop_input_trips_first(tmp_path):
    def run(bench):
        bench.supply(28.0, 30.0, settle_s=0.1)
        bench.bench.sim_targets["load_servo"].estop_open = True
        bench.stroke("extend", 1.0, timeout_s=1.0, case="a")

    outcome = execute(ScriptPlan("e", "", tmp_path / "e.py", "", run), sim_bench(),
                      out_dir=tmp_path)
    assert outcome.aborted.startswith("Trip: emergency-stop")
    assert outcome.safety["sequences"][0]["within_bound"]


def test_the_summary_json_has_trips_and_the_safe_state(tmp_path, capsys):
    plan, bench = one_fault_files(tmp_path, "supply_ov")
    assert main(["run", str(plan), "--bench", str(bench), "--json", "--out",
                 str(tmp_path)]) == 1
    data = json.loads(capsys.readouterr().out)
    assert data["trips"][0]["interlock"] == "supply-protection"
    assert data["safety"]["faults_survived"] == 1
    assert os.path.exists(data["log"])


def test_every_plan_fault_kind_has_its_insertion_point():
    from sim_targets.faults import HOST_KINDS, KINDS

    assert set(KINDS) == set(FAULT_KINDS)  # the simulation inserts every kind a plan names
    assert HOST_KINDS == ("overrun_burst",)  # the one the runtime inserts (its own loop)
    for kind in FAULT_KINDS.values():
        assert kind.caught_by, kind.name  # each names the interlock that must catch it


def test_the_generated_tables_in_docs_safety_md_are_current():
    from hil.bench.fault_matrix import MARKERS, interlock_table

    doc = (ROOT / "docs" / "safety.md").read_text()
    begin, end = MARKERS["interlocks"]
    assert doc.split(begin, 1)[1].split(end, 1)[0].strip() == interlock_table().strip()
    begin, end = MARKERS["fault-matrix"]
    table = doc.split(begin, 1)[1].split(end, 1)[0]
    assert f"faults survived {len(FAULT_KINDS)}/{len(FAULT_KINDS)}" in table
    assert all(f"| `{k}` |" in table for k in FAULT_KINDS)
