"""The bench loop's pacing: fixed-rate ticks in real time or in virtual time.

* **real time**: tick ``k`` is due at ``t0 + k * period`` on the monotonic clock (absolute
  deadlines, so lateness never accumulates); the wait sleeps until ``spin`` before the
  deadline and spins the rest (``time.sleep`` alone overshoots by ~50-100 us on Linux).
  A bench spins the whole wait by default (``[loop] spin_us``): a core that sleeps
  between ticks wakes with cold caches, and its ticks compute longer.
  Garbage collection is done before the run and disabled during it, so a collection
  never lands inside a tick. With ``rt_priority`` > 0 the loop's thread runs on
  SCHED_FIFO (as a bench PC runs its loop), so that its wake-up preempts any normally
  scheduled process at once; :meth:`Loop.close` restores the thread's old policy. The
  policy is the calling thread's (Linux schedules threads): threads started before the
  first real-time run (the supply monitor) keep theirs. Without the right to it (root or
  CAP_SYS_NICE) the request is refused, the run goes on normally scheduled, and
  :attr:`Loop.scheduling` says so.
* **virtual time**: ticks run back to back, as fast as the CPU allows. In simulation the
  world advances one tick per tick, so both pacings produce the same samples.

Per tick the loop measures the compute time (the tick function's duration) and the
lateness (start minus deadline). A tick that is still running when the next one is due
is an overrun; the loop then skips the deadlines it missed (it does not run the missed
ticks back to back, which would only pile up more overruns) and counts them. So does a
tick that starts a whole period late (the process was not scheduled in time), and the
slots that pass between two :meth:`Loop.run` calls.

The time a tick stands for is what really passed: :attr:`TickTiming.slots` is the number
of grid periods since the previous tick (1 on time; 1 + the missed ones after a miss),
and a simulated bench advances its world by that many ticks, so the simulated time
follows the wall clock and never falls behind it. A real-time run that meets every
deadline therefore gives exactly the samples of a virtual-time run; one that misses
some differs from the first miss on, and says so (``missed_deadlines``). A world that
computes slower than real time cannot follow the clock at all: each catch-up then costs
more than the time it covers, the ticks grow, and the overrun limit ends the run.

``overrun_limit`` consecutive overruns abort the run, as Simulink Real-Time's overload
limit does, so that the caller can make the bench safe; the message gives the lateness
that tripped it.

``idle`` (real time only): housekeeping that may run between ticks instead of inside
one (the run log's chunk compression, :meth:`hil.logs.writer.RunLog.idle`). It is called
after a tick when at least ``idle_min_s`` remain before the next deadline, before the
wait; what it takes comes out of the wait, and if it ever ran past the deadline, the
next tick's lateness shows it.
"""

from __future__ import annotations

import gc
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

PACINGS = ("virtual", "realtime")


class OverrunAbort(RuntimeError):
    """Too many consecutive overruns: the loop cannot keep its rate."""


@dataclass
class TickTiming:
    """Timing of the tick in progress (read by the tick function for its log)."""

    index: int = 0  # this tick's slot on the deadline grid (0-based)
    compute_us: float = 0.0  # of the previous tick
    lateness_us: float = 0.0  # of this tick
    overruns: int = 0  # so far in this session
    missed: int = 0  # deadlines missed so far in this session
    slots: int = 1  # grid periods since the previous tick: the time this tick stands for


