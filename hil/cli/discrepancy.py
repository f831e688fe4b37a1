"""``hil discrepancy``: where the model and a record disagree, which effect of the library
explains it, the model with it, and the gap before and after."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

from hil.cli.errors import EXIT_CODES, EXIT_FAIL, EXIT_OK, InputError, json_text

VERDICT_EXIT = ("Verdicts and exit codes: 'effect' (named, a new model written) and 'none' "
                "(the nominal model explains the record) exit 0; 'unexplained' and "
                "'ambiguous' (a separating plan written) exit 1.")


def register(sub) -> None:
    p = sub.add_parser(
        "discrepancy", help="name the effect the model lacks, add it, show the gap shrink",
        description="Compare the model with one or more recorded runs (bench runs, hil "
                    "synth runs, hil log import logs) on the balances of its equations "
                    "(DC power, drive voltage, supply vs ACU, rod vs ACU position) "
                    "evaluated on the record's 10 ms blocks; say where they disagree "
                    "(stroke, phase, direction, load sign, drive mode); fit every effect of "
                    "the library (hil synth --list-effects) on half the cases and judge it "
                    "on the other half with a penalty per parameter; conclude effect, none, "
                    "unexplained or ambiguous. For an effect: write the model with it on "
                    "at its fitted values and re-simulate the held-out strokes with the old "
                    "and the new model (before/after RMSE per signal, figures). For "
                    "ambiguous: write the plan that would tell the rivals apart. The method "
                    "is in docs/discrepancy.md.",
        epilog="Examples:\n  hil discrepancy logs/<run>.mcap\n"
               "  hil discrepancy logs/<run>.mcap --out disc/ --json\n"
               "  hil discrepancy a.mcap b.mcap --model my_params.toml\n"
               + VERDICT_EXIT + "\n" + EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("logs", metavar="LOG", nargs="+")
    p.add_argument("--model", metavar="PARAMS", help="the model's parameter file (default: "
                   "the shipped sim_targets/ema/params.toml)")
    p.add_argument("--out", metavar="DIR", help="where the new model, the separating plan, "
                   "summary.json and the report (index.md, figures) go (default: "
                   "discrepancy-<first log's name>/)")
    p.add_argument("--tolerance", type=float, default=3.0, metavar="PCT",
                   help="how far the nominal parameters may be off before a difference "
                        "counts as an effect (default 3 %%, a data sheet's tolerance)")
    p.add_argument("--no-confirm", action="store_true",
                   help="skip the switching-kernel confirmation of the named effect")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=cmd_discrepancy)


def cmd_discrepancy(args: argparse.Namespace) -> int:
    from hil.analysis.discrepancy.model_file import ModelFileError
    from hil.analysis.discrepancy.run import run
    from hil.analysis.discrepancy.workflow import DiscrepancyError
    from hil.analysis.records import RecordError
    from sim_targets.ema import ParameterError

    for p in args.logs:
        if not Path(p).is_file():
            raise InputError(f"{p}: no such file")
    if not 0.0 < args.tolerance <= 25.0:
        raise InputError(f"--tolerance {args.tolerance:g}: allowed 0 < PCT <= 25")
    out = Path(args.out) if args.out else Path(f"discrepancy-{Path(args.logs[0]).stem}")
    try:
        res = run(args.logs, model=args.model, out=out, tolerance=args.tolerance / 100.0,
                  confirm=not args.no_confirm)
    except (RecordError, DiscrepancyError, ModelFileError) as exc:
        raise InputError(str(exc)) from None
    except ParameterError as exc:
        raise InputError(f"--model: {exc}") from None
    d = res.as_dict()
    code = EXIT_OK if d["verdict"] in ("effect", "none") else EXIT_FAIL
    if args.json:
        print(json_text(d))
        return code
    _print(res, d, out)
    return code


def _print(res, d: dict, out: Path) -> None:
    con = Console(file=sys.stdout, soft_wrap=False)
    v = res.ident.verdict
    for w in res.warnings:
        con.print(f"[yellow]warning:[/] {w}", highlight=False)
    head = {"effect": f"EFFECT: {v.effect}", "none": "NONE: no effect needed",
            "unexplained": "UNEXPLAINED by the library",
            "ambiguous": f"AMBIGUOUS between {' and '.join(v.rivals)}"}[v.verdict]
    con.print(f"[bold]{head}[/]  ({v.reason})", highlight=False)
    t = Table(title="candidates on held-out strokes (score gain over 'none'; "
                    "an effect needs +25)", title_justify="left")
    for c in ("candidate", "gain", "parameters"):
        t.add_column(c)
    for c in d["candidates"][:6]:
        t.add_row(c["name"], f"{c['gain_over_none']:+.0f}",
                  ", ".join(f"{k} {x:.3g}" for k, x in c["params"].items()) or "-")
    con.print(t)
    if res.params:
        con.print("fitted: " + ", ".join(
            f"{k} = {x:.4g} +- {res.params_std.get(k, math.nan):.2g}"
            for k, x in res.params.items()), highlight=False)
    regs = v.remaining if v.verdict == "unexplained" and v.remaining else res.ident.regions
    con.print("where the nominal model disagrees:" if regs else
              "the nominal model agrees with the record within its noise", highlight=False)
    for g in regs[:5]:
        con.print(f"  {g.text()}", highlight=False)
    con.print("the paper's two gaps (seed 000 section 5), stroke by stroke:", highlight=False)
    for f in res.ident.findings:
        con.print(f"  {f.text()}", highlight=False)
    if res.gap is not None:
        g = Table(title="held-out RMSE (50 ms means): nominal -> with the effect",
                  title_justify="left")
        for c in ("signal", "before", "after", "shrink"):
            g.add_column(c, justify="right" if c != "signal" else "left")
        for name in res.gap.before:
            b, a = res.gap.before[name], res.gap.after[name]
            if math.isfinite(b):
                g.add_row(name, f"{b:.3g}", f"{a:.3g}", f"{100 * res.gap.shrink(name):.0f} %")
        con.print(g)
    if res.model_out:
        con.print(f"new model: {res.model_out}", highlight=False)
    if res.separating_plan:
        con.print(f"separating plan: {res.separating_plan}  (hil run / hil synth it, then "
                  "hil discrepancy the new log)", highlight=False)
    con.print(f"report: {out / 'index.md'}  ({res.wall_s:.0f} s)", highlight=False)
