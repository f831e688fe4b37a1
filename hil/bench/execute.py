"""``hil run``: one plan on the bench, one MCAP log, a summary an engineer can trust.

Order of events: validate the plan and the bench file, check that the plan can pass on
this bench (:mod:`hil.bench.feasibility`: the envelope, the force limit, the supply poll
period) and that the log directory is writable and has room for the longest run the plan
may take (nothing is opened before that), open the devices, open the log, run the plan
through :class:`~hil.bench.session.BenchSession`, and whatever happens (a failed stroke,
a trip, Ctrl-C, SIGTERM) make the bench safe and finish the log.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import signal
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from drivers.hp6032a import SetpointRefused
from hil import __version__
from hil.bench.config import BenchConfig
from hil.bench.feasibility import (
    LOG_BYTES_PER_TICK,
    PlanBenchMismatch,
    check_plan_on_bench,
    log_bytes,
    max_run_s,
)
from hil.bench.force_control import ForceDemand
from hil.bench.interlocks import InterlockSet, refine
from hil.bench.run_record import outcome_record, planned_strokes
from hil.bench.safe_state import BUS_OFF_V, SAFE_BOUND_S, UNLOAD_BOUND_S, UNLOADED_N
from hil.bench.session import BenchSession, RunAborted, run_plan
from hil.logs.safety import faults_survived_text, safety_report
from hil.plans.criteria import verdict
from hil.plans.plan_file import PlanError
from hil.plans.safety import FAULT_KINDS

# The most run time a killed run may lose from its log [s] (hil.logs.writer closes a
# chunk at least this often): half the 0.5 s the issue allows.
FLUSH_PERIOD_S = 0.25


class SignalAbort:
    """While active, SIGTERM (and SIGINT) request an orderly abort by setting ``abort``:
    the loop notices within one tick, and the runner makes the bench safe and finishes
    the log. A second signal does nothing more (the making-safe must complete)."""

    def __init__(self, abort: threading.Event):
        self.abort = abort
        self._old: dict[int, object] = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, frame):
        self.abort.set()

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


class OutputError(OSError):
    """The log directory cannot be written, or has no room for the run (checked before
    any device is opened)."""


@dataclass
class RunOutcome:
    log_path: Path
    results: list = field(default_factory=list)  # StrokeResult
    checks: list = field(default_factory=list)  # Judgement of script checks
    timing_checks: list = field(default_factory=list)  # the plan's timing limits, whole run
    timing: dict = field(default_factory=dict)
    aborted: str = ""  # why the run stopped early ("" = it did not)
    input_error: bool = False  # the run stopped on a refused value (a script's call)
    safe_failures: list[str] = field(default_factory=list)
    trips: list[dict] = field(default_factory=list)  # interlock rows (BenchSession.trips)
    stopped_cases: list = field(default_factory=list)  # (case, trip) of stop_case trips
    safety: dict = field(default_factory=dict)  # hil.logs.safety.safety_report of the log
    # Real time: what the loop's thread ran on ("SCHED_FIFO 50", "normal (SCHED_FIFO 50
    # refused: ...)"); "" in virtual time, where scheduling does not matter.
    scheduling: str = ""

    @property
    def judgements(self) -> list:
        """Every judgement of the run: the strokes', the script's checks, the timing's."""
        return ([j for r in self.results for j in r.judgements] + list(self.checks)
                + list(self.timing_checks))

    @property
    def passed(self) -> bool:
        return (not self.aborted and not self.stopped_cases and bool(self.results or self.checks)
                and all(j.passed for j in self.judgements))

    @property
    def verdict(self) -> str:
        """PASSED; FAILED (timing) when only the bench loop's timing limits failed (the
        EMA's were all kept, but the run did not keep its declared deadlines); FAILED
        otherwise, or when the run was aborted or judged nothing."""
        if self.aborted or self.stopped_cases or not (self.results or self.checks):
            return "FAILED"
        return verdict(self.judgements, "PASSED", "FAILED")

    def summary(self) -> dict:
        return {"log": str(self.log_path), "passed": self.passed, "verdict": self.verdict,
                "aborted": self.aborted, "strokes": [r.as_dict() for r in self.results],
                "checks": [c.as_dict() for c in self.checks],
                "timing_checks": [c.as_dict() for c in self.timing_checks],
                "timing": self.timing, "scheduling": self.scheduling,
                "safe_failures": self.safe_failures, "trips": self.trips,
                "stopped_cases": [list(c) for c in self.stopped_cases],
                "safety": self.safety}