@dataclass
class TimingStats:
    pacing: str
    period_s: float
    compute_us: list[float] = field(default_factory=list)
    lateness_us: list[float] = field(default_factory=list)
    overruns: int = 0
    missed_deadlines: int = 0  # grid slots whose tick never ran (skipped)
    max_consecutive_overruns: int = 0
    slots: int = 0  # grid periods passed so far: ticks run + deadlines missed
    wall_s: float = 0.0  # first tick's deadline to the last tick's end [s] (real time)

    @property
    def missed_pct(self) -> float:
        """Missed deadlines in % of the grid slots (0 in virtual time, by definition)."""
        return 100.0 * self.missed_deadlines / self.slots if self.slots else 0.0

    def summary(self) -> dict[str, float]:
        """Counts (ticks, slots, overruns, missed deadlines and their %), p50 / p99 /
        p99.9 / max of lateness and compute time [us], the wall time the ticks spanned
        [s] and the time they stood for (``run_s``, slots x period) [s]."""
        out: dict[str, float] = {"ticks": len(self.compute_us), "slots": self.slots,
                                 "overruns": self.overruns,
                                 "missed_deadlines": self.missed_deadlines,
                                 "missed_pct": self.missed_pct,
                                 "max_consecutive_overruns": self.max_consecutive_overruns,
                                 "run_s": self.slots * self.period_s, "wall_s": self.wall_s}
        for name in ("lateness_us", "compute_us"):
            a = np.asarray(getattr(self, name)) if getattr(self, name) else np.zeros(1)
            p50, p99, p999 = np.percentile(a, (50, 99, 99.9))
            out[f"{name[:-3]}_p50_us"] = float(p50)
            out[f"{name[:-3]}_p99_us"] = float(p99)
            out[f"{name[:-3]}_p999_us"] = float(p999)
            out[f"{name[:-3]}_max_us"] = float(a.max())
        return out


