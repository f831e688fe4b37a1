"""The bench's main job: plans through the runner on the simulated bench, into MCAP logs.

The six-case plan runs once per session (averaged plant, virtual time, ~30 s) and its
outcome and log are shared by the physics and log checks below. The switching-fidelity
run of the whole plan is marked slow.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from fake_time import FakeTime, pace_runs_on_fake_time

from hil.bench.config import load_bench
from hil.bench.execute import execute
from hil.bench.loop import Loop, OverrunAbort
from hil.cli import main
from hil.logs.reader import iter_messages, read_log
from hil.plans.plan_file import ScriptPlan, load_plan

ROOT = Path(__file__).resolve().parents[1]
SIX_CASE = ROOT / "plans" / "six_case.toml"
PER_TICK = {"/ema/state", "/load/force", "/loop/timing"}


def sim_bench(fidelity="averaged"):
    cfg = load_bench(None)
    return replace(cfg, simulation=replace(cfg.simulation, fidelity=fidelity))


@pytest.fixture(scope="module")
def six_case(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    outcome = execute(load_plan(SIX_CASE), sim_bench(), out_dir=out)
    by = {(r.case, r.direction): r.measurements for r in outcome.results}
    return outcome, by


def test_all_twelve_strokes_run_and_pass(six_case):
    outcome, by = six_case
    assert not outcome.aborted, outcome.aborted
    assert len(outcome.results) == 12
    failed = [(r.case, r.direction, [j.text for j in r.judgements if not j.passed])
              for r in outcome.results if not r.passed]
    assert failed == []
    assert outcome.passed


def test_force_tracking_within_3_percent_with_the_ema_at_full_speed(six_case):
    _, by = six_case
    for (case, direction), m in by.items():
        assert m["force_tracking_rms_pct"] <= 3.0, (case, direction, m)
        assert m["peak_speed_rpm"] > 2400.0  # the disturbance: the rod at full speed
    # The goal, 1 %, is met by every stroke (0.04-0.84 % measured on this model).
    assert max(m["force_tracking_rms_pct"] for m in by.values()) < 1.0


def test_grounded_cdm_pulsing_in_extension_at_nz_3_5(six_case):
    _, by = six_case
    for case in ("critical-low", "critical-high", "limit"):
        ext, ret = by[(case, "extend")], by[(case, "retract")]
        assert ext["mode_switches"] > 100, case  # Fig. 9: the drive keeps switching
        assert ext["grounded_fraction_pct"] > 20.0, case
        assert ret["mode_switches"] < ext["mode_switches"] / 5, case  # opposing load: CDM
    assert by[("nominal", "extend")]["mode_switches"] < by[("critical-low", "extend")][
        "mode_switches"]


def test_speed_saturates_at_low_voltage_and_retraction_slows(six_case):
    _, by = six_case
    nominal = by[("nominal", "retract")]
    limit = by[("limit", "retract")]
    assert nominal["plateau_speed_rpm"] == pytest.approx(-5000.0, rel=0.02)  # eq. 13 sign
    assert abs(limit["plateau_speed_rpm"]) < 0.5 * 5000.0  # 14 V cannot reach the plateau
    assert limit["stroke_time_s"] > 2.0 * nominal["stroke_time_s"]
    # Same Nz 3.5, lower voltage: the retraction against the load is slower.
    assert by[("critical-low", "retract")]["stroke_time_s"] > by[("critical-high", "retract")][
        "stroke_time_s"] + 1.0
    for m in by.values():
        assert m["stroke_mm"] == pytest.approx(231.1, abs=1.0)


def test_every_stroke_creeps_onto_its_end_and_brakes_at_creep_speed(six_case):
    """Issue 10: the approach decelerates to the creep speed before the end of stroke,
    so the brake engages at creep speed, not at the 700-1474 rpm it used to. From the
    run log's /ema/state (what the ACU reported over CAN): the speed in the last tick
    the ACU reported moving, in all twelve strokes, is at most 1.2 x the creep speed
    of the log's own parameters, with the sign of its move."""
    from hil.logs.reader import stroke_windows

    outcome, by = six_case
    info = read_log(outcome.log_path)
    creep = float(json.loads(info.metadata["parameters"]["values"])["acu.creep_speed_rpm"])
    state = [m for _, _, m in iter_messages(outcome.log_path, ["/ema/state"], ordered=False)]
    windows = stroke_windows(info.cases)
    assert len(windows) == 12
    for w in windows:
        ticks = [m for m in state if w.t_move_s < m["t_s"] <= w.t_end_s]
        moving = [k for k, m in enumerate(ticks) if m["acu_mode"].startswith("MOVE_")]
        end = "DOWN" if w.stroke == "extend" else "UP"
        k = moving[-1]
        assert ticks[k + 1]["acu_mode"] == end, w  # the next tick: braked at the end
        speed = ticks[k]["speed_rpm"]
        assert 0.5 * creep <= abs(speed) <= 1.2 * creep, (w.case, w.stroke, speed)
        assert (speed > 0) == (w.stroke == "extend"), (w.case, w.stroke, speed)
        # The verdict's measurement is the same figure.
        assert by[(w.case, w.stroke)]["brake_speed_rpm"] == pytest.approx(speed)
        # The stroke ends without a speed step larger than the creep speed: tick to tick
        # over the last 0.2 s before the brake and the 0.1 s after it.
        tail = [m["speed_rpm"] for m in ticks[max(0, k - 200):k + 100]]
        assert max(abs(b - a) for a, b in zip(tail[:-1], tail[1:], strict=True)) <= creep, (
            w.case, w.stroke)