@dataclass(frozen=True)
class HostClock:
    """The host's clocks a run reads: ``wall_ns`` for the log's start time (every log time
    is that plus the run time), ``perf`` [s] for the loop's lateness and compute times,
    and ``sleep`` [s], the loop's wait (and the overrun burst fault's extra time).
    These are a virtual-time log's only wall-clock fields; a test injects fixed ones, and
    gives a real-time run a clock of its own so that the machine's speed plays no part."""

    wall_ns: Callable[[], int] = time.time_ns
    perf: Callable[[], float] = time.perf_counter
    sleep: Callable[[float], None] = time.sleep


def log_name(plan_name: str, now: float | None = None) -> str:
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(now))
    safe = "".join(c if c.isalnum() or c in "-_" else "-" for c in plan_name) or "plan"
    return f"{stamp}_{safe}.mcap"


def _metadata(plan, cfg: BenchConfig, prm, pacing: str) -> dict[str, dict[str, str]]:
    return {
        "plan": {"name": plan.name, "source": str(plan.source),
                 "description": plan.description or "", **planned_strokes(plan)},
        "bench": {"config": json.dumps(cfg.as_dict()), "simulated": str(cfg.simulated)},
        "parameters": {"source": prm.source,
                       "values": json.dumps({f"{s}.{k}": v for (s, k), v in
                                             sorted(prm.values.items())})},
        "software": {"name": "ema-hil", "version": __version__,
                     "python": platform.python_version()},
        # The simulation's only random numbers are its sensor noise ([simulation].noise,
        # "none" by default), drawn from this seed: a simulated run repeats exactly.
        "seed": {"seed": str(cfg.simulation.seed), "deterministic": str(cfg.simulated)},
        "pacing": {"pacing": pacing},
    }


