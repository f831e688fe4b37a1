"""A host clock the test moves, for real-time pacing that does not depend on the machine's
speed: a loaded CI machine stalls a real-clock run at random, the simulated world then
advances several ticks at once, and the run ends by whatever interlock that trips."""

from __future__ import annotations

import time

from hil.bench.execute import HostClock


class FakeTime:
    """A wall clock the test moves: every reading costs 1 us (so that a spin on it ends),
    a sleep passes exactly, and work costs what :meth:`spend` says."""

    def __init__(self) -> None:
        self.now = 1000.0

    def clock(self) -> float:
        self.now += 1e-6
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(0.0, seconds)

    def spend(self, seconds: float) -> None:
        self.now += seconds

    def host(self) -> HostClock:
        """The run's host clocks on this time (the log's start stamp stays the real one)."""
        return HostClock(wall_ns=time.time_ns, perf=self.clock, sleep=self.sleep)


def pace_runs_on_fake_time(monkeypatch) -> FakeTime:
    """Every run that ``execute`` starts without host clocks of its own (the CLI's) paces
    on one FakeTime; returned for the test to read."""
    import hil.bench.execute

    ft = FakeTime()
    monkeypatch.setattr(hil.bench.execute, "HostClock", lambda: ft.host())
    return ft
