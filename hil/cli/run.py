"""``hil run`` and ``hil plan check``: run a plan on the bench, or validate one."""

from __future__ import annotations

import argparse
import contextlib
import json
import math

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from hil.cli.bench_file import BENCH_HELP, load_bench_arg
from hil.cli.errors import EXIT_FAIL, EXIT_INPUT, EXIT_OK, DeviceError, InputError, json_text


def register(sub) -> None:
    run = sub.add_parser(
        "run", help="run a test plan on the bench (simulated unless --bench says otherwise)",
        description="Run a plan: for each case set the supply through the HP 6032A driver "
                    "and wait for CV, arm the load servo, command the ACU over CAN, track "
                    "the load Nz * F_1g(x_a) with the force loop, wait for the end of "
                    "stroke or the timeout, judge the case's criteria and unload. One MCAP "
                    "log per run in --out (see docs/log-format.md). Ctrl-C or SIGTERM "
                    "stops the run with the bench made safe (load off, EMA stopped, supply "
                    "output off) and the log finished.",
        epilog="Examples:\n  hil run plans/six_case.toml\n"
               "  hil run plans/six_case.toml --json > summary.json\n"
               "  hil run plans/scripted_example.py --realtime\n"
               "  hil run plans/six_case.toml --live      # watch it in Foxglove\n"
               "Pacing: virtual (as fast as possible) is the default in simulation, real "
               "time on hardware. Exit codes: 0 every stroke passed, 1 a stroke failed or "
               "the run was aborted, 3 bad plan or bench file (no device touched), 4 a "
               "device did not answer.", formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("plan", metavar="PLAN", help="plan file: .toml (data) or .py (script)")
    run.add_argument("--bench", metavar="TOML", help=BENCH_HELP)
    pace = run.add_mutually_exclusive_group()
    pace.add_argument("--realtime", action="store_true",
                      help="1 kHz ticks on the wall clock; lateness and overruns measured")
    pace.add_argument("--virtual", action="store_true",
                      help="ticks as fast as the CPU allows (simulation only makes sense)")
    run.add_argument("--fidelity", choices=("switching", "averaged"),
                     help="simulated plant fidelity (default: the bench file's, switching)")
    run.add_argument("--out", metavar="DIR", default="logs", help="log directory (default logs/)")
    run.add_argument("--json", action="store_true",
                     help="print the summary as one JSON object (progress goes to stderr)")
    run.add_argument("--live", action="store_true",
                     help="publish the run's channels, as it runs, on a Foxglove WebSocket "
                          "server (open ws://HOST:PORT in Foxglove); in virtual pacing the "
                          "run waits for the viewer first, in real time it starts at once")
    run.add_argument("--port", type=int, default=8765,
                     help="--live: the server's port (default 8765; 0 = any free one)")
    run.add_argument("--host", default="127.0.0.1",
                     help="--live: the address to listen on (default 127.0.0.1: this "
                          "machine only)")
    run.set_defaults(func=cmd_run)

    plan = sub.add_parser("plan", help="test plans: check one without running it")
    psub = plan.add_subparsers(dest="plan_command", metavar="ACTION", required=True)
    pc = psub.add_parser("check", help="validate a plan; nothing is run, no device is touched",
                         description="Validate a plan file (TOML or Python script) and "
                                     "print its cases, strokes and criteria, then check it "
                                     "can pass on the bench (--bench; the simulated bench "
                                     "by default): setpoints inside the supply envelope, "
                                     "Nz x F_1g inside the force limit, a supply poll "
                                     "period the runner can settle on. A script is never "
                                     "executed: it is parsed and compiled, run(bench) is "
                                     "found by reading it, and its bench calls with "
                                     "literal arguments are checked. A bad plan gets one "
                                     "message naming the file, the key (or line), the bad "
                                     "value and what is allowed; exit code 3.")
    pc.add_argument("plan", metavar="PLAN")
    pc.add_argument("--bench", metavar="TOML", help=BENCH_HELP)
    pc.add_argument("--json", action="store_true", help="print one JSON object instead")
    pc.set_defaults(func=cmd_plan_check)


def _load_plan(path: str):
    from hil.plans.plan_file import PlanError, load_plan

    try:
        return load_plan(path)
    except PlanError as exc:
        raise InputError(str(exc)) from None


def cmd_plan_check(args: argparse.Namespace) -> int:
    from hil.bench.feasibility import PlanBenchMismatch, check_plan_on_bench
    from hil.plans.plan_file import PlanError, inspect_plan, plan_report
    from sim_targets.ema import load

    try:
        plan = inspect_plan(args.plan)  # never executes a script
    except PlanError as exc:
        raise InputError(str(exc)) from None
    cfg = load_bench_arg(args)
    try:
        check_plan_on_bench(plan, cfg, load(cfg.simulation.params or None))
    except PlanBenchMismatch as exc:
        raise InputError(str(exc)) from None
    rep = {**plan_report(plan), "bench": cfg.source}
    if args.json:
        print(json.dumps(rep))
        return EXIT_OK
    con = Console()
    con.print(f"[bold]{rep['name']}[/] ({rep['kind']}, {rep['source']}): valid, and can "
              f"pass on {cfg.source}")
    if rep.get("description"):
        con.print(rep["description"])
    if rep["kind"] == "script":
        con.print("checked without running it: " + "; ".join(rep["checked"]) + ". "
                  f"{len(rep['bench_calls'])} bench call(s) found; what the script computes "
                  "is checked when it runs, by the same bench API, before any device.")
        if rep["computed"]:
            con.print(f"{' and '.join(rep['computed'])}: computed when the script runs; "
                      "shown by hil run")
        return EXIT_OK
    # Criteria wrap at their spaces, never inside a name: the column is at least as wide
    # as its longest word; the short columns never wrap (rich would otherwise squeeze the
    # widest column first and fold "peak_phase_current_arms" at 80 columns).
    words = [w for c in rep["cases"] for s in c["strokes"] for line in s["criteria"]
             for w in line.split()]
    t = Table(title=f"{rep['n_cases']} cases, {rep['n_strokes']} strokes",
              collapse_padding=True)
    # The ambient only when a case states one (the lab's 20 C otherwise, as before)
    ambient = any(c["ambient_c"] is not None for c in rep["cases"])
    for col in ("case", "Nz", "Vdc", "ISET", *(("ambient",) if ambient else ()), "stroke",
                "timeout"):
        t.add_column(col, no_wrap=True)
    t.add_column("criteria", min_width=max(map(len, words), default=8))
    for c in rep["cases"]:
        amb = (f"{20.0 if c['ambient_c'] is None else c['ambient_c']:g} C",) if ambient else ()
        for s in c["strokes"]:
            t.add_row(c["name"], f"{c['nz']:g}", f"{c['vdc']:g} V", f"{c['current_limit_a']:g} A",
                      *amb, s["direction"], f"{s['timeout_s']:g} s", "\n".join(s["criteria"]))
    con.print(t)
    return EXIT_OK


class _Progress:
    """Live progress per stroke: rod position as a bar, speed and force beside it."""

    def __init__(self, console: Console, stroke_mm: float):
        self.stroke_mm = stroke_mm
        self.bar = Progress(TextColumn("{task.description:<24}"), BarColumn(),
                            TextColumn("{task.fields[info]}"), TimeElapsedColumn(),
                            console=console, transient=False)
        self.task = None
        self.key = None

    def __enter__(self):
        self.bar.__enter__()
        return self

    def __exit__(self, *exc):
        self.bar.__exit__(*exc)

    def __call__(self, p: dict) -> None:
        if not p["stroke"]:
            return
        key = (p["case"], p["stroke"])
        if key != self.key:
            if self.task is not None:
                self.bar.update(self.task, completed=self.stroke_mm)
            self.key = key
            self.task = self.bar.add_task(f"{p['case']} {p['stroke']}", total=self.stroke_mm,
                                          info="")
        x = p["position_mm"] if p["stroke"] == "extend" else self.stroke_mm - p["position_mm"]
        self.bar.update(self.task, completed=max(0.0, x), info=(
            f"t {p['t_s']:6.2f} s  {p['speed_rpm']:7.0f} rpm  {p['force_n']:7.0f} N"))


def fmt(v, spec: str, unit: str = "") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:{spec}}{unit}"