def execute(plan, cfg: BenchConfig, *, pacing: str = "virtual", out_dir: str | Path = "logs",
            progress=None, overrun_limit: int | None = None, log_path: str | Path | None = None,
            plant_params=None, extra_metadata: Mapping[str, Mapping[str, str]] | None = None,
            host_clock: HostClock | None = None, log_tee=None) -> RunOutcome:
    """Run ``plan`` (a loaded TOML or script plan) on the bench ``cfg``.

    The log goes to ``log_path`` if given, else to a time-stamped name in ``out_dir``.
    ``plant_params`` (simulation only): the plant the simulated world runs, when it is not
    the bench file's parameter file; the log's ``parameters`` record and attachment stay
    that file's (``hil synth``: the nominal file, the truth hidden). ``extra_metadata``:
    more metadata records. ``host_clock``: the host's clocks (:class:`HostClock`).
    ``log_tee``: the run log's tee (``RunLog(tee=...)``, e.g. ``LiveView.offer``).
    """
    from hil.bench.devices import open_bench
    from hil.logs.writer import RunLog
    from sim_targets.ema import load

    prm = load(cfg.simulation.params or None)  # the EMA data and the landing-gear geometry
    check_plan_on_bench(plan, cfg, prm)
    if pacing == "virtual" and not cfg.simulated:
        raise PlanBenchMismatch(
            f"virtual pacing needs the simulated bench; {cfg.source} has real devices, which "
            "run in real time (drop --virtual)")
    clock = host_clock or HostClock()
    out = Path(log_path) if log_path is not None else Path(out_dir) / log_name(plan.name)
    _check_log_dir(out.parent, plan, cfg)
    suffix = Path(plan.source).suffix
    attachments = [(Path(plan.source).name, plan.text.encode(),
                    "application/toml" if suffix == ".toml" else "text/x-python"),
                   (Path(prm.source).name, Path(prm.source).read_bytes(), "application/toml")]
    if cfg.source and Path(cfg.source).is_file():
        attachments.append((Path(cfg.source).name, Path(cfg.source).read_bytes(),
                            "application/toml"))
    outcome = RunOutcome(out)
    abort = threading.Event()
    # From the first device opened to the last one closed, SIGINT/SIGTERM only *request*
    # an abort: a second Ctrl-C must not cut the making-safe or the log's end short.
    armed = InterlockSet(refine(cfg.interlocks, getattr(plan, "interlocks", ())))
    faults = tuple(getattr(plan, "faults", ()))
    with SignalAbort(abort):
        bench = open_bench(cfg, plant_params=plant_params, faults=faults)
        try:
            with RunLog(out, start_epoch_ns=clock.wall_ns(), flush_period_s=FLUSH_PERIOD_S,
                        metadata={**_metadata(plan, cfg, prm, pacing), **(extra_metadata or {})},
                        attachments=attachments, tee=log_tee) as log:
                session = BenchSession(bench, log, demand=ForceDemand.from_params(prm),
                                       kx=rod_travel_per_rad(prm), pacing=pacing,
                                       rate_hz=cfg.loop.rate_hz,
                                       overrun_limit=overrun_limit or cfg.loop.overrun_limit,
                                       rt_priority=cfg.loop.rt_priority,
                                       spin_s=cfg.loop.spin_us * 1e-6,
                                       force_cfg=cfg.force_control, progress=progress,
                                       abort=abort, host_clock=clock.perf,
                                       host_sleep=clock.sleep,
                                       interlocks=armed, faults=faults)
                try:
                    _run(session, plan, outcome, log, cfg, pacing)
                finally:
                    session.loop.close()
        finally:
            bench.close()
    outcome.safety = safety_report(
        out, [(f.text(), f.at_s, FAULT_KINDS[f.kind].caught_by) for f in faults],
        safe_bound_s=SAFE_BOUND_S, unload_bound_s=UNLOAD_BOUND_S, unloaded_n=UNLOADED_N,
        bus_off_v=BUS_OFF_V)
    return outcome


