"""The bench loop's pacing: fixed-rate ticks in real time or in virtual time.

* **real time**: tick ``k`` is due at ``t0 + k * period`` on the monotonic clock (absolute
  deadlines, so lateness never accumulates); the wait sleeps until ``spin`` before the
  deadline and spins the rest (``time.sleep`` alone overshoots by ~50-100 us on Linux).
  Garbage collection is done before the run and disabled during it, so a collection
  never lands inside a tick.
* **virtual time**: ticks run back to back, as fast as the CPU allows. In simulation the
  world advances one tick per tick, so both pacings produce the same samples.

Per tick the loop measures the compute time (the tick function's duration) and the
lateness (start minus deadline). A tick that is still running when the next one is due
is an overrun; the loop then skips the deadlines it missed (it does not run the missed
ticks back to back, which would only pile up more overruns) and counts them.
``overrun_limit`` consecutive overruns abort the run, as Simulink Real-Time's overload
limit does, so that the caller can make the bench safe.
"""

from __future__ import annotations

import gc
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

    index: int = 0
    compute_us: float = 0.0  # of the previous tick
    lateness_us: float = 0.0  # of this tick
    overruns: int = 0  # so far in this run


@dataclass
class TimingStats:
    pacing: str
    period_s: float
    compute_us: list[float] = field(default_factory=list)
    lateness_us: list[float] = field(default_factory=list)
    overruns: int = 0
    missed_deadlines: int = 0  # deadlines skipped after overruns
    max_consecutive_overruns: int = 0

    def summary(self) -> dict[str, float]:
        """p50 / p99 / max of lateness and compute time [us], overrun count."""
        out: dict[str, float] = {"ticks": len(self.compute_us), "overruns": self.overruns,
                                 "missed_deadlines": self.missed_deadlines,
                                 "max_consecutive_overruns": self.max_consecutive_overruns}
        for name in ("lateness_us", "compute_us"):
            a = np.asarray(getattr(self, name)) if getattr(self, name) else np.zeros(1)
            out[f"{name[:-3]}_p50_us"] = float(np.percentile(a, 50))
            out[f"{name[:-3]}_p99_us"] = float(np.percentile(a, 99))
            out[f"{name[:-3]}_max_us"] = float(a.max())
        return out


class Loop:
    """Run ``tick(timing) -> bool`` at ``rate_hz`` until it returns False."""

    def __init__(self, rate_hz: float = 1000.0, pacing: str = "virtual",
                 overrun_limit: int = 10, spin_s: float = 200e-6,
                 clock: Callable[[], float] = time.perf_counter):
        if pacing not in PACINGS:
            raise ValueError(f"pacing {pacing!r} unknown; choose one of {PACINGS}")
        if not rate_hz > 0.0:
            raise ValueError(f"loop rate must be > 0 Hz, got {rate_hz!r}")
        self.period = 1.0 / rate_hz
        self.pacing = pacing
        self.overrun_limit = overrun_limit
        self.spin_s = spin_s
        self.clock = clock  # perf_counter: monotonic, and the finest clock there is

    def _wait_until(self, deadline: float) -> None:
        remaining = deadline - self.clock()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while self.clock() < deadline:
            pass

    def run(self, tick: Callable[[TickTiming], bool]) -> TimingStats:
        stats = TimingStats(self.pacing, self.period)
        timing = TickTiming()
        realtime = self.pacing == "realtime"
        consecutive = 0
        gc_was_enabled = gc.isenabled()
        if realtime:
            gc.collect()
            gc.disable()
        try:
            t0 = self.clock()
            k = 0
            while True:
                deadline = t0 + k * self.period
                if realtime:
                    self._wait_until(deadline)
                start = self.clock()
                timing.index = k
                timing.lateness_us = (start - deadline) * 1e6 if realtime else 0.0
                go_on = tick(timing)
                end = self.clock()
                compute = (end - start) * 1e6
                timing.compute_us = compute
                stats.compute_us.append(compute)
                stats.lateness_us.append(timing.lateness_us)
                if realtime and end > deadline + self.period:
                    stats.overruns += 1
                    timing.overruns = stats.overruns
                    consecutive += 1
                    stats.max_consecutive_overruns = max(stats.max_consecutive_overruns,
                                                         consecutive)
                    if consecutive >= self.overrun_limit:
                        raise OverrunAbort(
                            f"{consecutive} consecutive overruns at {1 / self.period:g} Hz "
                            f"(last tick took {compute:.0f} us of a "
                            f"{self.period * 1e6:.0f} us period)")
                    # Skip the deadlines already passed: resume on the next grid slot.
                    k_next = int((end - t0) / self.period) + 1
                    stats.missed_deadlines += k_next - (k + 1)
                    k = k_next - 1
                else:
                    consecutive = 0
                if not go_on:
                    return stats
                k += 1
        finally:
            if realtime and gc_was_enabled:
                gc.enable()