def test_the_log_is_complete_and_readable(six_case):
    outcome, _ = six_case
    info = read_log(outcome.log_path)
    assert info.complete
    counts = {c.topic: c.message_count for c in info.channels}
    ticks = outcome.timing["ticks"]
    for topic in ("/ema/state", "/load/force", "/loop/timing"):
        assert counts[topic] == ticks
    assert counts["/supply"] == pytest.approx(ticks / 100, rel=0.05)  # 10 Hz monitor
    strokes = [v for v in info.verdicts if v["stroke"] != "check"]
    assert len(strokes) == 12 and all(v["passed"] for v in info.verdicts)
    # The plan's timing bound, judged over the whole run too (virtual time: 0 missed).
    (whole,) = [v for v in info.verdicts if v["stroke"] == "check"]
    assert whole["case"] == "run" and list(whole["measurements"]) == ["loop_missed_pct"]
    assert {"plan", "bench", "parameters", "software", "seed", "run", "timing"} <= set(
        info.metadata)
    assert info.metadata["timing"]["ticks"] == str(ticks)
    assert {"six_case.toml", "params.toml"} <= set(info.attachments)
    phases = [c["phase"] for c in info.cases]
    assert phases.count("moving") == 12 and phases.count("unloaded") == 12
    # What the log-directory check assumes before a run holds for a real run: the run
    # is no longer than max_run_s and its log no bigger than log_bytes.
    from hil.bench.feasibility import LOG_BYTES_PER_TICK, log_bytes, max_run_s

    plan, cfg = load_plan(SIX_CASE), sim_bench()
    run_s = (info.end_ns - int(info.metadata["run"]["start_epoch_ns"])) / 1e9
    size = outcome.log_path.stat().st_size
    print(f"six-case: {run_s:.1f} s of run (bound {max_run_s(plan, cfg):.0f} s), "
          f"{size / ticks:.0f} B per tick (bound {LOG_BYTES_PER_TICK})")
    assert run_s <= max_run_s(plan, cfg) and size <= log_bytes(plan, cfg)
    assert size / ticks <= LOG_BYTES_PER_TICK


