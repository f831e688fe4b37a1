"""Real-time pacing that keeps its promise, on an injected clock (no test here depends on
the machine's speed): the simulated world follows the wall clock, deadlines missed are
counted, a declared timing bound is judged, and an on-time real-time run is the
virtual-time run sample for sample."""

from __future__ import annotations

import pytest
from fake_time import FakeTime

from hil.bench.execute import RunOutcome
from hil.bench.loop import Loop, OverrunAbort
from hil.bench.session import StrokeResult
from hil.logs.reader import iter_messages
from hil.perf.scenario import sim_config, sim_session
from hil.plans.criteria import Limit

PERIOD = 1e-3


def _session(tmp_path, pacing, ft: FakeTime | None, cost=lambda tick: 0.0):
    """A simulated-bench session (averaged plant) whose loop runs on ``ft``; each world
    tick costs ``cost(n)`` seconds of it (n: world ticks so far)."""
    ctx = sim_session(sim_config("averaged"), pacing=pacing, log_dir=tmp_path,
                      overrun_limit=1_000_000)
    session = ctx.__enter__()
    if ft is not None:
        session.loop.clock, session.loop.sleep = ft.clock, ft.sleep
        n = [0]

        def hook(t):
            n[0] += 1
            ft.spend(cost(n[0]))
        session.bench.world.add_tick_hook(hook)
    return ctx, session


def _payloads(path):
    return [(topic, msg) for topic, _, msg in iter_messages(
        path, topics=("/ema/state", "/load/force", "/supply", "/case"))]


def test_an_on_time_realtime_run_is_the_virtual_run(tmp_path):
    logs = {}
    for pacing, ft in (("virtual", None), ("realtime", FakeTime())):
        ctx, s = _session(tmp_path / pacing, pacing, ft, cost=lambda n: 300e-6)
        try:
            s.supply(28.0, 30.0, settle_s=0.05)
            s.stroke("extend", 1.0, timeout_s=0.2, limits=(Limit("loop_missed_pct",
                                                                  high=0.1),))
            tm = s.timing.summary()
        finally:
            ctx.__exit__(None, None, None)
        logs[pacing] = (_payloads(tmp_path / pacing / "bench.mcap"), tm, s)
    (v, tv, sv), (r, tr, sr) = logs["virtual"], logs["realtime"]
    assert tv["slots"] == tv["ticks"] == tr["ticks"]
    assert len(v) > 1000 and v == r
    assert tr["missed_deadlines"] == 0 and tr["overruns"] == 0
    assert tr["lateness_max_us"] < 5.0  # the spin ends within a few clock readings
    assert sr.results[0].measurements["loop_missed_pct"] == 0.0
    assert sr.results[0].verdict == sv.results[0].verdict


def test_late_ticks_advance_the_world_by_the_time_that_really_passed(tmp_path):
    ft = FakeTime()
    # Every 40th world tick takes 2.5 ms: the loop overruns and skips deadlines.
    ctx, s = _session(tmp_path, "realtime", ft,
                      cost=lambda n: 2.5e-3 if n % 40 == 0 else 200e-6)
    try:
        t_start = s.t
        s.wait(0.5)
        st = s.loop.stats
        tm = st.summary()
        world_s = s.t - t_start
    finally:
        ctx.__exit__(None, None, None)
    assert tm["missed_deadlines"] > 0 and tm["overruns"] > 0
    # The world stood for every slot, skipped or not: it never falls behind the clock.
    assert world_s == pytest.approx(tm["slots"] * PERIOD, abs=PERIOD + 1e-9)
    assert abs(world_s - tm["wall_s"]) <= PERIOD
    assert tm["ticks"] + tm["missed_deadlines"] == tm["slots"]
    assert tm["missed_pct"] == pytest.approx(100.0 * tm["missed_deadlines"] / tm["slots"])
    timing = list(iter_messages(tmp_path / "bench.mcap", topics=("/loop/timing",)))
    assert timing[-1][2]["missed"] == tm["missed_deadlines"]


