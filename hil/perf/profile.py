"""Where a simulated bench tick's time goes (``hil bench world --profile``).

A six-case-shaped run (:func:`hil.perf.scenario.shaped_run`) is run twice: once as it is,
for the true cost per tick, and once with a timer around each part of the tick, for the
split. Each timer records *exclusive* time (its own, minus the timed parts it called), so
the rows add up to the profiled tick: the plant kernel, the simulated peers, the CAN
transport, the DBC codecs, the drivers, the supply's VISA round trips, the force loop, the
interlocks, the run log's JSON and MCAP, and the rest of the loop and session. The timers
themselves cost ~0.2-0.5 us per call on a quiet machine; the difference between the
profiled and the plain run is printed, so nobody mistakes it for bench work.

The timers are put on the classes (their methods replaced for the duration of the run,
then restored), not on the objects, because the world's tick hooks hold bound methods
taken when the peers were created.
"""

from __future__ import annotations

import contextlib
import importlib
import time
from collections import defaultdict
from collections.abc import Callable, Iterator

from rich.console import Console
from rich.table import Table

from hil.perf.scenario import shaped_run, sim_config, sim_session

# (module, owner name or "" for a module-level function, attribute, section label).
# Owners that a given run never uses simply record nothing.
SECTIONS: tuple[tuple[str, str, str, str], ...] = (
    ("sim_targets.ema.simulate", "Plant", "advance", "plant kernel (numba)"),
    ("sim_targets.ema.simulate", "Plant", "advance_last", "plant kernel (numba)"),
    ("sim_targets.world", "SimWorld", "tick", "world tick (hooks, record row)"),
    ("sim_targets.acu_peer", "SimAcu", "service", "ACU peer (sim target)"),
    ("sim_targets.load_io_peer", "SimLoadIo", "service", "I/O module peer (sim target)"),
    ("sim_targets.supply.hp6032a", "Hp6032aModel", "service", "supply model, per tick"),
    ("drivers.hp6032a", "SupplyMonitor", "sample_now", "supply monitor (VISA queries)"),
    ("can.bus", "BusABC", "recv", "CAN transport"),
    ("can.interfaces.virtual", "VirtualBus", "send", "CAN transport"),
    ("sim_targets.can_lockstep", "LockstepBus", "send", "CAN transport"),
    ("sim_targets.can_lockstep", "LockstepBus", "recv", "CAN transport"),
    ("cantools.database.can.message", "Message", "encode", "DBC encode/decode"),
    ("cantools.database.can.message", "Message", "decode", "DBC encode/decode"),
    ("drivers.can_codec", "FrameCodec", "encode", "DBC encode/decode"),
    ("drivers.can_codec", "FrameCodec", "decode", "DBC encode/decode"),
    ("drivers.can_codec", "FrameCodec", "encode_saturated", "DBC encode/decode"),
    ("drivers.acu", "AcuDriver", "service", "ACU driver"),
    ("drivers.acu", "AcuDriver", "feedback", "ACU driver"),
    ("drivers.load_servo", "LoadServoIO", "poll", "load-servo I/O driver"),
    ("drivers.load_servo", "LoadServoIO", "read", "load-servo I/O driver"),
    ("drivers.load_servo", "LoadServoIO", "send", "load-servo I/O driver"),
    ("hil.bench.force_control", "ForceController", "update", "force control"),
    ("hil.bench.force_control", "ForceDemand", "__call__", "force control"),
    ("hil.bench.interlocks", "InterlockSet", "check", "interlocks"),
    ("hil.logs.writer", "", "encode_message", "run log: JSON"),
    ("hil.logs.writer", "RunLog", "write", "run log: MCAP records, chunks, zstd"),
    ("mcap.writer", "Writer", "add_message", "run log: MCAP records, chunks, zstd"),
    ("hil.logs.writer", "_ChunkWriter", "add_message", "run log: MCAP records, chunks, zstd"),
    ("mcap.writer", "Writer", "flush", "run log: MCAP records, chunks, zstd"),
)
REST = "loop, session, the rest"


