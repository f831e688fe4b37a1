"""Logs that tell the truth about their run: ``hil log info`` on a run aborted by Ctrl-C
and on a log cut short says so (why, when, which strokes never finished), in text and
JSON; the run summary and ``hil log info`` carry the loop-timing verdict."""

from __future__ import annotations

import json
import os
import signal
from dataclasses import replace
from pathlib import Path

import pytest
from plan_text import plan_toml
from rich.console import Console

from hil.bench.config import load_bench
from hil.bench.execute import RunOutcome, execute
from hil.bench.session import StrokeResult
from hil.cli import main
from hil.cli.run import print_summary
from hil.plans.criteria import Limit
from hil.plans.plan_file import load_plan

TWO_CASES = plan_toml("abort-test", """\
[[case]]
name = "nominal"
nz = 1.0
vdc = 28.0

[[case]]
name = "normal-low"
nz = 1.5
vdc = 22.0
strokes = ["extend"]
""", settle_s=0.1)


def _info(capsys, log: Path) -> tuple[int, str, dict]:
    code = main(["log", "info", str(log)])
    text = capsys.readouterr().out
    assert main(["log", "info", str(log), "--json"]) == code
    return code, text, json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def aborted_log(tmp_path_factory) -> tuple[RunOutcome, float]:
    """The plan above, Ctrl-C'd (SIGINT to this process) as the first retraction moves."""
    d = tmp_path_factory.mktemp("abort")
    (d / "plan.toml").write_text(TWO_CASES)
    cfg = load_bench(None)
    cfg = replace(cfg, simulation=replace(cfg.simulation, fidelity="averaged"))
    sent: list[float] = []

    def progress(p: dict) -> None:
        if p["stroke"] == "retract" and p["moving"] and not sent:
            sent.append(p["t_s"])
            os.kill(os.getpid(), signal.SIGINT)  # as Ctrl-C does

    outcome = execute(load_plan(d / "plan.toml"), cfg, out_dir=d, progress=progress)
    assert sent, "the retraction never started"
    return outcome, sent[0]


def test_an_aborted_run_is_shown_aborted_with_reason_time_and_unfinished(aborted_log, capsys):
    outcome, t_sigint = aborted_log
    assert "stopped by the operator" in outcome.aborted
    code, text, data = _info(capsys, outcome.log_path)
    assert code == 0  # the log is intact: it is the run that was cut short
    assert data["complete"] is True and data["aborted"] is True
    assert "stopped by the operator during the retract" in data["reason"]
    run = data["run"]
    assert run["ended"] and run["verdict"] == "FAILED"
    # The abort's run time: within a tick or two of the Ctrl-C.
    assert t_sigint <= run["stop_t_s"] <= t_sigint + 0.01
    assert run["unfinished"] == [
        {"case": "nominal", "stroke": "retract", "state": "interrupted"},
        {"case": "normal-low", "stroke": "extend", "state": "not run"}]
    assert "ABORTED at run time" in text and "stopped by the operator" in text
    assert "never finished: nominal retract (interrupted), normal-low extend (not run)" in text
    # The completed stroke is still shown as it was judged, beside the unfinished ones.
    assert "PASS" in text and "INTERRUPTED" in text and "NOT RUN" in text


def test_a_log_cut_short_is_shown_cut_short(aborted_log, tmp_path, capsys):
    data = aborted_log[0].log_path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])  # the process killed mid-run: no summary, no end
    code, text, js = _info(capsys, cut)
    assert code == 0
    assert js["complete"] is False and js["aborted"] is True
    assert "without the run's end record" in js["reason"]
    run = js["run"]
    assert run["ended"] is False and run["verdict"] is None
    assert run["stop_t_s"] is not None and run["stop_t_s"] > 0
    # What the plan meant to run and the log never judged.
    assert {"case": "normal-low", "stroke": "extend", "state": "not run"} in run["unfinished"]
    assert "CUT SHORT at run time" in text and "never finished:" in text


def test_a_finished_run_is_not_aborted_and_shows_its_timing(nominal_log, capsys):
    code, text, data = _info(capsys, nominal_log)
    assert code == 0 and data["aborted"] is False and data["reason"] == ""
    assert data["run"]["unfinished"] == [] and data["run"]["verdict"] == "PASSED"
    assert data["run"]["timing_verdict"] == "not judged"  # the plan sets no timing limit
    assert "ABORTED" not in text and "CUT SHORT" not in text
    assert "run PASSED; loop timing not judged: 0 overruns, 0 missed deadlines" in text


def test_the_summary_puts_a_timing_failure_beside_the_strokes(tmp_path):
    ok = Limit("completed", 1, 1).judge(1.0)
    late = Limit("loop_missed_pct", None, 0.1).judge(1.2)
    shown = ("stroke_time_s", "peak_phase_current_arms", "force_tracking_rms_pct",
             "loop_lateness_p99_us")
    outcome = RunOutcome(tmp_path / "run.mcap",
                         results=[StrokeResult("nominal", "extend", 1.0, 28.0,
                                               dict.fromkeys(shown, 1.0), [ok])],
                         timing_checks=[late],
                         timing={"ticks": 1000, "overruns": 1502, "missed_deadlines": 12,
                                 "missed_pct": 1.2, "lateness_p50_us": 5.0,
                                 "lateness_p99_us": 900.0, "lateness_p999_us": 990.0,
                                 "lateness_max_us": 999.0, "compute_p50_us": 100.0,
                                 "compute_p99_us": 800.0, "compute_max_us": 2000.0})
    con = Console(record=True, width=200)
    print_summary(con, outcome)
    text = con.export_text()
    row = next(line for line in text.splitlines() if "whole run" in line)
    assert "FAIL (timing)" in row and "1502 overruns" in row and "12 missed" in row
    last = text.strip().splitlines()[-1]
    assert last.startswith("FAILED (timing); loop timing FAIL (timing): 1502 overruns")