def _summary_rows(outcome) -> list[dict]:
    rows = []
    for r in outcome.results:
        m = r.measurements
        rows.append({"case": r.case, "nz": r.nz, "vdc": r.vdc, "direction": r.direction,
                     "stroke_time_s": m["stroke_time_s"],
                     "peak_phase_current_arms": m["peak_phase_current_arms"],
                     "force_tracking_rms_pct": m["force_tracking_rms_pct"],
                     "loop_lateness_p99_us": m["loop_lateness_p99_us"],
                     "loop_missed_pct": m.get("loop_missed_pct"),
                     "passed": r.passed, "verdict": r.verdict,
                     "failed": [j.text for j in r.judgements if not j.passed]})
    return rows


def print_summary(con: Console, outcome) -> None:
    from hil.bench.execute import loop_timing_text, safety_lines
    from hil.bench.run_record import timing_verdict
    from hil.logs.run_status import timing_text

    t = Table(title=f"run summary ({outcome.log_path}); I pk = peak phase current "
                    "(A rms), F err = force-tracking RMS error (% of peak demand), late99 = "
                    "loop lateness p99, miss = loop deadlines missed")
    heads = (("case", "left"), ("Nz", "right"), ("Vdc V", "right"), ("stroke", "left"),
             ("time s", "right"), ("I pk A", "right"), ("F err %", "right"),
             ("late99 us", "right"), ("miss %", "right"), ("verdict", "left"))
    for name, justify in heads:
        t.add_column(name, justify=justify, no_wrap=name != "verdict")
    for row in _summary_rows(outcome):
        verdict = "[green]PASS[/]" if row["passed"] else f"[red]{row['verdict']}[/] " + (
            "; ".join(row["failed"]))
        t.add_row(row["case"], f"{row['nz']:g}", fmt(row["vdc"], ".1f"), row["direction"],
                  fmt(row["stroke_time_s"], ".2f"), fmt(row["peak_phase_current_arms"], ".1f"),
                  fmt(row["force_tracking_rms_pct"], ".2f"),
                  fmt(row["loop_lateness_p99_us"], ".0f"), fmt(row["loop_missed_pct"], ".2g"),
                  verdict)
    tm = outcome.timing
    tv = timing_verdict(outcome.timing_checks)
    # The loop's timing as a row of its own, where the strokes' verdicts are read.
    colour = "green" if tv == "PASS" else "red" if tv.startswith("FAIL") else "yellow"
    if tm.get("ticks"):
        t.add_row("whole run", "", "", "loop", "", "", "", fmt(tm.get("lateness_p99_us"), ".0f"),
                  fmt(tm.get("missed_pct"), ".2g"),
                  f"[{colour}]{tv}[/] ({tm['overruns']} overruns, "
                  f"{tm['missed_deadlines']} missed deadlines)")
    con.print(t)
    for c in outcome.checks:
        con.print(("[green]" if c.passed else "[red]") + c.text)
    if tm.get("ticks"):
        con.print(f"loop: {loop_timing_text(tm)}")
    if outcome.scheduling:  # a refused [loop] rt_priority is worth a warning, not an abort
        con.print(("[yellow]" if "refused" in outcome.scheduling else "")
                  + f"loop scheduling: {escape(outcome.scheduling)}")
    for c in outcome.timing_checks:
        con.print(("[green]" if c.passed else "[red]") + "timing over the whole run: " + c.text)
    if outcome.aborted:
        con.print(f"[red]aborted:[/] {outcome.aborted}")
    if outcome.safe_failures:
        con.print("[red]making the bench safe failed:[/] " + "; ".join(outcome.safe_failures))
    for line in safety_lines(outcome):  # trips, safe-state timing, faults survived
        con.print(line, markup=False)
    con.print(f"log: {outcome.log_path}")
    con.print(("[green]PASSED[/]" if outcome.passed else f"[red]{outcome.verdict}[/]")
              + f"; [{colour}]{timing_text(tv, tm)}[/]")