def _check_log_dir(folder: Path, plan, cfg: BenchConfig) -> None:
    """The log directory can be written and has room for the longest run ``plan`` may
    take (:func:`hil.bench.feasibility.log_bytes`): a log that fills the disk mid-run
    would end the run with the servo loaded and the record cut."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".hil-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        free = shutil.disk_usage(folder).free
    except OSError as exc:
        raise OutputError(f"cannot write run logs to {folder}: {exc.strerror or exc}") from None
    need = log_bytes(plan, cfg)
    if free < need:
        bound = "up to" if hasattr(plan, "cases") else "at least"
        raise OutputError(
            f"{folder} has {free / 1e6:.1f} MB free, but this run may write {bound} "
            f"{need / 1e6:.1f} MB of log ({plan.source}: {bound} {max_run_s(plan, cfg):.0f} s "
            f"of run at {cfg.loop.rate_hz:g} Hz, ~{LOG_BYTES_PER_TICK} B per tick); free some "
            "space or choose another --out")


def _run(session: BenchSession, plan, outcome: RunOutcome, log, cfg: BenchConfig,
         pacing: str) -> None:
    """The plan, then (whatever happened) the safe state, the verdicts and the timing."""
    log.event(0.0, 2, f"run of {plan.name} ({'simulation' if cfg.simulated else 'bench'}, "
                      f"{pacing} pacing)")
    try:
        if hasattr(plan, "run"):
            plan.run(session)  # a scripted plan
        else:
            run_plan(session, plan)
    except (RunAborted, KeyboardInterrupt) as exc:
        outcome.aborted = str(exc) or "interrupted"
    except (PlanError, SetpointRefused) as exc:  # a script asked for something refused
        outcome.aborted = str(exc)
        outcome.input_error = True
    except Exception as exc:  # a trip, a device error: safe first, then report
        outcome.aborted = f"{type(exc).__name__}: {exc}"
    finally:
        t_stop = session.t  # the plan's end, or the abort
        # The one safe-state sequence (hil/bench/safe_state.py): begun where a trip
        # happened (steps 1-3), else now; then recorded until the bench is quiet.
        session.safe_state.begin(outcome.aborted or "end of run")
        session.safe_state.settle()
        outcome.safe_failures = list(session.safe_state.failures)
        if outcome.aborted:
            log.event(session.t, 4, f"run aborted: {outcome.aborted}; bench made safe "
                                    "(load off, EMA stopped, supply output off)"
                                    + (f"; FAILED: {'; '.join(outcome.safe_failures)}"
                                       if outcome.safe_failures else ""))
        outcome.trips = session.trips
        outcome.stopped_cases = session.stopped_cases
        outcome.results = session.results
        outcome.checks = session.checks
        outcome.timing_checks = session.judge_timing()
        outcome.timing = session.timing.summary()
        tm = outcome.timing
        log.metadata("timing", {k: f"{v:.6g}" for k, v in tm.items()})
        log.metadata("outcome", outcome_record(outcome, t_stop))
        if pacing == "realtime":
            outcome.scheduling = session.loop.scheduling
        sched = f", {outcome.scheduling} scheduling" if outcome.scheduling else ""
        log.event(session.t, 2, f"loop timing ({pacing}{sched}): {loop_timing_text(tm)}")
        log.event(session.t, 2 if outcome.passed else 3,
                  f"run {outcome.verdict}: "
                  f"{sum(r.passed for r in outcome.results)}/{len(outcome.results)} strokes "
                  "passed" + (f", {sum(c.passed for c in outcome.checks)}/"
                              f"{len(outcome.checks)} checks" if outcome.checks else ""))
        session.safe_state.finish()  # the last record of the log


def loop_timing_text(tm: dict) -> str:
    """One line of the loop's timing summary (:meth:`TimingStats.summary`)."""
    text = (f"{tm['ticks']} ticks, lateness p50/p99/p99.9/max {tm['lateness_p50_us']:.0f}/"
            f"{tm['lateness_p99_us']:.0f}/{tm['lateness_p999_us']:.0f}/"
            f"{tm['lateness_max_us']:.0f} us, compute p50/p99/max "
            f"{tm['compute_p50_us']:.0f}/{tm['compute_p99_us']:.0f}/"
            f"{tm['compute_max_us']:.0f} us, {tm['overruns']} overruns, "
            f"{tm['missed_deadlines']} missed deadlines ({tm['missed_pct']:.3g} %)")
    if tm.get("wall_s"):
        text += f", {tm['run_s']:.3f} s of run in {tm['wall_s']:.3f} s of wall clock"
    return text


def rod_travel_per_rad(prm) -> float:
    """Rod travel per motor radian [m/rad] of the parameter set ``prm`` (gear ratio and
    screw lead): what the force loop's feed-forward turns a motor speed into."""
    return float(prm["transmission", "screw_lead"]
                 / (2.0 * math.pi * prm["transmission", "gear_ratio"]))


def safety_lines(outcome: RunOutcome) -> list[str]:
    """The run summary's safety rows: each interlock trip or warning, each safe-state
    sequence as the log shows it (trip to safe, to unloaded, supply off) and, when the plan
    inserted faults, ``faults survived N/N``."""
    out = [f"interlock {t['interlock']} ({t['action']}, priority {t['priority']}) at "
           f"{t['t_s']:.3f} s: {t['message']}" for t in outcome.trips]
    rep = outcome.safety or {}
    for s in rep.get("sequences", []):
        out.append(f"safe state after {s['reason'][:60]} at {s['trip_t_s']:.3f} s: steps 1-3 "
                   f"in {s['safe_s'] * 1e3:.0f} ms, load < {UNLOADED_N:g} N in "
                   f"{s['unload_s'] * 1e3:.0f} ms, supply "
                   f"{'off' if s['supply_off'] else 'NOT seen off'}"
                   + ("" if s["within_bound"] else " (OUTSIDE the bound)"))
    text = faults_survived_text(rep) if rep else ""
    return out + ([text] if text else [])