def test_the_real_log_validates_and_both_mcap_readers_agree(six_case):
    """What hil run wrote (not a synthetic log): every message against its channel's
    schema, the indexed reader and the stream reader message for message."""
    from log_checks import validate
    from mcap.reader import make_reader
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    outcome, _ = six_case
    with open(outcome.log_path, "rb") as f:
        indexed, schemas = [], {}
        for k, (schema, channel, msg) in enumerate(make_reader(f).iter_messages(
                log_time_order=False)):
            indexed.append((channel.topic, msg.log_time))
            # Every message of the rare topics, every 7th of the 1 kHz ones (time).
            if channel.topic in PER_TICK and k % 7:
                continue
            if schema.id not in schemas:
                schemas[schema.id] = json.loads(schema.data)
            data = json.loads(msg.data)
            assert not validate(data, schemas[schema.id]), (channel.topic, data)
    channels, streamed = {}, []
    with open(outcome.log_path, "rb") as f:
        for r in StreamReader(f).records:
            if isinstance(r, Channel):
                channels[r.id] = r.topic
            elif isinstance(r, Message):
                streamed.append((channels[r.channel_id], r.log_time))
    assert len(indexed) > 300_000
    assert sorted(indexed) == sorted(streamed)


def test_the_real_log_reads_in_mcap_core_under_node(six_case):
    from log_checks import node_counts

    outcome, _ = six_case
    info = read_log(outcome.log_path)
    # Channels with no message (a run with no interlock trip has an empty /interlock)
    # are not listed by a reader that counts messages.
    counts = {c.topic: c.message_count for c in info.channels if c.message_count}
    out = node_counts(outcome.log_path)
    assert {t: v["count"] for t, v in out["indexed"]["topics"].items()} == counts