def cmd_run(args: argparse.Namespace) -> int:
    from drivers.can_bus import CanConfigError
    from drivers.hp6032a import SupplyError
    from hil.bench.config import ConfigError, with_fidelity
    from hil.bench.execute import OutputError, execute
    from hil.bench.feasibility import PlanBenchMismatch

    plan = _load_plan(args.plan)
    cfg = load_bench_arg(args)
    if args.fidelity:
        try:
            cfg = with_fidelity(cfg, args.fidelity)
        except ConfigError as exc:
            raise InputError(str(exc)) from None
    pacing = "realtime" if args.realtime else "virtual" if args.virtual else (
        "virtual" if cfg.simulated else "realtime")
    con = Console(stderr=args.json)
    if not con.is_terminal:
        con.width = max(con.width, 120)  # logs and CI captures: do not wrap the table
    with live_view(args, con, pacing) as live:
        tee = live.offer if live is not None else None
        try:
            if args.json:
                outcome = execute(plan, cfg, pacing=pacing, out_dir=args.out, log_tee=tee)
            else:
                con.print(f"[bold]{plan.name}[/]: {plan.source} on "
                          f"{'the simulated bench' if cfg.simulated else cfg.source}, "
                          f"{pacing} pacing")
                with _Progress(con, _stroke_mm(cfg)) as prog:
                    outcome = execute(plan, cfg, pacing=pacing, out_dir=args.out,
                                      progress=prog, log_tee=tee)
        except (PlanBenchMismatch, OutputError) as exc:
            raise InputError(str(exc)) from None
        except (SupplyError, CanConfigError, OSError) as exc:
            raise DeviceError(str(exc)) from None
    if args.json:
        from hil.bench.run_record import timing_verdict

        print(json_text({"plan": plan.name, "pacing": pacing, **outcome.summary(),
                         "timing_verdict": timing_verdict(outcome.timing_checks),
                         "table": _summary_rows(outcome)}))
    else:
        print_summary(con, outcome)
    if outcome.input_error:
        return EXIT_INPUT  # a scripted plan asked for a refused value (bench made safe)
    return EXIT_OK if outcome.passed else EXIT_FAIL


