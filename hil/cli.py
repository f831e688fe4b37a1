"""``hil``: the bench operator's command line.

Exit codes a script can trust: 0 success; 1 the run finished but failed (e.g. the stroke
did not complete); 2 usage error (bad option); 3 bad input file or value (parameters).
"""

from __future__ import annotations

import argparse
import json
import sys

from rich.console import Console
from rich.table import Table

from . import __version__

EXIT_OK, EXIT_FAIL, EXIT_USAGE, EXIT_INPUT = 0, 1, 2, 3

NZ_RANGE = (0.0, 10.0)
VDC_RANGE = (0.0, 60.0)  # the HP 6032A's output range


class InputError(Exception):
    """A user mistake: reported as one paragraph, no traceback, exit code 3."""


def _bounded(name: str, lo: float, hi: float, unit: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not lo <= v <= hi or (name == "--vdc" and v == 0.0):
            raise argparse.ArgumentTypeError(
                f"{name} {v:g} {unit} is out of range; allowed {lo:g}..{hi:g} {unit}"
                + (" (and above 0)" if name == "--vdc" else ""))
        return v
    return parse


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="hil",
        description="HIL bench runtime for the landing-gear EMA. Every command runs in "
                    "simulation unless a bench configuration says otherwise.",
        epilog="Examples:\n"
               "  hil simulate --nz 1 --vdc 28 --direction extend\n"
               "  hil simulate --nz 3.5 --vdc 20.5 --direction extend --json\n"
               "  hil bench plant\n"
               "Exit codes: 0 ok, 1 run failed, 2 usage error, 3 bad input.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"hil {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    sim = sub.add_parser(
        "simulate", help="one stroke of the plant, no bench: a quick what-if",
        description="Run one extension (from fully retracted) or retraction (from fully "
                    "extended) of the EMA plant under the ideal landing-gear load "
                    "Nz * F_1g(x_a), at a fixed supply voltage, and print its figures.",
        epilog="Figures: stroke_mm and stroke_time_s (command to brake engaged); "
               "plateau_speed_rpm (median |speed| while the demand is on its plateau); "
               "peak_phase_current_arms (20 ms true-rms of the phase currents); "
               "peak_rod_force_n; mode_switches (Grounded <-> CDM changes); "
               "grounded_fraction (share of the move in Grounded Mode); energy_in_j "
               "(from the DC bus, negative = regenerated) and energy_out_j (work done on "
               "the load, negative when the load drives the actuator). Signs in traces "
               "follow the paper: the motor speed is negative while extending.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sim.add_argument("--nz", required=True, type=_bounded("--nz", *NZ_RANGE, "g"),
                     help="vertical load factor Nz (0..10); 1 = the leg's own weight")
    sim.add_argument("--vdc", required=True, type=_bounded("--vdc", *VDC_RANGE, "V"),
                     help="supply voltage at the ACU [V] (0..60; nominal 28)")
    sim.add_argument("--direction", required=True, choices=("extend", "retract"),
                     help="extend = landing gear down (move-down), retract = up (move-up)")
    sim.add_argument("--fidelity", choices=("switching", "averaged"), default="switching",
                     help="switching: 1 us step, PWM resolved (default); averaged: "
                          "duty-averaged bridge, 50 us step, ~40x faster")
    sim.add_argument("--params", metavar="TOML", help="plant parameter file "
                     "(default: the shipped sim_targets/ema/params.toml)")
    sim.add_argument("--csv", metavar="FILE", help="also write the 1 kHz trace as CSV")
    sim.add_argument("--json", action="store_true", help="print one JSON object instead")
    sim.set_defaults(func=cmd_simulate)

    bench = sub.add_parser("bench", help="benchmarks (print their figures)",
                           description="Benchmarks. Figures are compared as ratios within "
                                       "one run, because shared machines are noisy.")
    bsub = bench.add_subparsers(dest="bench", metavar="WHAT", required=True)
    plant = bsub.add_parser(
        "plant", help="plant kernel speed: switching, averaged, plain Python",
        description="Times the switching kernel on one core over a nominal extension "
                    "(ns per 1 us step, real-time factor), the averaged model, and the "
                    "switching model with the JIT disabled over a short interval; reports "
                    "the JIT compile time separately and checks the switching result "
                    "against a 0.1 us-step reference.")
    plant.add_argument("--seconds", type=float, default=2.0,
                       help="simulated seconds for the compiled runs (default 2)")
    plant.add_argument("--python-seconds", type=float, default=0.002,
                       help="simulated seconds for the JIT-disabled run (default 0.002)")
    plant.add_argument("--repeats", type=int, default=3,
                       help="time each compiled run this many times, keep the fastest")
    plant.add_argument("--no-reference", action="store_true",
                       help="skip the 0.1 us reference run (10x the switching run's time)")
    plant.add_argument("--json", action="store_true", help="print one JSON object instead")
    plant.set_defaults(func=cmd_bench_plant)
    return ap


def cmd_simulate(args: argparse.Namespace) -> int:
    from sim_targets.ema import ParameterError, load, simulate_stroke

    try:
        prm = load(args.params)
        res = simulate_stroke(prm, nz=args.nz, vdc=args.vdc, direction=args.direction,
                              fidelity=args.fidelity)
    except ParameterError as exc:
        raise InputError(str(exc)) from None
    m = res.metrics
    out = {"nz": args.nz, "vdc": args.vdc, "direction": args.direction,
           "fidelity": args.fidelity, **m, "energy": res.energy}
    if args.csv:
        _write_csv(args.csv, res.trace)
    if args.json:
        print(json.dumps(out, indent=None, allow_nan=False, default=_json_default))
    else:
        _print_stroke(out)
    return EXIT_OK if m["completed"] else EXIT_FAIL


def _json_default(v):
    return None if v != v else v  # NaN -> null


def _write_csv(path: str, trace: dict) -> None:
    import numpy as np

    names = list(trace)
    np.savetxt(path, np.column_stack([trace[n] for n in names]), delimiter=",",
               header=",".join(names), comments="", fmt="%.6g")


def _print_stroke(out: dict) -> None:
    con = Console()
    t = Table(title=f"EMA {out['direction']}  Nz {out['nz']:g}  Vdc {out['vdc']:g} V  "
                    f"({out['fidelity']})", show_header=True)
    t.add_column("figure")
    t.add_column("value", justify="right")
    rows = [
        ("completed", "yes" if out["completed"] else "NO (timed out)"),
        ("stroke", f"{out['stroke_mm']:.1f} mm"),
        ("stroke time", f"{out['stroke_time_s']:.2f} s"),
        ("speed plateau", f"{out['plateau_speed_rpm']:.0f} rpm"),
        ("peak phase current", f"{out['peak_phase_current_arms']:.2f} A rms"),
        ("peak rod force", f"{out['peak_rod_force_n']:.0f} N"),
        ("Grounded/CDM switches", f"{out['mode_switches']}"),
        ("time in Grounded Mode", f"{100 * out['grounded_fraction']:.1f} %"),
        ("energy from supply", f"{out['energy_in_j']:.1f} J"),
        ("work on the load", f"{out['energy_out_j']:.1f} J"),
        ("energy balance error", f"{100 * out['energy_balance_error']:.3f} %"),
    ]
    for k, v in rows:
        t.add_row(k, v)
    con.print(t)


def cmd_bench_plant(args: argparse.Namespace) -> int:
    from .bench import plant_benchmark, print_plant_benchmark

    res = plant_benchmark(seconds=args.seconds, python_seconds=args.python_seconds,
                          reference=not args.no_reference, repeats=max(1, args.repeats))
    if args.json:
        print(json.dumps(res))
    else:
        print_plant_benchmark(res)
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return EXIT_USAGE
    try:
        return args.func(args)
    except InputError as exc:
        print(f"hil {args.command}: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