def test_log_info_cli(six_case, capsys):
    outcome, _ = six_case
    assert main(["log", "info", str(outcome.log_path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["complete"] and len(data["verdicts"]) == 12 + 1  # + the whole-run timing
    assert {c["topic"] for c in data["channels"]} >= {"/ema/state", "/events", "/verdict"}
    assert main(["log", "info", str(outcome.log_path)]) == 0
    assert "critical-low" in capsys.readouterr().out


def _short_plan(tmp_path) -> Path:
    p = tmp_path / "short.py"
    p.write_text(
        "from hil.plans.criteria import Limit\n"
        "NAME = 'short'\n"
        "def run(bench):\n"
        "    bench.supply(28.0, 30.0, settle_s=0.1)\n"
        "    bench.stroke('extend', 1.0, timeout_s=0.6, case='short',\n"
        "                 limits=(Limit('completed', 1, 1),))\n")
    return p


def _payloads(path):
    return [(topic, t, msg) for topic, t, msg in iter_messages(path, topics=(
        "/ema/state", "/load/force", "/supply", "/case"))]


def test_virtual_and_realtime_pacing_give_identical_samples(tmp_path):
    """The whole plan through ``execute``, real time on a clock of the test's own (ticks
    cost a few us of it): every deadline is met, so every sample is the virtual run's.
    tests/test_realtime.py shows late ticks and what they change."""
    plan = load_plan(_short_plan(tmp_path))
    v = execute(plan, sim_bench(), pacing="virtual", out_dir=tmp_path / "v")
    r = execute(plan, sim_bench(), pacing="realtime", out_dir=tmp_path / "r",
                host_clock=FakeTime().host())
    assert not r.aborted and not v.aborted
    a, b = _payloads(v.log_path), _payloads(r.log_path)
    assert len(a) > 1000
    t0a, t0b = a[0][1], b[0][1]
    assert [(x[0], x[1] - t0a, x[2]) for x in a] == [(x[0], x[1] - t0b, x[2]) for x in b]
    tm, tv = r.timing, v.timing
    assert tm["missed_deadlines"] == 0 and tm["overruns"] == 0
    assert tm["ticks"] == tm["slots"] == tv["ticks"]
    assert 0.0 < tm["lateness_p50_us"] <= tm["lateness_p99_us"] < 5.0  # clock readings
    assert tv["lateness_max_us"] == 0.0 and tv["missed_deadlines"] == 0  # no deadlines


def test_realtime_run_reports_lateness_in_the_summary(tmp_path, capsys, monkeypatch):
    pace_runs_on_fake_time(monkeypatch)  # the CLI's real-time run, on the test's clock
    code = main(["run", str(_short_plan(tmp_path)), "--realtime", "--fidelity", "averaged",
                 "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 1  # the 0.6 s timeout cuts the stroke short: it must fail
    assert "lateness p50/p99/p99.9/max" in out and "overruns" in out
    assert "missed deadlines" in out and "s of wall clock" in out


def test_a_refused_rt_priority_is_reported_in_the_summary_and_the_log(tmp_path, capsys,
                                                                      monkeypatch):
    import os

    def refuse(pid, policy, param):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    pace_runs_on_fake_time(monkeypatch)  # a loaded machine's stalls play no part
    bench = tmp_path / "bench.toml"
    bench.write_text("[simulation]\nfidelity = 'averaged'\n[loop]\nrt_priority = 50\n")
    code = main(["run", str(_short_plan(tmp_path)), "--realtime", "--bench", str(bench),
                 "--out", str(tmp_path / "logs")])
    out = capsys.readouterr().out
    assert code == 1  # the 0.6 s timeout cuts the stroke short; the refusal is no failure
    assert "aborted" not in out and "s of wall clock" in out  # the run went on to its end
    assert "loop scheduling: normal (SCHED_FIFO 50 refused:" in out
    (log,) = (tmp_path / "logs").glob("*.mcap")
    events = [m["message"] for _, _, m in iter_messages(log, topics=("/events",))]
    assert any("SCHED_FIFO 50 refused" in e for e in events)


@pytest.mark.parametrize("text, words", [
    ("[plan]\nname='x'\n[[case]]\nname='a'\nnz=1.0\n", ["vdc", "missing"]),
    ("[plan]\nname='x'\n[[case]]\nname='a'\nnz=1.0\nvdc=70.0\ncurrent_limit_a=30.0\n"
     "stroke_timeout_s=10.0\n", ["vdc", "70", "60"]),
    ("[plan]\nname='x'\n[[case]]\nname='a'\nnz=-1.0\nvdc=28.0\ncurrent_limit_a=30.0\n"
     "stroke_timeout_s=10.0\n", ["nz", "-1"]),
    ("[plan]\nname='x'\ncolour='red'\n", ["colour", "unknown"]),
    ("[plan]\nname='x'\n[[case]]\nname='a'\nnz='one'\nvdc=28.0\n", ["nz", "one"]),
])
def test_a_bad_plan_is_refused_before_any_device_is_touched(tmp_path, capsys, monkeypatch,
                                                           text, words):
    import hil.bench.devices

    def no_devices(*a, **k):
        raise AssertionError("a device was opened for a bad plan")
    monkeypatch.setattr(hil.bench.devices, "open_bench", no_devices)
    p = tmp_path / "bad.toml"
    p.write_text(text)
    assert main(["run", str(p)]) == 3
    err = capsys.readouterr().err
    assert str(p) in err
    for w in words:
        assert w in err.lower() or w in err
    assert "Traceback" not in err
    assert main(["plan", "check", str(p)]) == 3


def test_a_case_outside_the_bench_envelope_is_refused(tmp_path, capsys, monkeypatch):
    import hil.bench.devices

    monkeypatch.setattr(hil.bench.devices, "open_bench", lambda *a, **k: pytest.fail("opened"))
    bench = tmp_path / "bench.toml"
    bench.write_text("[supply]\nv_min = 13.0\nv_max = 30.0\nov_level = 33.0\n")
    assert main(["run", str(SIX_CASE), "--bench", str(bench)]) == 3
    err = capsys.readouterr().err
    assert "normal-high" in err and "30.3" in err and "13..30" in err


def test_an_interlock_trip_aborts_with_the_bench_safe(tmp_path):
    def run(bench):
        bench.supply(28.0, 30.0, settle_s=0.1)
        bench.stroke("extend", 1.0, timeout_s=0.3, case="a")
        bench.bench.sim_targets["acu"].silent = True  # the ACU stops talking
        bench.stroke("retract", 1.0, timeout_s=5.0, case="b")

    plan = ScriptPlan("trip", "", tmp_path / "trip.py", "", run)
    outcome = execute(plan, sim_bench(), out_dir=tmp_path)
    assert "acu-link" in outcome.aborted and not outcome.passed, outcome.aborted
    info = read_log(outcome.log_path)
    assert info.complete
    tail = {}
    for topic, _, msg in iter_messages(outcome.log_path, ("/supply", "/load/force")):
        tail[topic] = msg
    assert tail["/load/force"]["bypass_open"] and tail["/load/force"]["valve_cmd"] == 0.0
    assert "CV" not in tail["/supply"]["flags"]  # output off
    events = [m["message"] for _, _, m in iter_messages(outcome.log_path, ("/events",))]
    assert any("run aborted" in e and "acu-link" in e for e in events)


def _moving(folder: Path) -> bool:
    """A run log in ``folder`` holds a stroke in its moving phase (scanned as it grows)."""
    for log in folder.glob("*.mcap"):
        try:
            return any(m.get("phase") == "moving" for _, _, m in iter_messages(log, ("/case",)))
        except Exception:  # the file is a moment old: not even its header yet
            return False
    return False


def test_sigterm_leaves_the_bench_safe_and_the_log_finished(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", str(SIX_CASE),
                             "--fidelity", "averaged", "--json", "--out", str(tmp_path)],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    # Into the first stroke: the log (read while it is written) has a case moving.
    deadline = time.monotonic() + 300
    while not _moving(tmp_path):
        assert proc.poll() is None and time.monotonic() < deadline, "no stroke started"
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=300)  # the making-safe and log end, on a loaded machine
    assert proc.returncode == 1, err
    summary = json.loads(out)
    assert "stopped by the operator" in summary["aborted"]
    assert summary["safe_failures"] == []
    log = next(tmp_path.glob("*.mcap"))
    info = read_log(log)
    assert info.complete  # finished, with its summary and index
    events = [m["message"] for _, _, m in iter_messages(log, ("/events",))]
    assert any("bench made safe" in e for e in events)
    tail = {}
    for topic, _, msg in iter_messages(log, ("/supply", "/load/force", "/ema/state")):
        tail[topic] = msg
    assert "CV" not in tail["/supply"]["flags"] and tail["/supply"]["voltage_v"] < 27.0
    assert tail["/load/force"]["bypass_open"] and tail["/load/force"]["valve_cmd"] == 0.0
    assert tail["/ema/state"]["acu_mode"] in ("HALTED", "UP", "DOWN")  # braked


def test_overruns_abort_the_realtime_loop():
    ft = FakeTime()

    def tick(timing):  # three ticks on time, then 3 ms of work in a 1 ms period
        ft.now += 0.0002 if timing.index < 3 else 0.003
        return timing.index < 100  # a bound, should the abort never come

    loop = Loop(1000.0, "realtime", overrun_limit=5, spin_s=0.0, clock=ft.clock,
                sleep=ft.sleep)
    try:
        with pytest.raises(OverrunAbort, match="5 consecutive overruns"):
            loop.run(tick)
    finally:
        loop.close()  # the garbage collector back for the tests after this one
    s = loop.stats.summary()
    assert s["overruns"] == 5 and s["max_consecutive_overruns"] == 5
    assert s["lateness_p50_us"] < 5.0  # on time, to the clock's reading cost
    # A 3 ms tick started on slot k ends just after slot k + 3: slots k + 1..k + 3 are
    # missed, and the loop resumes on k + 4 (the fifth overrun aborts before skipping).
    assert s["missed_deadlines"] == 3 * 4


def test_virtual_loop_has_no_lateness():
    n = []
    stats = Loop(1000.0, "virtual").run(lambda timing: len(n) < 99 and not n.append(1))
    s = stats.summary()
    assert s["ticks"] == 100 and s["lateness_max_us"] == 0.0 and s["overruns"] == 0


def test_the_scripted_example_runs_through_the_same_runner(tmp_path):
    outcome = execute(load_plan(ROOT / "plans" / "scripted_example.py"), sim_bench(),
                      out_dir=tmp_path)
    assert outcome.passed, outcome.aborted
    assert len(outcome.results) == 6 and len(outcome.checks) == 1
    verdicts = read_log(outcome.log_path).verdicts
    # the script's own check, and its timing bound judged over the whole run
    assert [v["case"] for v in verdicts if v["stroke"] == "check"] == ["script", "run"]
    assert len(outcome.timing_checks) == 1 and outcome.verdict == "PASSED"
    assert all("values" in v for v in verdicts if v["stroke"] != "check")


def test_a_swallowed_trip_leaves_the_bench_safe_and_refuses_more(tmp_path):
    from hil.bench.interlocks import Trip

    seen = {}

    def run(bench):
        bench.supply(28.0, 30.0, settle_s=0.1)
        bench.bench.sim_targets["load_servo"].silent = True
        try:
            bench.stroke("extend", 1.0, timeout_s=5.0, case="a")
        except Trip as exc:  # a careless script
            seen["trip"] = str(exc)
            seen["loaded"] = bench.loaded
            seen["bypass"] = bench.bench.load.bypass_open
        bench.stroke("retract", 1.0, case="b")  # must be refused

    outcome = execute(ScriptPlan("swallow", "", tmp_path / "s.py", "", run), sim_bench(),
                      out_dir=tmp_path)
    assert "load-io-link" in seen["trip"]
    assert seen["loaded"] is False and seen["bypass"] is True  # safe where it tripped
    assert "made safe earlier" in outcome.aborted and not outcome.passed


def test_a_scripted_out_of_range_value_is_an_input_error(tmp_path, capsys, monkeypatch):
    # A computed value: only the bench API can refuse it, while the script runs.
    p = tmp_path / "neg.py"
    p.write_text("def run(bench):\n    bench.supply(28.0, 30.0, settle_s=0.1)\n"
                 "    bench.stroke('extend', -float('3.5'))\n")
    assert main(["run", str(p), "--fidelity", "averaged", "--out", str(tmp_path)]) == 3
    assert "nz = -3.5 is out of range" in capsys.readouterr().out
    # A literal one: refused by checking the script, before any device is opened.
    import hil.bench.devices

    monkeypatch.setattr(hil.bench.devices, "open_bench", lambda *a, **k: pytest.fail("opened"))
    p.write_text("def run(bench):\n    bench.supply(28.0, 30.0, settle_s=0.1)\n"
                 "    bench.stroke('extend', -3.5)\n")
    assert main(["run", str(p), "--fidelity", "averaged", "--out", str(tmp_path)]) == 3
    assert "line 3: bench.stroke('extend', -3.5): nz = -3.5 is out of range" in \
        capsys.readouterr().err


def test_virtual_pacing_is_refused_on_a_real_bench(capsys, monkeypatch):
    import hil.bench.devices

    monkeypatch.setattr(hil.bench.devices, "open_bench", lambda *a, **k: pytest.fail("opened"))
    assert main(["run", str(SIX_CASE), "--bench", str(ROOT / "benches" / "example-real.toml"),
                 "--virtual"]) == 3
    assert "virtual pacing needs the simulated bench" in capsys.readouterr().err


def test_an_unwritable_log_directory_is_refused_before_any_device(tmp_path, capsys,
                                                                  monkeypatch):
    import hil.bench.devices

    monkeypatch.setattr(hil.bench.devices, "open_bench", lambda *a, **k: pytest.fail("opened"))
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["run", str(SIX_CASE), "--out", str(blocker / "logs")]) == 3
    assert "cannot write run logs" in capsys.readouterr().err


@pytest.mark.slow
def test_six_case_plan_at_switching_fidelity(tmp_path):
    outcome = execute(load_plan(SIX_CASE), sim_bench("switching"), out_dir=tmp_path)
    assert outcome.passed, [(r.case, r.direction) for r in outcome.results if not r.passed]
    assert all(math.isfinite(r.measurements["force_tracking_rms_pct"])
               for r in outcome.results)
