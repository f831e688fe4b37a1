"""Real-time benchmark (``hil bench realtime``): N seconds of 1 kHz real-time pacing on the
simulated bench, with or without CPU hogs beside it.

The run is the six-case-shaped one (:func:`hil.perf.scenario.shaped_run`: supply, strokes
under Nz 1.5, force loop, interlocks, run log), paced on the wall clock. Reported: tick
lateness p50 / p99 / p99.9 / max, compute time, overruns, missed deadlines (count and %),
the simulated run time against the wall time it took (they must agree within one tick:
the world follows the clock), and a timing verdict against the declared bounds.

A run whose missed deadlines let the load run away trips an interlock (the servo holds
its last valve command over a missed tick, as a real one would): the benchmark then
reports the figures up to the trip, the trip itself, and ``FAIL (timing)``.

``rt_priority`` > 0 puts the loop's thread on SCHED_FIFO (as a bench PC would run it;
it needs the right to, e.g. root): a wake-up then preempts the hogs at once.

A hog is a separate process spinning ``while True: pass`` at normal priority for the
whole run: one hog on a 2-core machine takes one core, the bench competes for the other
with everything else. Figures depend on the machine and its load; the command prints the
load average it started under, so a figure is never quoted without it.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
from rich.console import Console
from rich.table import Table

from hil.logs.live import LiveView
from hil.perf.scenario import shaped_run, sim_config, sim_session

HOG = "while True: pass"


@contextlib.contextmanager
def cpu_hogs(n: int) -> Iterator[list[subprocess.Popen]]:
    """``n`` processes spinning a core each, stopped (by their own ids) on exit."""
    procs = [subprocess.Popen([sys.executable, "-c", HOG], stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for _ in range(n)]
    try:
        time.sleep(0.2 if n else 0.0)  # let them start spinning before the clock starts
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def realtime_benchmark(seconds: float = 60.0, hogs: int = 0, fidelity: str = "switching",
                       max_missed_pct: float = 0.1, max_p99_us: float = 100.0,
                       rt_priority: int = 0, params: str = "", live: bool = False,
                       spin_us: float | None = None) -> dict:
    """Run ``seconds`` of real-time pacing beside ``hogs`` CPU hogs and return the loop's
    timing summary (:meth:`hil.bench.loop.TimingStats.summary`) plus ``compute_mean_us``,
    ``run_s`` (simulated time the loop covered), ``run_minus_wall_ticks``, the bounds and
    ``verdict`` (``PASS`` or ``FAIL (timing)``). ``live``: the run log teed to a
    :class:`~hil.logs.live.LiveView` on a free loopback port, as ``hil run --live``
    does (with no viewer connected: what the loop pays is the hand-off and the
    publisher thread beside it); ``live_published`` / ``live_dropped`` count its
    messages."""
    if not seconds > 0.0:
        raise ValueError(f"seconds must be > 0, got {seconds!r}")
    load = os.getloadavg()
    aborted = ""
    with contextlib.ExitStack() as stack:
        view = stack.enter_context(LiveView(port=0)) if live else None
        cfg = sim_config(fidelity, params=params)
        if spin_us is not None:  # else the bench default ([loop] spin_us)
            cfg = replace(cfg, loop=replace(cfg.loop, spin_us=spin_us))
        session = stack.enter_context(sim_session(
            cfg, pacing="realtime", overrun_limit=10**9,
            rt_priority=rt_priority, tee=view.offer if view is not None else None))
        stack.enter_context(cpu_hogs(hogs))
        t_start = session.t
        try:
            shaped_run(session, seconds)
        except Exception as exc:  # an interlock that the lateness tripped: report it
            aborted = f"{type(exc).__name__}: {exc}"
        run_s = session.t - t_start
        tm = session.loop.stats.summary()
        compute = session.loop.stats.compute_us
    period = session.loop.period
    res = {**tm, "seconds": seconds, "hogs": hogs, "fidelity": fidelity,
           "load_avg_1_5_15": list(load), "cpus": os.cpu_count(),
           "simulated_run_s": run_s, "run_minus_wall_ticks": (run_s - tm["wall_s"]) / period,
           "max_missed_pct": max_missed_pct, "max_p99_us": max_p99_us, "aborted": aborted,
           "scheduling": session.loop.scheduling, "live": live,
           "spin_us": session.loop.spin_s * 1e6,
           "compute_mean_us": sum(compute) / len(compute) if compute else 0.0}
    if view is not None:
        res.update(live_published=view.published, live_dropped=view.dropped)
    # A tick that covers missed slots advances the world over each of them, so a bench
    # whose own tick costs about a period cannot catch up: say so beside the figures.
    slow = tm["compute_p50_us"] / tm["slots"] * tm["ticks"] > 0.8 * period * 1e6
    res["note"] = (f"the simulated bench computes ~{tm['compute_p50_us']:.0f} us per tick "
                   f"at p50 (covering {tm['slots'] / max(1, tm['ticks']):.2f} periods), "
                   "near or above the period: this machine cannot run it in real time "
                   "now" if slow else "")
    ok = (not aborted and tm["missed_pct"] <= max_missed_pct
          and tm["lateness_p99_us"] <= max_p99_us)
    res["verdict"] = "PASS" if ok else "FAIL (timing)"
    return res


def print_realtime_benchmark(res: dict, con: Console | None = None) -> None:
    load = "/".join(f"{x:.2f}" for x in res["load_avg_1_5_15"])
    t = Table(title=f"real-time pacing at 1 kHz, {res['seconds']:g} s of the simulated "
                    f"bench ({res['fidelity']}), {res['hogs']} CPU hog(s) beside it, "
                    f"{res['scheduling']} scheduling, spin {res['spin_us']:g} us; load "
                    f"average at start {load} on {res['cpus']} CPUs")
    t.add_column("figure")
    t.add_column("value", justify="right")
    rows = (
        ("lateness p50 / p99 / p99.9 / max [us]",
         f"{res['lateness_p50_us']:.0f} / {res['lateness_p99_us']:.0f} / "
         f"{res['lateness_p999_us']:.0f} / {res['lateness_max_us']:.0f}"),
        ("compute mean / p50 / p99 / max [us]",
         f"{res['compute_mean_us']:.1f} / {res['compute_p50_us']:.1f} / "
         f"{res['compute_p99_us']:.0f} / {res['compute_max_us']:.0f}"),
        ("ticks run / deadlines", f"{res['ticks']} / {res['slots']}"),
        ("overruns", f"{res['overruns']}"),
        ("missed deadlines", f"{res['missed_deadlines']} ({res['missed_pct']:.3f} %)"),
        ("simulated run time / wall time [s]",
         f"{res['simulated_run_s']:.3f} / {res['wall_s']:.3f}"),
        ("run minus wall [ticks]", f"{res['run_minus_wall_ticks']:+.2f}"),
        ("bounds", f"missed <= {res['max_missed_pct']:g} %, p99 <= {res['max_p99_us']:g} us"),
        ("stopped early by", res["aborted"] or "-"),
        ("note", res["note"] or "-"),
        ("timing verdict", ("[green]" if res["verdict"] == "PASS" else "[red]")
         + res["verdict"] + "[/]"),
    )
    for k, v in rows:
        t.add_row(k, v)
    (con or Console()).print(t)


LIVE_FIGURES = (("compute mean", "compute_mean_us"), ("compute p50", "compute_p50_us"),
                ("compute p99", "compute_p99_us"))


def live_benchmark(pairs: int = 3, **kwargs) -> dict:
    """What ``--live`` adds per tick [us]: ``pairs`` runs of :func:`realtime_benchmark`
    (``kwargs``) without and with the live view, interleaved (off, on, off, on, ...) so
    that a change in the machine's load falls on both; per figure of
    :data:`LIVE_FIGURES` the median over the pairs of (with - without)
    (``added_<figure>``), and the runs themselves."""
    if pairs < 1:
        raise ValueError(f"pairs must be >= 1, got {pairs!r}")
    runs = [(realtime_benchmark(**kwargs, live=False), realtime_benchmark(**kwargs, live=True))
            for _ in range(pairs)]
    out: dict = {"pairs": pairs, "runs": [{"without_live": a, "with_live": b} for a, b in runs]}
    for _, key in LIVE_FIGURES:
        out[f"added_{key}"] = float(np.median([b[key] - a[key] for a, b in runs]))
    out["added_missed_deadlines"] = float(np.median(
        [b["missed_deadlines"] - a["missed_deadlines"] for a, b in runs]))
    return out


def print_live_benchmark(res: dict, con: Console | None = None) -> None:
    runs = res["runs"]
    first = runs[0]["with_live"]
    load = "/".join(f"{x:.2f}" for x in runs[0]["without_live"]["load_avg_1_5_15"])
    t = Table(title=f"--live: added cost per tick, {res['pairs']} pair(s) of "
                    f"{first['seconds']:g} s runs at 1 kHz real time ({first['fidelity']}), "
                    "without and with the live view, interleaved; no viewer connected; "
                    f"load average at start {load} on {first['cpus']} CPUs")
    t.add_column("figure [us]")
    for k in range(len(runs)):
        t.add_column(f"pair {k + 1}: without / with", justify="right")
    t.add_column("added (median)", justify="right")
    for name, key in LIVE_FIGURES:
        t.add_row(name, *(f"{r['without_live'][key]:.1f} / {r['with_live'][key]:.1f}"
                          for r in runs), f"{res['added_' + key]:+.1f}")
    t.add_row("missed deadlines [1]", *(f"{r['without_live']['missed_deadlines']} / "
                                        f"{r['with_live']['missed_deadlines']}" for r in runs),
              f"{res['added_missed_deadlines']:+.0f}")
    t.add_row("live messages published / dropped", *(
        f"{r['with_live'].get('live_published', 0)} / {r['with_live'].get('live_dropped', 0)}"
        for r in runs), "")
    (con or Console()).print(t)
