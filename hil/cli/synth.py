"""``hil synth``: measured-like data with a hidden truth; ``hil synth --list-effects``."""

from __future__ import annotations

import argparse
import sys

from rich.console import Console
from rich.table import Table

from hil.cli.bench_file import BENCH_HELP, load_bench_arg
from hil.cli.errors import (
    EXIT_FAIL,
    EXIT_INPUT,
    EXIT_OK,
    EXIT_USAGE,
    DeviceError,
    InputError,
    json_text,
)

DESCRIPTION = (
    "Run a plan on the simulated bench with a hidden TRUTH model and write a log that looks "
    "measured. The truth is the nominal parameter file with the --effect(s) switched on and "
    "errors of +-PCT drawn on the actuator's physical parameters (motor R, L, ke, inertias, "
    "nut mass, friction, efficiency; not the ACU firmware's constants, the exact geometry, "
    "the numerics or the bench's own servo and supply). The simulated ACU, I/O module and "
    "supply measure through noisy, offset, quantised sensors (--noise); the drivers decode "
    "their frames as on hardware. The log has the format of a bench run and says it is "
    "synthetic (noise preset, PCT, seed), but never which effect it holds or any truth "
    "value: its parameter record and attached parameter file are the nominal ones. The "
    "truth (effects and their values, the perturbed parameters, the sensor offsets drawn) "
    "goes to LOG's sidecar, <LOG stem>.truth.json. docs/synth.md has the details.")

EPILOG = (
    "Examples:\n"
    "  hil synth --list-effects\n"
    "  hil synth plans/six_case.toml --effect lock --out synth/lock.mcap\n"
    "  hil synth plans/six_case.toml --effect friction=coulomb_nm=0.03 --seed 4 \\\n"
    "      --fidelity averaged --out synth/friction-4.mcap\n"
    "  hil synth plans/six_case.toml --effect hall_offset --effect source_resistance \\\n"
    "      --noise high --perturb 5 --out synth/two.mcap\n"
    "  hil synth plans/six_case.toml --out synth/none.mcap     # no effect: noise, errors\n\n"
    "Noise presets (per sensor: docs/synth.md): none = ideal sensors, as hil run simulates; "
    "default = a well-kept bench (e.g. phase currents 0.05 A noise + 0.05 A offset spread, "
    "12-bit ADC; load cell 1 N + 2 N; supply readback 10 mV, 15 mV steps); high = 3 x the "
    "default noise and offsets.\n\n"
    "Determinism: the seed draws the parameter errors and every sensor's noise and "
    "offset; the same plan, options and seed give the same log apart from its wall-clock "
    "fields (the start time under every log time, the loop's compute times).\n\n"
    "Exit codes: 0 log and truth written, every stroke passed; 1 written, but a stroke "
    "failed its criteria or the run was aborted (the data may still be what you wanted, "
    "e.g. a lock that stalls a retraction); 2 usage error; 3 bad input (unknown effect, "
    "bad key or value, PCT or seed out of range, bad plan or bench file, --out exists): "
    "one line, nothing written.")


