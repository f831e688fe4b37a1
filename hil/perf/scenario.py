"""The work a benchmark times: a six-case-shaped run on the simulated bench.

A six-case run is, tick for tick, the bench loop tracking the load while the EMA strokes:
of its 123.6 s of run, ~90 % is strokes under load, the rest supply settling, arming and
unloading, all with the run log written. :func:`shaped_run` does the same on a shorter
clock (supply, then extensions and retractions under ``Nz`` until ``seconds`` of run),
through :class:`~hil.bench.session.BenchSession` and a real :class:`~hil.logs.writer.RunLog`,
so its cost per tick is a six-case run's.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

from hil.bench.config import BenchConfig, SimulationConfig
from hil.bench.devices import open_bench
from hil.bench.execute import rod_travel_per_rad
from hil.bench.force_control import ForceDemand
from hil.bench.session import BenchSession
from hil.logs.writer import RunLog

SHAPED_NZ = 1.5  # the normal cases' load factor
SHAPED_VDC = 28.0  # [V]


def sim_config(fidelity: str = "switching", interface: str | None = None,
               params: str = "") -> BenchConfig:
    """The all-simulation bench at ``fidelity`` with the plant parameter file ``params``
    ("" = the shipped one); ``interface`` overrides the simulated CAN transport of both
    CAN devices (e.g. python-can's ``virtual`` for a comparison)."""
    cfg = BenchConfig(simulation=SimulationConfig(fidelity=fidelity, params=params))
    if interface is not None:
        cfg = replace(cfg, acu=replace(cfg.acu, interface=interface),
                      load_servo=replace(cfg.load_servo, interface=interface))
    return cfg


@contextlib.contextmanager
def sim_session(cfg: BenchConfig, *, pacing: str = "virtual", log_dir: Path | None = None,
                overrun_limit: int = 10, rt_priority: int = 0,
                tee=None) -> Iterator[BenchSession]:
    """A BenchSession on the simulated bench ``cfg`` with its run log in ``log_dir`` (a
    temporary folder, removed afterwards, when None), teed to ``tee`` (``RunLog(tee=)``).
    Closes everything on exit."""
    from sim_targets.ema import load

    prm = load(cfg.simulation.params or None)
    with contextlib.ExitStack() as stack:
        if log_dir is None:
            log_dir = Path(stack.enter_context(tempfile.TemporaryDirectory()))
        bench = stack.enter_context(open_bench(cfg))
        log = stack.enter_context(RunLog(log_dir / "bench.mcap", start_epoch_ns=time.time_ns(),
                                         metadata={"plan": {"name": "benchmark"}},
                                         tee=tee))
        session = BenchSession(bench, log, demand=ForceDemand.from_params(prm),
                               kx=rod_travel_per_rad(prm), pacing=pacing,
                               rate_hz=cfg.loop.rate_hz, overrun_limit=overrun_limit,
                               rt_priority=rt_priority, spin_s=cfg.loop.spin_us * 1e-6,
                               force_cfg=cfg.force_control)
        stack.callback(session.loop.close)
        yield session


def shaped_run(session: BenchSession, seconds: float, *, settle_s: float = 0.2) -> None:
    """Supply at 28 V, then strokes under Nz 1.5, extension and retraction in turn, until
    ``seconds`` of run time [s]; a stroke that the clock cuts short is stopped."""
    session.supply(SHAPED_VDC, 30.0, settle_s=settle_s)
    direction = "extend"
    while True:
        # Arming, the end settle and unloading take 0.7 s around the move itself.
        left = seconds - session.t - 0.7
        if left <= 0.0:
            break
        session.stroke(direction, SHAPED_NZ, timeout_s=left, case="benchmark")
        direction = "retract" if direction == "extend" else "extend"
    if session.t < seconds:
        session.wait(seconds - session.t)