@contextlib.contextmanager
def live_view(args: argparse.Namespace, con: Console, pacing: str):
    """``--live``: a :class:`~hil.logs.live.LiveView` for the run's log (None without
    it). In virtual pacing the run would be over before an app connects, so it waits
    for the first viewer (Ctrl-C gives up). Afterwards: what the viewer got."""
    if not args.live:
        yield None
        return
    from hil.logs.live import LiveView

    try:
        live = LiveView(host=args.host, port=args.port).start()
    except ValueError as exc:  # a port outside 0..65535
        raise InputError(str(exc)) from None
    except OSError as exc:  # the port is taken, the address is not this machine's
        raise InputError(f"--live: {exc}") from None
    try:
        con.print(f"live view: open {live.url} in Foxglove (Open connection > Foxglove "
                  "WebSocket)")
        if pacing == "virtual":
            con.print("waiting for the viewer to subscribe (Ctrl-C to give up)")
            live.wait_for_viewer()
        yield live
    finally:
        live.stop()
    con.print(f"live view: {live.published} messages published, {live.dropped} dropped "
              "for the viewer (the log has every one)")


def _stroke_mm(cfg) -> float:
    from hil.bench.force_control import ForceDemand
    from sim_targets.ema import load

    return ForceDemand.from_params(load(cfg.simulation.params or None)).stroke * 1e3