def test_a_broken_timing_bound_is_fail_timing_for_the_stroke_and_the_run(tmp_path):
    ft = FakeTime()
    ctx, s = _session(tmp_path, "realtime", ft,
                      cost=lambda n: 2.5e-3 if n % 25 == 0 else 100e-6)
    try:
        s.supply(28.0, 30.0, settle_s=0.05)
        res = s.stroke("extend", 1.0, timeout_s=0.3, limits=(
            Limit("loop_missed_pct", high=0.1), Limit("stroke_mm", high=300.0)))
        whole = s.judge_timing()
    finally:
        ctx.__exit__(None, None, None)
    m = res.measurements
    assert m["loop_missed_pct"] > 0.1 and m["loop_overruns"] > 0
    assert res.verdict == "FAIL (timing)" and not res.passed
    assert [(j.name, j.passed) for j in whole] == [("loop_missed_pct", False)]
    out = RunOutcome(tmp_path / "x.mcap", results=[res], timing_checks=whole)
    assert not out.passed and out.verdict == "FAILED (timing)"
    # A failure of the EMA's own limits is a plain FAIL, whatever the timing did.
    both = StrokeResult("c", "extend", 1.0, 28.0, m, [
        *res.judgements, Limit("stroke_mm", high=1.0).judge(m["stroke_mm"])])
    assert both.verdict == "FAIL"


def test_virtual_time_has_no_lateness_and_passes_the_bound(tmp_path):
    ctx, s = _session(tmp_path, "virtual", None)
    try:
        s.supply(28.0, 30.0, settle_s=0.05)
        res = s.stroke("extend", 1.0, timeout_s=0.1, limits=(Limit("loop_missed_pct",
                                                                  high=0.1),))
        whole = s.judge_timing()
    finally:
        ctx.__exit__(None, None, None)
    assert res.measurements["loop_missed_pct"] == 0.0 and res.passed
    assert res.measurements["loop_lateness_p99_us"] == 0.0
    assert all(j.passed for j in whole)


def test_the_overrun_abort_names_the_lateness_that_tripped_it():
    ft = FakeTime()

    def tick(timing):  # on time, then 3 ms of work in a 1 ms period
        ft.spend(0.0002 if timing.index < 3 else 0.003)
        return timing.index < 100

    loop = Loop(1000.0, "realtime", overrun_limit=4, spin_s=0.0, clock=ft.clock,
                sleep=ft.sleep)
    try:
        with pytest.raises(OverrunAbort, match=r"4 consecutive overruns at 1000 Hz: the "
                           r"last tick ended 2\d\d\d us after the next one was due \(it "
                           r"started \d+ us late and computed for 3\d\d\d us"):
            loop.run(tick)
        # The count starts afresh: a run-on to make the bench safe is not aborted at once.
        assert loop.run(lambda timing: False).overruns == 4
    finally:
        loop.close()  # the garbage collector back for the tests after this one


def test_a_tick_that_starts_a_period_late_counts_its_missed_slots():
    ft = FakeTime()
    slots = []

    def tick(timing):
        slots.append(timing.slots)
        return len(slots) < 6

    def late_sleep(seconds):  # the process is not scheduled for 3.5 ms once
        ft.sleep(seconds + (3.5e-3 if len(slots) == 3 else 0.0))

    loop = Loop(1000.0, "realtime", spin_s=0.0, clock=ft.clock, sleep=late_sleep)
    try:
        stats = loop.run(tick)
    finally:
        loop.close()
    assert slots == [1, 1, 1, 4, 1, 1]  # the late tick stands for the 3 it replaced too
    assert stats.missed_deadlines == 3 and stats.overruns == 0
    assert stats.slots == 9