class Loop:
    """Run ``tick(timing) -> bool`` at ``rate_hz`` until it returns False.

    One Loop serves a whole session: each :meth:`run` (a phase of the plan) continues
    the same deadline grid and the same statistics, so the time spent between two runs
    shows up as lateness or missed deadlines instead of vanishing. In real time the
    garbage collector is collected and frozen once, at the first run, and kept off
    until :meth:`close`.
    """

    def __init__(self, rate_hz: float = 1000.0, pacing: str = "virtual",
                 overrun_limit: int = 10, spin_s: float = 200e-6,
                 clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep, rt_priority: int = 0,
                 idle: Callable[[], None] | None = None, idle_min_s: float | None = None):
        if pacing not in PACINGS:
            raise ValueError(f"pacing {pacing!r} unknown; choose one of {PACINGS}")
        if not rate_hz > 0.0:
            raise ValueError(f"loop rate must be > 0 Hz, got {rate_hz!r}")
        self.period = 1.0 / rate_hz
        self.pacing = pacing
        self.overrun_limit = overrun_limit
        self.spin_s = spin_s
        self.clock = clock  # perf_counter: monotonic, and the finest clock there is
        self.sleep = sleep  # tests give a clock and a sleep of their own
        self.idle = idle
        # Half a period by default: a chunk close costs ~0.1-0.7 ms on a 2-core VM.
        self.idle_min_s = 0.5 * self.period if idle_min_s is None else idle_min_s
        self.stats = TimingStats(pacing, self.period)
        self.timing = TickTiming()
        self._t0: float | None = None  # deadline grid origin
        self._k = 0  # next tick's slot on the grid
        self._told = 0  # grid slots the ticks so far have stood for
        self._consecutive = 0
        self._gc_held = False
        self.rt_priority = rt_priority
        self.scheduling = "normal"  # what the real-time loop got: see _hold_cpu
        self._cpu_asked = False
        self._old_policy: tuple[int, os.sched_param] | None = None  # to restore at close

    def _hold_cpu(self) -> None:
        """Real time with ``rt_priority`` > 0: the calling thread on SCHED_FIFO at that
        priority until :meth:`close`, so that a wake-up preempts any normal process (a
        CPU hog included) at once. Refused (no right to it, or no such scheduler on this
        system): the run goes on, normally scheduled, and ``scheduling`` says why. Asked
        once per session: a refusal is not retried at every phase."""
        if self.rt_priority <= 0 or self._cpu_asked:
            return
        self._cpu_asked = True
        try:
            old = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
        except (OSError, AttributeError) as exc:  # EPERM without CAP_SYS_NICE; not Linux
            self.scheduling = f"normal (SCHED_FIFO {self.rt_priority} refused: {exc})"
            return
        self._old_policy = old
        self.scheduling = f"SCHED_FIFO {self.rt_priority}"

    @property
    def scheduling_refused(self) -> bool:
        """True when ``rt_priority`` asked for SCHED_FIFO and the system said no."""
        return "refused" in self.scheduling

    def _wait_until(self, deadline: float) -> None:
        remaining = deadline - self.clock()
        if remaining > self.spin_s:
            self.sleep(remaining - self.spin_s)
        while self.clock() < deadline:
            pass

    def _hold_gc(self) -> None:
        if not self._gc_held and gc.isenabled():
            gc.collect()
            gc.freeze()  # what exists now is never scanned again
            gc.disable()
            self._gc_held = True

    def close(self) -> None:
        """End of the session: give the garbage collector and the scheduler back."""
        if self._gc_held:
            gc.unfreeze()
            gc.enable()
            self._gc_held = False
        if self._old_policy is not None:
            policy, param = self._old_policy
            self._old_policy = None
            try:  # lowering one's own priority is always allowed; keep close() safe anyway
                os.sched_setscheduler(0, policy, param)
            except OSError as exc:
                self.scheduling += f" (not restored at close: {exc})"

    def run(self, tick: Callable[[TickTiming], bool], *,
            abort_on_overrun: bool = True) -> TimingStats:
        """Tick until ``tick`` returns False. ``abort_on_overrun`` False (the safe state's
        recording): overruns are counted and skipped, but never abort."""
        stats, timing = self.stats, self.timing
        realtime = self.pacing == "realtime"
        if realtime:
            self._hold_gc()
            self._hold_cpu()
        if self._t0 is None:
            self._t0 = self.clock()
        t0, period, clock = self._t0, self.period, self.clock
        if realtime:
            # Resume on the grid: a slot already passed between two runs is missed.
            due = int((clock() - t0) / period)
            if due > self._k:
                self._miss(due - self._k)
        while True:
            k = self._k
            deadline = t0 + k * period
            if realtime:
                if self.idle is not None and deadline - clock() >= self.idle_min_s:
                    self.idle()
                self._wait_until(deadline)
                start = clock()
                late_slots = int((start - deadline) / period)
                if late_slots > 0:  # not scheduled for a whole period or more
                    self._miss(late_slots)
                    k = self._k
                    deadline = t0 + k * period
                timing.lateness_us = (start - deadline) * 1e6
            else:
                start = clock()
                timing.lateness_us = 0.0
            timing.index = k
            timing.slots = k + 1 - self._told  # grid periods since the previous tick
            self._told = k + 1
            try:
                go_on = tick(timing)
            except BaseException:  # a trip, an abort: the tick still took its wall time
                if realtime:
                    stats.wall_s = clock() - t0
                raise
            end = clock()
            compute = (end - start) * 1e6
            timing.compute_us = compute
            stats.compute_us.append(compute)
            stats.lateness_us.append(timing.lateness_us)
            self._k = stats.slots = k + 1
            if realtime:
                stats.wall_s = end - t0
            if realtime and end > deadline + period:
                stats.overruns += 1
                timing.overruns = stats.overruns
                self._consecutive += 1
                stats.max_consecutive_overruns = max(stats.max_consecutive_overruns,
                                                     self._consecutive)
                if abort_on_overrun and self._consecutive >= self.overrun_limit:
                    n, self._consecutive = self._consecutive, 0  # a run-on starts afresh
                    raise OverrunAbort(
                        f"{n} consecutive overruns at {1 / period:g} Hz: the last tick "
                        f"ended {(end - deadline - period) * 1e6:.0f} us after the next "
                        f"one was due (it started {timing.lateness_us:.0f} us late and "
                        f"computed for {compute:.0f} us of the {period * 1e6:.0f} us "
                        "period)")
                # Skip the deadlines already passed: resume on the next grid slot.
                self._miss(int((end - t0) / period) + 1 - self._k)
            else:
                self._consecutive = 0
            if not go_on:
                return stats

    def _miss(self, slots: int) -> None:
        """``slots`` grid slots passed without their tick: skip them, count them."""
        self._k += slots
        self.stats.slots = self._k
        self.stats.missed_deadlines += slots
        self.timing.missed = self.stats.missed_deadlines