def register(sub) -> None:
    sy = sub.add_parser(
        "synth", help="measured-like data with a hidden effect, noise and parameter errors",
        description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sy.add_argument("plan", metavar="PLAN", nargs="?",
                    help="plan file (.toml or .py), run as hil run would")
    sy.add_argument("--effect", action="append", default=[], metavar="NAME[=k=v,...]",
                    help="switch an effect of the library (or friction_band, outside it: "
                         "the control of hil discrepancy's 'unexplained') on in the truth, "
                         "at its default magnitude or with the given parameters (units as "
                         "--list-effects shows); repeat for several; none: the truth has "
                         "no effect")
    sy.add_argument("--noise", default="default", metavar="PRESET",
                    help="sensor noise preset: none, default or high (default: default)")
    sy.add_argument("--perturb", default="3", metavar="PCT",
                    help="errors of +-PCT %% drawn (uniform) on the physical EMA parameters, "
                         "0 <= PCT <= 20 (default: 3)")
    sy.add_argument("--seed", default="0", metavar="N",
                    help="seed of the parameter errors and the sensor noise, 0 <= N <= 999999 "
                         "(default: 0)")
    sy.add_argument("--fidelity", choices=("switching", "averaged"),
                    help="plant fidelity of the truth. Default: the bench file's "
                         "[simulation].fidelity, which is switching unless it says "
                         "otherwise: the PWM-resolved plant, as a bench measures it, and "
                         "not the averaged model a fit would use (data made by the fitting "
                         "model itself would flatter the fit). averaged: for sweeps of "
                         "dozens of runs; the six-case plan took 171 s against 229 s "
                         "switching here (most of a run is the bench loop's CAN and "
                         "logging work, the same for both)")
    sy.add_argument("--bench", metavar="TOML", help=BENCH_HELP + "; simulated benches only")
    sy.add_argument("--out", metavar="LOG", help="the synthetic log to write (a new file); "
                                                 "the truth goes beside it")
    sy.add_argument("--json", action="store_true",
                    help="print one JSON object (with --list-effects: the library)")
    sy.add_argument("--list-effects", action="store_true",
                    help="list the effect library: name, description, parameters with "
                         "units, bounds and default magnitude; run nothing")
    sy.set_defaults(func=cmd_synth)


def cmd_synth(args: argparse.Namespace) -> int:
    if args.list_effects:
        return _list_effects(args.json)
    if not args.plan or not args.out:
        print("hil synth: a PLAN and --out LOG are needed (or --list-effects); see "
              "hil synth --help", file=sys.stderr)
        return EXIT_USAGE
    from dataclasses import replace

    from drivers.can_bus import CanConfigError
    from drivers.hp6032a import SupplyError
    from hil.bench.execute import OutputError, PlanBenchMismatch
    from hil.bench.synth import SynthError, parse_effects, synthesize
    from hil.plans.plan_file import PlanError, load_plan

    try:
        effects = parse_effects(args.effect)
        plan = load_plan(args.plan)
        cfg = load_bench_arg(args)
        if args.fidelity:
            cfg = replace(cfg, simulation=replace(cfg.simulation, fidelity=args.fidelity))
        out = synthesize(plan, cfg, log_path=args.out, effects=effects, noise=args.noise,
                         perturb_pct=args.perturb, seed=args.seed)
    except (SynthError, PlanError, PlanBenchMismatch, OutputError) as exc:
        raise InputError(str(exc)) from None
    except (SupplyError, CanConfigError) as exc:
        raise DeviceError(str(exc)) from None
    except OSError as exc:
        raise InputError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    run = out.run
    summary = {"log": str(run.log_path), "truth": str(out.truth_path), "passed": run.passed,
               "aborted": run.aborted, "plan": plan.name, "noise": args.noise,
               "perturb_pct": out.truth["perturbation"]["pct"], "seed": out.truth["seed"],
               "fidelity": cfg.simulation.fidelity,
               "strokes": [{"case": r.case, "direction": r.direction, "passed": r.passed}
                           for r in run.results]}
    if args.json:
        print(json_text(summary))
    else:
        ok = sum(r.passed for r in run.results)
        print(f"synthetic log: {run.log_path} ({plan.name}, {len(run.results)} strokes, "
              f"{ok} passed; noise {args.noise}, +-{summary['perturb_pct']:g} %, seed "
              f"{summary['seed']}, {cfg.simulation.fidelity})")
        print(f"truth: {out.truth_path} (keep it from the workflow under test)")
        if run.aborted:
            print(f"aborted: {run.aborted}")
    if run.input_error:
        return EXIT_INPUT
    return EXIT_OK if run.passed else EXIT_FAIL


def library() -> list[dict]:
    """The effect library as plain data (``--list-effects --json``), then the effects
    outside it (``in_library`` false: the plant renders them, ``hil discrepancy`` has no
    term for them)."""
    from sim_targets.ema.effects import ALL, OUTSIDE

    return [{"name": e.name, "description": e.description, "section": e.section,
             "source": e.source, "in_library": e.name not in OUTSIDE,
             "params": [{"key": p.key, "unit": p.unit, "default": p.default, "off": p.off,
                         "min": p.bounds.lo, "max": p.bounds.hi,
                         "min_inclusive": p.bounds.lo_incl, "max_inclusive": p.bounds.hi_incl,
                         "bounds": p.bounds.text(p.key), "note": p.note}
                        for p in e.params]}
            for e in ALL.values()]


def _list_effects(as_json: bool) -> int:
    lib = library()
    if as_json:
        print(json_text({"effects": lib}))
        return EXIT_OK
    con = Console()
    if not con.is_terminal:
        con.width = max(con.width, 140)
    n_in = sum(e["in_library"] for e in lib)
    t = Table(title=f"effect library: {n_in} effects, each off in the nominal model "
                    "(--effect NAME switches one on at its default); below the line, "
                    f"{len(lib) - n_in} outside the library: the plant renders it, hil "
                    "discrepancy has no term for it (the control of its 'unexplained')")
    for col in ("effect", "description", "parameter", "unit", "default", "bounds"):
        t.add_column(col, overflow="fold")
    for e in lib:
        for i, p in enumerate(e["params"]):
            t.add_row(e["name"] + ("" if e["in_library"] else " (outside)") if i == 0 else "",
                      e["description"] if i == 0 else "",
                      p["key"], p["unit"], f"{p['default']:g}", p["bounds"],
                      end_section=i == len(e["params"]) - 1)
    con.print(t)
    return EXIT_OK