def test_idle_housekeeping_runs_between_ticks_only_when_there_is_time():
    """Real time: the loop's idle call (the run log's chunk close) runs after a tick that
    left at least idle_min_s of the period, before the wait, never after one that did
    not, and never in virtual time; what it takes comes out of the wait."""
    ft = FakeTime()
    calls = []

    def tick(timing):  # quick ticks, but the 4th and 5th take 0.8 ms of the 1 ms
        ft.spend(0.0008 if timing.index in (3, 4) else 0.0001)
        return timing.index < 7

    def idle():
        calls.append(round((ft.now - 1000.0) * 1e3, 1))
        ft.spend(0.0003)  # a chunk's zstd

    loop = Loop(1000.0, "realtime", spin_s=0.0, clock=ft.clock, sleep=ft.sleep, idle=idle)
    try:
        stats = loop.run(tick)
    finally:
        loop.close()
    # 8 ticks; no time to spare after ticks 3 and 4, and the last one ends the run
    assert calls == [0.1, 1.1, 2.1, 5.1, 6.1]
    assert stats.overruns == 0 and stats.missed_deadlines == 0
    assert max(stats.lateness_us) < 10.0  # 0.1 + 0.3 ms of 1 ms: the deadlines held
    virtual = []
    Loop(1000.0, "virtual", idle=lambda: virtual.append(1)).run(lambda t: t.index < 5)
    assert virtual == []


class FakeScheduler:
    """Stands in for the kernel's scheduler calls (no test may put the test process on
    SCHED_FIFO: it would starve the other worker on a 2-core machine)."""

    def __init__(self, refuse: bool) -> None:
        self.refuse = refuse
        self.calls: list[tuple[int, int, int]] = []

    def install(self, monkeypatch) -> None:
        import os

        monkeypatch.setattr(os, "sched_getscheduler", lambda pid: os.SCHED_OTHER)
        monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(0))
        monkeypatch.setattr(os, "sched_setscheduler", self.set)

    def set(self, pid, policy, param) -> None:
        if self.refuse:
            raise PermissionError(1, "Operation not permitted")
        self.calls.append((pid, policy, param.sched_priority))


def _three_ticks(loop: Loop) -> None:
    loop.run(lambda timing: timing.index < 2)


def test_rt_priority_puts_the_loop_on_sched_fifo_and_close_restores_it(monkeypatch):
    import os

    sched = FakeScheduler(refuse=False)
    sched.install(monkeypatch)
    ft = FakeTime()
    loop = Loop(1000.0, "realtime", spin_s=0.0, clock=ft.clock, sleep=ft.sleep,
                rt_priority=50)
    try:
        _three_ticks(loop)
        _three_ticks(loop)  # a second phase of the session does not ask again
        assert sched.calls == [(0, os.SCHED_FIFO, 50)]
        assert loop.scheduling == "SCHED_FIFO 50" and not loop.scheduling_refused
    finally:
        loop.close()
    assert sched.calls[-1] == (0, os.SCHED_OTHER, 0)
    loop.close()  # closing twice restores once
    assert len(sched.calls) == 2


def test_a_refused_rt_priority_is_reported_and_the_run_goes_on(monkeypatch):
    FakeScheduler(refuse=True).install(monkeypatch)
    ft = FakeTime()
    loop = Loop(1000.0, "realtime", spin_s=0.0, clock=ft.clock, sleep=ft.sleep,
                rt_priority=50)
    try:
        _three_ticks(loop)
    finally:
        loop.close()
    assert loop.stats.summary()["ticks"] == 3
    assert loop.scheduling_refused
    assert loop.scheduling.startswith("normal (SCHED_FIFO 50 refused:")
    assert "Operation not permitted" in loop.scheduling


def test_rt_priority_is_ignored_in_virtual_time_and_at_zero(monkeypatch):
    sched = FakeScheduler(refuse=False)
    sched.install(monkeypatch)
    for pacing, prio in (("virtual", 50), ("realtime", 0)):
        ft = FakeTime()
        loop = Loop(1000.0, pacing, spin_s=0.0, clock=ft.clock, sleep=ft.sleep,
                    rt_priority=prio)
        try:
            _three_ticks(loop)
        finally:
            loop.close()
        assert loop.scheduling == "normal"
    assert sched.calls == []
