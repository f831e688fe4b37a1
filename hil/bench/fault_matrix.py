"""The fault matrix: every fault kind against a short loaded stroke, judged from its log.

Each kind runs as its own TOML plan (``[[fault]]`` declared as a user would): supply
28 V, one extension under Nz 1.5 cut at 1 s (a fraction of the stroke: the EMA at full
speed under load when the fault begins at :data:`ONSET_S`), on the averaged plant in
virtual time; ``overrun_burst``, the bench computer's own fault, in real-time pacing.
The verdict of each row is :func:`hil.logs.safety.safety_report` of the finished log.
``python -m hil.bench.fault_matrix docs/safety.md`` writes the measured table into the
document between its markers.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from hil.bench.config import load_bench
from hil.bench.execute import HostClock, execute
from hil.plans.plan_file import load_plan
from hil.plans.safety import FAULT_KINDS, INTERLOCKS

ONSET_S = 0.9  # run time of each fault's onset [s]: the stroke is moving at full speed
PLAN = """[plan]
name = "fault-{kind}"
description = "fault matrix: {kind} during a loaded extension"
settle_s = 0.1

[[case]]
name = "loaded-extension"
nz = 1.5
vdc = 28.0
current_limit_a = 30.0
stroke_timeout_s = 1.0
strokes = ["extend"]

[[fault]]
at_s = {at}
kind = "{kind}"
"""
BENCH = '[simulation]\nfidelity = "averaged"\n'
# Real time (overrun_burst): 50 consecutive overruns, not 10, so that a loaded machine's
# own late ticks cannot end the run before the burst; the burst (3 ms in every 1 ms tick
# for 0.5 s, ~125 ticks) overruns every tick on any machine and trips it.
REALTIME_BENCH = BENCH + "[loop]\noverrun_limit = 50\n"
MARKERS = {"fault-matrix": ("<!-- fault-matrix:begin -->", "<!-- fault-matrix:end -->"),
           "interlocks": ("<!-- interlocks:begin -->", "<!-- interlocks:end -->")}


def run_kind(kind: str, folder: Path, host_clock: HostClock | None = None) -> dict:
    """Run ``kind``'s plan in ``folder``; its report row plus the outcome's facts.
    ``host_clock``: the clock the real-time run paces on (the host's by default)."""
    folder.mkdir(parents=True, exist_ok=True)
    plan_path = folder / f"fault-{kind}.toml"
    plan_path.write_text(PLAN.format(kind=kind, at=ONSET_S))
    bench_path = folder / "bench.toml"
    pacing = "realtime" if kind == "overrun_burst" else "virtual"
    bench_path.write_text(REALTIME_BENCH if pacing == "realtime" else BENCH)
    outcome = execute(load_plan(plan_path), load_bench(bench_path), pacing=pacing,
                      log_path=folder / f"fault-{kind}.mcap", host_clock=host_clock)
    (row,) = outcome.safety["faults"]
    return {**row, "kind": kind, "pacing": pacing, "aborted": outcome.aborted,
            "stopped": [c for c, _ in outcome.stopped_cases], "verdict": outcome.verdict,
            "safe_failures": outcome.safe_failures, "log": str(outcome.log_path),
            "complete": outcome.safety["complete"], "expected": FAULT_KINDS[kind].caught_by}


def run_matrix(folder: Path, kinds=tuple(FAULT_KINDS)) -> list[dict]:
    return [run_kind(k, Path(folder) / k) for k in kinds]


def survived_text(rows: list[dict]) -> str:
    return f"faults survived {sum(r['survived'] for r in rows)}/{len(rows)}"


def _ms(v: float) -> str:
    return f"{v * 1e3:.0f}" if math.isfinite(v) else "never"


def markdown(rows: list[dict]) -> str:
    """The measured matrix as a Markdown table (the document's generated part)."""
    out = [f"Measured by `python -m hil.bench.fault_matrix docs/safety.md` (onset at "
           f"{ONSET_S:g} s of run time, the EMA extending at full speed under Nz 1.5); "
           f"**{survived_text(rows)}**.", "",
           "Times are run time from the onset (detect) or from the trip (safe: steps 1-3; "
           "load under 200 N); *host* is the bench computer's own time for steps 1-3.", "",
           "| fault | what it does | pacing | detected by | detect [ms] | safe [ms] | "
           "host [ms] | load < 200 N [ms] | supply off | survived | failures reported |",
           "|---|---|---|---|---:|---:|---:|---:|---|---|---|"]
    for r in rows:
        fk = FAULT_KINDS[r["kind"]]
        fails = "; ".join(r["safe_failures"]).replace("|", "/") or "-"
        out.append(f"| `{r['kind']}` | {fk.does} | {r['pacing']} | `{r['detected_by']}` "
                   f"| {_ms(r['detect_s'])} | {_ms(r['safe_s'])} | "
                   f"{r['host_s'] * 1e3:.2f} | {_ms(r['unload_s'])} | "
                   f"{'yes' if r['supply_off'] else 'NO'} | "
                   f"{'yes' if r['survived'] else 'NO'} | {fails} |")
    return "\n".join(out) + "\n"


def interlock_table() -> str:
    """The declared interlocks (hil/plans/safety.py) with their defaults, as Markdown."""
    out = ["| interlock | group | guards | default action | priority | thresholds "
           "(default, allowed range) |", "|---|---|---|---|---:|---|"]
    for d in INTERLOCKS.values():
        th = "; ".join(f"`{k}` = {t.default:g} ({t.rng.text(k)})"
                       for k, t in d.thresholds.items()) or "-"
        guards = d.guards.replace("|", "\\|")  # a Markdown cell
        out.append(f"| `{d.name}` | {d.group} | {guards} | `{d.action}` | {d.priority} "
                   f"| {th} |")
    return "\n".join(out) + "\n"


def write_into(doc: Path, rows: list[dict]) -> None:
    """Replace the text between the document's markers: the interlock table and the
    measured matrix (:func:`markdown`)."""
    text = doc.read_text()
    for name, body in (("interlocks", interlock_table()), ("fault-matrix", markdown(rows))):
        begin, end = MARKERS[name]
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        text = f"{head}{begin}\n{body}{end}{tail}"
    doc.write_text(text)


if __name__ == "__main__":  # python -m hil.bench.fault_matrix docs/safety.md
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        result = run_matrix(Path(tmp))
    print(markdown(result))
    if len(sys.argv) > 1:
        write_into(Path(sys.argv[1]), result)
    sys.exit(0 if all(r["survived"] for r in result) else 1)
