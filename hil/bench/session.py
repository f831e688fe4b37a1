"""The runner: a plan's cases on the bench, through the drivers, into one run log.

:class:`BenchSession` is the bench API that plans use, scripted or TOML alike:
``supply(vdc, current_limit_a)``, ``stroke(direction, nz, ...)``, ``wait(s)``,
``ambient(t_c)``, ``check(name, value, ...)``, ``safe()``. Each call runs the bench loop
(:mod:`hil.bench.loop`) until its phase is over; every tick the loop reads the ACU and
the load servo, checks the interlocks, closes the force loop, commands the valve and
logs. A TOML plan is turned into those same calls (:func:`run_plan`), so both kinds run
through one runner and land in one log.

A stroke, as on the bench of seed 000 section 3:

1. **arm**: close the servo's bypass and ramp the force demand in to ``Nz * F_1g(x_a)``
   with the EMA braked;
2. **move**: command the ACU over CAN, track the load, until the ACU reports the end of
   stroke (brake on) or the timeout;
3. **judge**: reduce the stroke's ticks to its measurements, judge the declared limits;
4. **unload**: ramp the demand out and open the bypass.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from drivers.acu import AcuCmd, AcuMode, DriveMode
from drivers.hp6032a import Status
from hil.bench.config import LoopConfig
from hil.bench.force_control import ForceControlConfig, ForceController, ForceDemand
from hil.bench.interlocks import InterlockSet, Reading, Trip, refine
from hil.bench.loop import Loop, OverrunAbort, TickTiming
from hil.bench.safe_state import SafeState
from hil.bench.stroke_trace import ACU_MOVING, StrokeTrace, stroke_measurements
from hil.plans.criteria import TIMING, Limit, judge_all, verdict
from hil.plans.plan_file import check_range
from hil.plans.safety import OVERRUN_INTERLOCK
from sim_targets.ema.effects import AMBIENT_C

RPM_TO_RAD_S = 2.0 * math.pi / 60.0
ARM_S = 0.3  # force ramp-in with the EMA braked [s]
UNLOAD_S = 0.3  # force ramp-out after the stroke [s]
END_SETTLE_S = 0.1  # after the brake engages, before judging [s]
SUPPLY_TIMEOUT_S = 5.0  # for the supply to reach CV at its setpoint [s]
CV_TOLERANCE = 0.01  # |VOUT - VSET| / VSET that counts as settled


# The modes' names as the log spells them (an enum's .name is a property lookup, twice a
# tick). One table per enum: IntEnum members of equal value are equal keys.
_DRIVE_NAMES = {m: m.name for m in DriveMode}
_ACU_NAMES = {m: m.name for m in AcuMode}


class RunAborted(RuntimeError):
    """The operator stopped the run (Ctrl-C, SIGTERM) or a phase could not finish."""


@dataclass
class StrokeResult:
    case: str
    direction: str
    nz: float
    vdc: float
    measurements: dict[str, float]
    judgements: list = field(default_factory=list)  # plan.Judgement

    @property
    def passed(self) -> bool:
        return all(j.passed for j in self.judgements)

    @property
    def verdict(self) -> str:
        """PASS, FAIL, or FAIL (timing) when only the loop's timing limits failed."""
        return verdict(self.judgements)

    def as_dict(self) -> dict:
        return {"case": self.case, "direction": self.direction, "nz": self.nz,
                "vdc": self.vdc, "passed": self.passed, "verdict": self.verdict,
                "measurements": self.measurements,
                "judgements": [j.as_dict() for j in self.judgements]}


