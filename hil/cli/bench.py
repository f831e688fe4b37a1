"""``hil bench``: the benchmarks. Each prints its figures; comparisons are ratios within
one run, because shared machines are noisy."""

from __future__ import annotations

import argparse
import json

from rich.console import Console
from rich.table import Table

from hil.cli.errors import EXIT_OK, InputError


def register(sub) -> None:
    bench = sub.add_parser("bench", help="benchmarks (print their figures)",
                           description="Benchmarks. Figures are compared as ratios within "
                                       "one run, because shared machines are noisy.")
    bsub = bench.add_subparsers(dest="bench", metavar="WHAT", required=True)
    plant = bsub.add_parser(
        "plant", help="plant kernel speed: switching, averaged, plain Python",
        description="Times the switching kernel on one core over a nominal extension "
                    "(ns per grid step, real-time factor) on its default grid "
                    "(simulation.switching_step, 5 us) and on the paper's 1 us step, the "
                    "averaged model, and the switching model with the JIT disabled over a "
                    "short interval; reports the JIT compile time separately and checks "
                    "both switching grids against a 0.1 us-step reference.")
    plant.add_argument("--seconds", type=float, default=2.0,
                       help="simulated seconds for the compiled runs (default 2)")
    plant.add_argument("--python-seconds", type=float, default=0.002,
                       help="simulated seconds for the JIT-disabled run (default 0.002)")
    plant.add_argument("--repeats", type=int, default=3,
                       help="time each compiled run this many times, keep the fastest")
    plant.add_argument("--no-reference", action="store_true",
                       help="skip the 0.1 us reference run (50x the switching run's time) "
                            "and the 1 us run")
    plant.add_argument("--json", action="store_true", help="print one JSON object instead")
    plant.set_defaults(func=cmd_bench_plant)
    world = bsub.add_parser(
        "world", help="plant, world, simulated bench and a six-case-shaped run side by side",
        description="Times, in one run, four layers of the simulated bench: the EMA plant "
                    "alone (ideal load and supply), the simulated world (EMA + hydraulic "
                    "servo + supply in one kernel, SimWorld.tick per 1 ms), the whole "
                    "simulated bench (the drivers talking through pyvisa and python-can to "
                    "the simulated peers, Bench.step per tick, no log) and a six-case-shaped "
                    "run (BenchSession: supply, strokes under Nz 1.5, force loop, "
                    "interlocks, MCAP log). Reports each as a multiple of real time (wall "
                    "and CPU), with compute p50/p99 per tick and its cost over the plant's. "
                    "--profile prints instead where a six-case-shaped tick's time goes.",
        epilog="Examples:\n  hil bench world\n  hil bench world --profile\n"
               "  hil bench world --compare-virtual-bus --seconds 4",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    world.add_argument("--seconds", type=float, default=2.0,
                       help="simulated seconds per run (default 2)")
    world.add_argument("--repeats", type=int, default=3,
                       help="time each run this many times, keep the fastest")
    world.add_argument("--fidelity", choices=("switching", "averaged"), default="switching",
                       help="plant fidelity (default switching)")
    world.add_argument("--compare-virtual-bus", action="store_true",
                       help="also run the bench and the shaped run on python-can's own "
                            "'virtual' bus (the transport's share, in the same run)")
    world.add_argument("--params", metavar="TOML", default="",
                       help="plant parameter file (default: the shipped one), e.g. one "
                            "with another [simulation] switching_step")
    world.add_argument("--profile", action="store_true",
                       help="print the split of a six-case-shaped tick: plant kernel, "
                            "peers, CAN transport, DBC codecs, drivers, log...")
    world.add_argument("--interface", choices=("lockstep", "virtual"), default="lockstep",
                       help="simulated CAN transport for --profile (default lockstep)")
    world.add_argument("--json", action="store_true", help="print one JSON object instead")
    world.set_defaults(func=cmd_bench_world)
    rt = bsub.add_parser(
        "realtime", help="real-time pacing on the simulated bench: lateness, overruns",
        description="Runs --seconds of 1 kHz real-time pacing on the simulated bench (a "
                    "six-case-shaped run: supply, strokes under Nz 1.5, force loop, "
                    "interlocks, MCAP log) and reports tick lateness p50/p99/p99.9/max, "
                    "compute time, overruns, missed deadlines, the simulated run time "
                    "against the wall time, and a timing verdict against the bounds. "
                    "--hog runs CPU hogs (processes spinning a core) beside it. The load "
                    "average at the start is printed with the figures. Exit code 0 when "
                    "the figures were measured, whatever the verdict.",
        epilog="Examples:\n  hil bench realtime --seconds 60\n"
               "  hil bench realtime --seconds 60 --hog",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    rt.add_argument("--seconds", type=float, default=60.0,
                    help="seconds of real-time run (default 60)")
    rt.add_argument("--hog", type=int, nargs="?", const=1, default=0, metavar="N",
                    help="run N CPU hogs beside the bench (--hog alone: 1)")
    rt.add_argument("--fidelity", choices=("switching", "averaged"), default="switching",
                    help="plant fidelity (default switching)")
    rt.add_argument("--max-missed-pct", type=float, default=0.1,
                    help="timing bound: missed deadlines in %% of them (default 0.1)")
    rt.add_argument("--max-p99-us", type=float, default=100.0,
                    help="timing bound: p99 lateness [us] (default 100)")
    rt.add_argument("--params", metavar="TOML", default="",
                    help="plant parameter file (default: the shipped one)")
    rt.add_argument("--rt-priority", type=int, default=0, metavar="P",
                    help="SCHED_FIFO priority 1..99 for the loop's thread, as [loop] "
                         "rt_priority in a bench file (default 0: normal scheduling)")
    rt.add_argument("--spin-us", type=float, default=None, metavar="US",
                    help="busy-wait this long before each deadline instead of sleeping, "
                         "as [loop] spin_us in a bench file (default: the whole period)")
    rt.add_argument("--live", type=int, nargs="?", const=3, default=None, metavar="PAIRS",
                    help="measure what hil run --live adds per tick: PAIRS (default 3) "
                         "runs without and with the run log teed to a live view, "
                         "interleaved; prints the median added compute time")
    rt.add_argument("--json", action="store_true", help="print one JSON object instead")
    rt.set_defaults(func=cmd_bench_realtime)
    blog = bsub.add_parser(
        "log", help="run-log write cost",
        description="Writes a synthetic 1 kHz run (4 topics per tick) through RunLog and "
                    "reports the cost per write, of the writes that close a chunk, and the "
                    "file size per second of run.")
    blog.add_argument("--messages", type=int, default=50_000, help="messages to write")
    blog.add_argument("--json", action="store_true", help="print one JSON object instead")
    blog.set_defaults(func=cmd_bench_log)


def cmd_bench_plant(args: argparse.Namespace) -> int:
    from hil.perf.plant import plant_benchmark, print_plant_benchmark

    res = plant_benchmark(seconds=args.seconds, python_seconds=args.python_seconds,
                          reference=not args.no_reference, repeats=max(1, args.repeats))
    if args.json:
        print(json.dumps(res))
    else:
        print_plant_benchmark(res)
    return EXIT_OK


def cmd_bench_world(args: argparse.Namespace) -> int:
    _positive(args.seconds, "--seconds")
    if args.profile:
        from hil.perf.profile import print_profile, profile_bench

        res = profile_bench(seconds=args.seconds, fidelity=args.fidelity,
                            interface=args.interface, params=args.params)
        printer = print_profile
    else:
        from hil.perf.world import print_world_benchmark, world_benchmark

        res = world_benchmark(seconds=args.seconds, repeats=max(1, args.repeats),
                              fidelity=args.fidelity,
                              compare_virtual_bus=args.compare_virtual_bus,
                              params=args.params)
        printer = print_world_benchmark
    if args.json:
        print(json.dumps(res))
    else:
        printer(res)
    return EXIT_OK


def cmd_bench_realtime(args: argparse.Namespace) -> int:
    from hil.perf.realtime import (
        live_benchmark,
        print_live_benchmark,
        print_realtime_benchmark,
        realtime_benchmark,
    )

    _positive(args.seconds, "--seconds")
    if args.hog < 0:
        raise InputError(f"--hog must be a number of hogs >= 0, got {args.hog}")
    if not 0 <= args.rt_priority <= 99:
        raise InputError(f"--rt-priority must be in 0..99, got {args.rt_priority}")
    if args.live is not None and args.live < 1:
        raise InputError(f"--live must be a number of pairs >= 1, got {args.live}")
    if args.spin_us is not None and not 0.0 <= args.spin_us <= 1e6:
        raise InputError(f"--spin-us must be in 0..1000000 us, got {args.spin_us}")
    kwargs = dict(seconds=args.seconds, hogs=args.hog, fidelity=args.fidelity,
                  max_missed_pct=args.max_missed_pct, max_p99_us=args.max_p99_us,
                  rt_priority=args.rt_priority, params=args.params, spin_us=args.spin_us)
    if args.live is not None:
        res = live_benchmark(args.live, **kwargs)
        printer = print_live_benchmark
    else:
        res = realtime_benchmark(**kwargs)
        printer = print_realtime_benchmark
    if args.json:
        print(json.dumps(res))
    else:
        printer(res)
    return EXIT_OK


def _positive(value: float, flag: str) -> None:
    if not (value > 0.0 and value < 1e6):
        raise InputError(f"{flag} must be a number of seconds in (0, 1e6), got {value!r}")


def cmd_bench_log(args: argparse.Namespace) -> int:
    from hil.perf.log import runlog_benchmark

    res = runlog_benchmark(max(1000, args.messages))
    if args.json:
        print(json.dumps(res))
    else:
        t = Table(title=f"run log: {res['messages']} messages of a 1 kHz run")
        t.add_column("figure")
        t.add_column("value", justify="right")
        for k, v in res.items():
            t.add_row(k, f"{v:.3g}" if isinstance(v, float) else str(v))
        Console().print(t)
    return EXIT_OK