class SectionTimer:
    """Exclusive wall time [ns] and calls per section label."""

    def __init__(self, clock: Callable[[], int] = time.perf_counter_ns):
        self.clock = clock
        self.ns: dict[str, int] = defaultdict(int)
        self.calls: dict[str, int] = defaultdict(int)
        self.stack: list[int] = []  # time of the timed callees of each open section

    def reset(self) -> None:
        self.ns.clear()
        self.calls.clear()

    def timed(self, fn: Callable, label: str) -> Callable:
        clock, stack, ns, calls = self.clock, self.stack, self.ns, self.calls

        def timed_call(*args, **kwargs):
            stack.append(0)
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = clock() - t0
                inner = stack.pop()
                ns[label] += dt - inner
                calls[label] += 1
                if stack:
                    stack[-1] += dt

        timed_call.__wrapped__ = fn
        return timed_call

    @contextlib.contextmanager
    def installed(self, sections=SECTIONS) -> Iterator[None]:
        """Replace each section's function by its timed version; restore on exit."""
        saved = []
        try:
            for module, owner_name, attr, label in sections:
                try:
                    mod = importlib.import_module(module)
                except ImportError:
                    continue
                owner = getattr(mod, owner_name, None) if owner_name else mod
                if owner is None:
                    continue
                original = vars(owner).get(attr)
                if original is None:
                    continue  # inherited here: timed where it is defined
                setattr(owner, attr, self.timed(original, label))
                saved.append((owner, attr, original))
            yield
        finally:
            for owner, attr, original in reversed(saved):
                setattr(owner, attr, original)


def _run(seconds: float, fidelity: str, interface: str | None, params: str,
         timer: SectionTimer | None) -> tuple[float, int]:
    """One shaped run; returns (wall seconds of the loop's ticks, ticks)."""
    # Timers go in before the bench opens: the world's hooks bind the peers' methods then.
    with (timer.installed() if timer is not None else contextlib.nullcontext(),
          sim_session(sim_config(fidelity, interface, params)) as session):
        if timer is not None:
            timer.reset()  # opening the bench is not a tick
        t0 = time.perf_counter()
        shaped_run(session, seconds)
        wall = time.perf_counter() - t0
        return wall, session.timing.summary()["ticks"]


def profile_bench(seconds: float = 2.0, fidelity: str = "switching",
                  interface: str | None = None, params: str = "") -> dict:
    """The split of a shaped run's tick (see the module docstring). Returns
    ``{"sections": {label: {"us_per_tick", "pct", "calls_per_tick"}}, "tick_us",
    "profiled_tick_us", "ticks", ...}``; ``interface`` overrides the simulated CAN
    transport (``"virtual"``: python-can's own virtual bus)."""
    _run(0.05, fidelity, interface, params, None)  # warm: kernel from the cache, imports
    wall, ticks = _run(seconds, fidelity, interface, params, None)
    timer = SectionTimer()
    pwall, pticks = _run(seconds, fidelity, interface, params, timer)
    total_ns = pwall * 1e9
    ns = dict(timer.ns)
    ns[REST] = total_ns - sum(ns.values())
    sections = {label: {"us_per_tick": v / pticks / 1e3, "pct": 100.0 * v / total_ns,
                        "calls_per_tick": timer.calls.get(label, 0) / pticks}
                for label, v in sorted(ns.items(), key=lambda kv: -kv[1])}
    cfg = sim_config(fidelity, interface)
    return {"simulated_s": seconds, "fidelity": fidelity, "interface": cfg.acu.interface,
            "ticks": ticks, "tick_us": wall / ticks * 1e6,
            "profiled_tick_us": pwall / pticks * 1e6, "rt_factor": seconds / wall,
            "sections": sections}


def print_profile(res: dict, con: Console | None = None) -> None:
    con = con or Console()
    t = Table(title=f"where a simulated bench tick goes: six-case-shaped run, "
                    f"{res['simulated_s']:g} s at {res['fidelity']} fidelity, CAN "
                    f"'{res['interface']}', run log on")
    for col, justify in (("section", "left"), ("us per tick", "right"),
                         ("% of tick", "right"), ("calls per tick", "right")):
        t.add_column(col, justify=justify)
    for label, s in res["sections"].items():
        t.add_row(label, f"{s['us_per_tick']:.1f}", f"{s['pct']:.1f}",
                  f"{s['calls_per_tick']:.2f}" if label != REST else "")
    t.add_row("[bold]profiled tick[/]", f"[bold]{res['profiled_tick_us']:.1f}[/]", "100.0", "")
    con.print(t)
    con.print(f"unprofiled: {res['tick_us']:.1f} us per tick ({res['rt_factor']:.2f}x real "
              f"time); the timers added {res['profiled_tick_us'] - res['tick_us']:.1f} us "
              "per tick, spread over the rows")