class BenchSession:
    """The bench API of a run: what plans call. Owns the force loop and the log."""

    def __init__(self, bench, log, *, demand: ForceDemand, kx: float,
                 force_cfg: ForceControlConfig | None = None, pacing: str = "virtual",
                 rate_hz: float = 1000.0, overrun_limit: int = 10, rt_priority: int = 0,
                 spin_s: float = LoopConfig.spin_us * 1e-6,
                 interlocks: InterlockSet | None = None,
                 progress: Callable[[dict], None] | None = None,
                 abort: threading.Event | None = None,
                 host_clock: Callable[[], float] | None = None,
                 host_sleep: Callable[[float], None] | None = None, faults=()):
        self.bench = bench
        self.log = log
        self.demand = demand
        self.kx = kx  # rod travel per motor radian [m/rad] (gear ratio and screw lead)
        # host_clock [s]: the loop's lateness and compute-time clock (perf_counter), and
        # host_sleep its wait (time.sleep); a test injects a fixed clock to make a
        # virtual-time log reproducible byte for byte, or both to pace in a time of its own.
        log_idle = getattr(log, "idle", None)  # a RunLog's housekeeping between ticks
        self.loop = Loop(rate_hz, pacing, overrun_limit, spin_s=spin_s, rt_priority=rt_priority,
                         idle=(lambda: log_idle(1.0 / rate_hz)) if log_idle else None,
                         **({"clock": host_clock} if host_clock is not None else {}),
                         **({"sleep": host_sleep} if host_sleep is not None else {}))
        self.dt = self.loop.period
        self.fc = ForceController(force_cfg or ForceControlConfig(), self.dt)
        self.interlocks = interlocks if interlocks is not None else InterlockSet(refine(()))
        self.interlocks.record = self._record_trip
        self.trips: list[dict] = []  # every trip, warning and unavailable check, in order
        self.safe_state = SafeState(self)
        # The bench computer's own faults (hil.plans.safety overrun_burst): (from, to [s]
        # of run time, extra time per tick [s]); the simulated bench inserts the others.
        self._bursts = tuple((f.at_s, f.end_s, f.params["sleep_ms"] * 1e-3)
                             for f in faults if f.kind == "overrun_burst")
        self._realtime = pacing == "realtime"
        self._onsets = sorted(faults, key=lambda f: f.at_s)  # to log as they begin
        self._piston_area = self.fc.cfg.piston_area  # [m^2] the rig's nominal cylinder
        self.fb = None  # latest AcuState
        self._last_load = None  # latest LoadSample
        self.progress = progress
        self.results: list[StrokeResult] = []
        self.checks: list = []  # Judgements of script-level check() calls
        # Timing limits the plan declared on its strokes, judged over the whole run too.
        self.timing_limits: dict[tuple, Limit] = {}
        self.timing = self.loop.stats  # the whole session's (the loop is persistent)
        self.tripped = ""  # why the bench was made safe mid-plan ("" = it was not)
        self.stopped_cases: list[tuple[str, str]] = []  # (case, trip) of stop_case trips
        self.t0 = bench.clock()
        self.abort_requested = abort if abort is not None else threading.Event()
        # Force-loop state driven by the phases.
        self.nz = 0.0
        self.load_scale = 0.0  # 0..1 ramp of the demand
        self.loaded = False  # bypass closed, force loop in control
        self._trace: StrokeTrace | None = None
        self._moving = False
        self._case = ""
        self._stroke = ""
        self.ambient_c: float | None = None  # declared by the plan (None: the lab's 20 C)
        self._last_supply_t = -1.0
        self._supply = None  # latest SupplySample
        self._vset_programmed: float | None = None  # the last VSET this session sent
        self._ticks = 0

    # --- time and the loop ------------------------------------------------------------
    @property
    def t(self) -> float:
        """Run time [s]: simulated time in simulation, wall time on hardware."""
        return self.bench.clock() - self.t0

    def _run(self, until: Callable[[], bool], timeout_s: float, what: str) -> bool:
        """Run the loop until ``until()`` is true (True) or ``timeout_s`` passed (False)."""
        if self.tripped:
            raise RunAborted(f"the bench was made safe earlier ({self.tripped}); "
                             f"refusing {what}")
        self.safe_state.reopen()
        t_stop = self.t + timeout_s
        done = [False]

        def tick(timing: TickTiming) -> bool:
            if self.abort_requested.is_set():
                raise RunAborted(f"stopped by the operator during {what}")
            self._tick(timing)
            if until():
                done[0] = True
                return False
            return self.t < t_stop - 1e-9

        try:
            self.loop.run(tick)
        except BaseException as exc:
            # Safe where it happens: a script that catches the trip must not go on with
            # the servo loaded.
            reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            if isinstance(exc, OverrunAbort):
                self._record_trip(self.t, None, str(exc))
            self.safe_state.begin(reason)
            if isinstance(exc, Trip) and exc.action == "stop_case":
                self.safe_state.settle()  # the case ends here; the plan may go on
            else:
                self.tripped = reason  # every later bench call is refused
            raise
        return done[0]

    def _record(self, until: Callable[[], bool], timeout_s: float) -> bool:
        """The safe state's recording: the loop until ``until()`` or ``timeout_s``, with
        the interlocks paused and overruns counted but not aborting (a late tick must
        not cut the record of the safe state short)."""
        t_stop = self.t + timeout_s
        done = [False]

        def tick(timing: TickTiming) -> bool:
            self._tick(timing)
            if until():
                done[0] = True
                return False
            return self.t < t_stop - 1e-9

        self.interlocks.paused = True
        try:
            self.loop.run(tick, abort_on_overrun=False)
        finally:
            self.interlocks.paused = False
        return done[0]

    def _record_trip(self, t: float, armed, message: str) -> None:
        """A trip, warning or unavailable check (``armed`` None: the loop's overrun abort):
        an event, a /interlock record, a row of the run summary."""
        if armed is None:
            name, action, priority = OVERRUN_INTERLOCK, "abort_run", 1
        else:
            name, priority = armed.name, armed.priority
            action = "unavailable" if armed.unavailable == message else armed.action
        row = {"t_s": t, "interlock": name, "action": action, "priority": priority,
               "message": message, "case": self._case}
        self.trips.append(row)
        self.log.write("/interlock", t, {k: row[k] for k in ("t_s", "interlock", "action",
                                                              "priority", "message")})
        level = {"warn": 3, "unavailable": 3}.get(action, 4)
        self.log.event(t, level, f"interlock {name} ({action}, priority {priority}): "
                                 f"{message}")

    def _tick(self, timing: TickTiming) -> None:
        b = self.bench
        b.step_in(timing.slots)
        fb = self.fb = b.acu.feedback()
        ls = self._last_load = b.load.read()
        sample = b.monitor.latest() if b.monitor is not None else None
        new_supply = sample is not None and sample.t_monotonic != self._last_supply_t
        if new_supply:
            self._supply = sample
            self._last_supply_t = sample.t_monotonic
        now = b.clock()
        t = now - self.t0  # self.t, read once
        x_a = ls.position_m  # the bench's own LVDT
        f_dem = self.load_scale * self.demand(self.nz, x_a) if self.loaded else 0.0
        if not self.interlocks.paused:
            sup = self._supply
            self.interlocks.check(b, Reading(
                t, ls.force_n, f_dem if self.loaded else None, x_a, fb.position_m,
                fb.speed_rpm, fb.phase_current_arms, fb.idc_a, fb.status, sup,
                now - sup.t_monotonic if sup is not None else math.inf, ls.status,
                ls.pressures_pa, ls.estop_open, timing.lateness_us, self._moving))
        while self._onsets and t >= self._onsets[0].at_s - 1e-9:
            self.log.event(t, 3, f"fault inserted (simulation): {self._onsets.pop(0).text()}")
        if self._bursts and self._realtime:
            for t_from, t_to, extra in self._bursts:
                if t_from - 1e-9 <= t < t_to - 1e-9:
                    self.loop.sleep(extra)  # the bench computer's overrun burst (a fault)

        v_rod = fb.speed_rpm * RPM_TO_RAD_S * self.kx  # + extending (seed eq. 13)
        if self.loaded:
            valve = self.fc.update(f_dem, ls.force_n, v_rod)
        else:
            valve = 0.0
            self.fc.reset()
        b.load.set_valve(valve)
        b.step_out()  # the command leaves in the tick it was computed from

        log = self.log
        log.write("/ema/state", t, {
            "t_s": t, "position_mm": fb.position_m * 1e3, "speed_rpm": fb.speed_rpm,
            "phase_current_a": list(fb.phase_current_a),
            "phase_current_arms": fb.phase_current_arms,
            "drive_mode": _DRIVE_NAMES[fb.drive_mode], "acu_mode": _ACU_NAMES[fb.acu_mode],
            "v_dem_v": fb.v_dem_v,
            "speed_demand_rpm": fb.speed_demand_rpm, "vdc_v": fb.vdc_v, "idc_a": fb.idc_a})
        lf = {"t_s": t, "demand_n": f_dem, "actual_n": ls.force_n,
              "error_n": f_dem - ls.force_n, "valve_cmd": valve,
              "valve_ff": self.fc.last_ff if self.loaded else 0.0,
              "bypass_open": not self.loaded, "rod_position_mm": x_a * 1e3}
        if ls.pressures_pa is not None:
            p_a, p_b = ls.pressures_pa
            lf["pressure_force_n"] = (p_a - p_b) * self._piston_area
        log.write("/load/force", t, lf)
        log.write("/loop/timing", t, {"t_s": t, "compute_us": timing.compute_us,
                                      "lateness_us": timing.lateness_us,
                                      "overruns": timing.overruns, "tick": timing.index,
                                      "missed": timing.missed})
        if new_supply:
            sts = sample.status
            log.write("/supply", t, {"t_s": t, "voltage_v": sample.voltage_v,
                                     "current_a": sample.current_a, "status": int(sts),
                                     "flags": [f.name for f in Status if f in sts]})
        tr = self._trace
        if tr is not None:
            tr.add(t, fb.position_m, fb.speed_rpm, fb.speed_demand_rpm,
                   fb.phase_current_arms, fb.vdc_v, fb.idc_a, float(fb.drive_mode), f_dem,
                   ls.force_n, 1.0 if self._moving else 0.0,
                   1.0 if fb.acu_mode in ACU_MOVING else 0.0)  # in NAMES order
            if self._moving:
                tr.lateness_us.append(timing.lateness_us)
                if new_supply:
                    tr.supply_v.append(sample.voltage_v)
                    tr.supply_i.append(sample.current_a)
        self._ticks += 1
        if self.progress is not None and self._ticks % 50 == 0:
            self.progress({"t_s": t, "case": self._case, "stroke": self._stroke,
                           "position_mm": fb.position_m * 1e3, "speed_rpm": fb.speed_rpm,
                           "force_n": ls.force_n, "moving": self._moving})

    def _phase(self, phase: str, nz: float = 0.0, vdc: float = 0.0) -> None:
        msg = {"t_s": self.t, "case": self._case, "stroke": self._stroke, "phase": phase,
               "nz": nz, "vdc_v": vdc}
        if self.ambient_c is not None:  # only a plan that states one: old logs unchanged
            msg["ambient_c"] = self.ambient_c
        self.log.write("/case", self.t, msg)

    def ambient(self, ambient_c: float) -> None:
        """The ambient of what follows [degC] (plan range ``ambient_c``), in every /case
        message from now on. In simulation the EMA is soaked there; this bench drives no
        climatic chamber, so on hardware the log's events say the lab's must hold it."""
        self.ambient_c = check_range("ambient_c", ambient_c)
        world = getattr(self.bench, "world", None)
        if world is not None:
            world.set_ambient(self.ambient_c)
            self.log.event(self.t, 2, f"ambient {ambient_c:g} C (the simulated EMA soaked)")
        else:
            self.log.event(self.t, 3, f"ambient {ambient_c:g} C declared by the plan: this "
                                      "bench drives no climatic chamber; the lab's must hold it")

    # --- the API plans use ------------------------------------------------------------
    def supply(self, vdc: float, current_limit_a: float, settle_s: float = 0.5) -> None:
        """Program the supply (ISET, VSET, output on) and wait for CV at VSET, then
        ``settle_s`` more. Out-of-range values are refused by the driver before
        anything is sent."""
        if self.abort_requested.is_set():
            raise RunAborted("stopped by the operator before the supply was set")
        if self.tripped:
            raise RunAborted(f"the bench was made safe earlier ({self.tripped})")
        self.safe_state.reopen()
        self.interlocks.reset()
        psu = self.bench.supply
        psu.check_setpoints(vdc, current_limit_a)
        # The order that never programs more than either case asks: a lower voltage goes
        # first (e.g. 32.2 V / 30 A -> 14 V / 40 A passes through 14 V / 30 A, not
        # 32.2 V / 40 A, beyond the 1 kW envelope), a higher one last.
        if vdc < (self._vset_programmed or 0.0):
            psu.set_voltage(vdc)
            psu.set_current(current_limit_a)
        else:
            psu.set_current(current_limit_a)
            psu.set_voltage(vdc)
        self._vset_programmed = vdc
        psu.output(True)
        self.log.event(self.t, 2, f"supply {vdc:g} V, limit {current_limit_a:g} A")
        self._log_program(vdc, current_limit_a, True)

        def settled() -> bool:
            s = self._supply
            return (s is not None and Status.CV in s.status
                    and abs(s.voltage_v - vdc) <= CV_TOLERANCE * vdc
                    and s.t_monotonic > self._t_programmed)

        self._t_programmed = self.bench.clock()
        if not self._run(settled, SUPPLY_TIMEOUT_S, "supply settling"):
            s = self._supply
            got = f"{s.voltage_v:.2f} V, {Status(s.status)!r}" if s else "no reading"
            raise Trip("supply", f"did not reach CV at {vdc:g} V within "
                                 f"{SUPPLY_TIMEOUT_S:g} s (last: {got})")
        self.wait(settle_s)

    def wait(self, seconds: float) -> None:
        """Keep the loop running (force control as it is) for ``seconds`` (the plan
        range wait_s: a wait that never ends is refused, not run)."""
        seconds = check_range("wait_s", seconds)
        if seconds > 0:
            self._run(lambda: False, seconds, "a wait")

    def stroke(self, direction: str, nz: float, *, timeout_s: float = 40.0,
               limits=(), case: str = "") -> StrokeResult:
        """One extension ("extend") or retraction ("retract") under ``Nz * F_1g``."""
        if direction not in ("extend", "retract"):
            raise ValueError(f"direction must be 'extend' or 'retract', not {direction!r}")
        check_range("nz", nz)  # the plan file's ranges hold for scripts too
        check_range("stroke_timeout_s", timeout_s)
        acu = self.bench.acu
        self._case, self._stroke = case, direction
        for lim in limits:
            if lim.measurement in TIMING and lim.applies_to(direction):
                self.timing_limits[(lim.measurement, lim.low, lim.high)] = replace(
                    lim, direction=None)
        st = self.loop.stats
        loop0 = (st.slots, st.missed_deadlines, st.overruns)  # the stroke's timing window
        vdc = self._supply.voltage_v if self._supply else float("nan")
        self.log.event(self.t, 2, f"{case or 'stroke'}: {direction} at Nz {nz:g}")
        # 1. arm: bypass closed, demand ramped in with the EMA braked.
        self._phase("setup", nz, vdc)
        self.nz = nz
        self.loaded = True
        self.load_scale = 0.0
        self.bench.load.set_bypass(False)
        t_arm = self.t
        self._run_ramp(lambda: min(1.0, (self.t - t_arm) / ARM_S), ARM_S, "arming")
        # 2. move.
        self._trace = StrokeTrace()
        x0 = acu.feedback().position_m
        end_mode = AcuMode.DOWN if direction == "extend" else AcuMode.UP
        acu.command(AcuCmd.MOVE_DOWN if direction == "extend" else AcuCmd.MOVE_UP)
        t_cmd = self.t
        self._moving = True
        self._phase("moving", nz, vdc)
        # UP / DOWN in the 1 ms ACU_MOTION frame is "end of stroke, brake on" (the 100 ms
        # status frame would quantise the stroke time to 0.1 s).
        done = self._run(lambda: self.fb.acu_mode == end_mode, timeout_s,
                         f"the {direction}")
        t_end = self.t if done else None
        self._moving = False
        if not done:
            acu.stop()
            self.log.event(self.t, 4, f"{case}: {direction} did not reach the end of "
                                      f"stroke within {timeout_s:g} s; EMA stopped")
        self.wait(END_SETTLE_S)
        x1 = acu.feedback().position_m
        # 3. judge.
        m = stroke_measurements(self._trace, t_cmd=t_cmd, t_end=t_end, x0=x0, x1=x1,
                                dt=self.dt)
        slots, missed = st.slots - loop0[0], st.missed_deadlines - loop0[1]
        m["loop_missed_pct"] = 100.0 * missed / slots if slots else 0.0
        m["loop_overruns"] = float(st.overruns - loop0[2])
        self._trace = None
        res = StrokeResult(case, direction, nz, vdc, m, list(judge_all(limits, m)))
        self.results.append(res)
        self._phase("judged", nz, vdc)
        self.log.write("/verdict", self.t, {
            "t_s": self.t, "case": case, "stroke": direction, "passed": res.passed,
            "measurements": {j.name: j.as_dict() for j in res.judgements},
            "values": {k: (v if math.isfinite(v) else None) for k, v in m.items()}})
        self.log.event(self.t, 2 if res.passed else 3,
                       f"{case}: {direction} {res.verdict}"
                       + "".join(f"; {j.name} {j.value:.4g} {j.unit} outside limits"
                                 for j in res.judgements if not j.passed))
        # 4. unload.
        t_un = self.t
        self._run_ramp(lambda: max(0.0, 1.0 - (self.t - t_un) / UNLOAD_S), UNLOAD_S,
                       "unloading")
        self.loaded = False
        self.bench.load.set_bypass(True)
        self._phase("unloaded", nz, vdc)
        self._case = self._stroke = ""
        return res

    def _run_ramp(self, scale: Callable[[], float], seconds: float, what: str) -> None:
        def until() -> bool:
            self.load_scale = scale()
            return False
        self._run(until, seconds, what)

    def check(self, name: str, value: float, low: float | None = None,
              high: float | None = None, unit: str = ""):
        """A script's own measurement with its limits, judged and logged like a stroke's."""
        j = Limit(name, low, high).judge(value)
        if unit and not j.unit:
            j = replace(j, unit=unit)
        ok = j.passed
        self.checks.append(j)
        self.log.write("/verdict", self.t, {"t_s": self.t, "case": self._case or "script",
                                            "stroke": "check", "passed": ok,
                                            "measurements": {name: j.as_dict()}})
        self.log.event(self.t, 2 if ok else 3, f"check {name} = {value:.4g} {unit}: "
                                               f"{'PASS' if ok else 'FAIL'}")
        return j

    def judge_timing(self) -> list:
        """The timing limits the plan declared on its strokes, judged over the whole run
        so far (supply settling and unloading included); each is logged on /verdict as a
        check of the case ``run``."""
        st = self.loop.stats
        lat = st.lateness_us
        values = {"loop_missed_pct": st.missed_pct, "loop_overruns": float(st.overruns),
                  "loop_lateness_p99_us": float(np.percentile(lat, 99)) if lat else 0.0}
        out = []
        for lim in self.timing_limits.values():
            j = lim.judge(values[lim.measurement])
            out.append(j)
            self.log.write("/verdict", self.t, {"t_s": self.t, "case": "run",
                                                "stroke": "check", "passed": j.passed,
                                                "measurements": {j.name: j.as_dict()}})
            self.log.event(self.t, 2 if j.passed else 3, f"whole run: {j.text}")
        return out

    def readings(self) -> dict[str, float]:
        """The latest ACU, load and supply readings (for a script's own logic)."""
        fb = self.bench.acu.feedback()
        ls = self.bench.load.read()
        s = self._supply
        return {"t_s": self.t, "position_mm": fb.position_m * 1e3, "speed_rpm": fb.speed_rpm,
                "phase_current_arms": fb.phase_current_arms, "force_n": ls.force_n,
                "supply_v": s.voltage_v if s else float("nan"),
                "supply_a": s.current_a if s else float("nan")}

    def safe(self) -> list[str]:
        """The safe-state sequence now (:mod:`hil.bench.safe_state`): unload, stop the
        EMA, supply output off (each tried even if one fails), then record until the
        bench is quiet. Returns what failed."""
        self.safe_state.begin("safe() called by the plan")
        self.safe_state.settle()
        return list(self.safe_state.failures)

    def _log_program(self, vset: float, iset: float, on: bool) -> None:
        """The supply's program as it changes: with the valve commands in /load/force and
        the ACU requests in /case, the inputs a simulated run can be re-run from."""
        msg = {"t_s": self.t, "output": on}
        if on:
            msg.update(vset_v=vset, iset_a=iset)
        self.log.write("/supply/program", self.t, msg)


def run_plan(session: BenchSession, plan) -> None:
    """A TOML plan as bench API calls: per case, supply then its strokes."""
    for case in plan.cases:
        try:
            amb = AMBIENT_C if case.ambient_c is None else case.ambient_c
            if amb != (AMBIENT_C if session.ambient_c is None else session.ambient_c):
                session.ambient(amb)
            session.supply(case.vdc, case.current_limit_a, settle_s=plan.settle_s)
            for st in case.strokes:
                session.stroke(st.direction, case.nz, timeout_s=st.timeout_s,
                               limits=st.limits, case=case.name)
        except Trip as trip:
            if trip.action != "stop_case":
                raise
            # The bench is safe and recorded quiet (BenchSession._run); the case fails.
            session.log.event(session.t, 4, f"{case.name}: case stopped by {trip}; the plan "
                                            "goes on with its next case")
            session.stopped_cases.append((case.name, str(trip)))
            session._moving = False
            session._trace = None
            session._case = session._stroke = ""

