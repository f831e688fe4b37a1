"""The discrepancy report: index.md (verdict, candidates, localisation, the gap before
and after) and, when an effect is named, one figure per held-out stroke with the record,
the old model and the new one (50 ms means, as the gap is measured)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from hil.analysis.discrepancy.gap import (
    BLOCK_TICKS,
    SIGNALS,
    TRAVEL_BIN_MM,
    block_means,
    dc_current_as_recorded,
    unit_of,
)
from hil.analysis.replay import power_frame_ticks

PLOTTED = ("position_mm", "speed_rpm", "phase_current_arms", "idc_a")
MAX_FIGURES = 6


def _fmt(x: float, unit: str = "") -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:.3g} {unit}".strip()


def stroke_figure(res, k: int, path: Path) -> Path:
    s = res.ident.strokes[k]
    before, after = res.ident.replays[k], res.gap.replays[k]
    frames = power_frame_ticks(s)
    t = block_means(s.t - s.t_cmd)
    fig = Figure(figsize=(9.0, 8.0), layout="constrained")
    axes = fig.subplots(len(PLOTTED), 1, sharex=True)
    for ax, name in zip(axes, PLOTTED, strict=True):
        hold = (lambda x: dc_current_as_recorded(x, frames)) if name == "idc_a" \
            else (lambda x: x)
        ax.plot(t, block_means(s.rec[name]), color="black", lw=1.2, label="record")
        ax.plot(t, block_means(hold(before[name])), color="tab:red", lw=1.0, ls="--",
                label="nominal model")
        ax.plot(t, block_means(hold(after[name])), color="tab:blue", lw=1.0,
                label=f"with {res.ident.verdict.effect}")
        ax.set_ylabel(f"{name.rsplit('_', 1)[0]} [{SIGNALS[name]}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel(f"time since the move command [s] ({BLOCK_TICKS} ms means)")
    fig.suptitle(f"{res.ident.labels[k]} (held out): record, nominal model, new model")
    fig.savefig(path, dpi=90)
    return path


def write_figures(res, out_dir: Path) -> Path:
    """Write index.md (and the figures) in ``out_dir``; returns the index path."""
    d = res.as_dict()
    v = res.ident.verdict
    lines = [f"# Discrepancy: {', '.join(res.logs)}", "",
             f"**Verdict: {v.verdict}{' ' + v.effect if v.effect else ''}"
             f"{' between ' + ' and '.join(v.rivals) if v.rivals else ''}.** {v.reason}.", "",
             f"Model: `{res.model_in}`. Strokes: {len(res.ident.strokes)}; held out: "
             f"{', '.join(d['heldout']) or 'none (one stroke: judged on itself)'}.", ""]
    if res.params:
        lines += ["## Fitted parameters", "", "| parameter | value | +- |", "|---|---|---|",
                  *(f"| {k} | {x:.4g} | {_fmt(res.params_std.get(k, math.nan))} |"
                    for k, x in res.params.items()), ""]
    if res.model_out:
        lines += [f"New model: `{res.model_out}`.", ""]
    if res.separating_plan:
        lines += [f"Separating plan: `{res.separating_plan}`.", ""]
    lines += ["## Candidates (held-out score, lower is better)", "",
              "| candidate | gain over none | parameters |", "|---|---|---|"]
    for c in d["candidates"]:
        p = ", ".join(f"{k} {x:.3g}" for k, x in c["params"].items())
        lines.append(f"| {c['name']} | {c['gain_over_none']:+.1f} | {p or '-'} |")
    lines += ["", "## Where the nominal model disagrees", ""]
    lines += [f"- {g.text()}" for g in res.ident.regions[:10]] or ["- nowhere above noise"]
    if res.gap is not None:
        lines += ["", "## The gap, held-out strokes (RMSE of 50 ms means; \"by travel\": "
                  f"of {TRAVEL_BIN_MM:g} mm bins of the rod's travel)", "",
                  "| signal | before | after | shrink |", "|---|---|---|---|"]
        for name in res.gap.before:
            unit = unit_of(name)
            lines.append(f"| {name} | {_fmt(res.gap.before[name], unit)} | "
                         f"{_fmt(res.gap.after[name], unit)} | "
                         f"{_fmt(100 * res.gap.shrink(name), '%')} |")
        lines.append("")
        for k in sorted(res.gap.replays)[:MAX_FIGURES]:
            name = f"stroke_{k:02d}.png"
            stroke_figure(res, k, out_dir / name)
            lines += [f"![{res.ident.labels[k]}]({name})", ""]
    if res.confirmation:
        c = res.confirmation
        lines += [f"Switching-kernel confirmation on {c['stroke']}: " + "; ".join(
            f"{n} {_fmt(x['before'])} -> {_fmt(x['after'])}" for n, x in c["rmse"].items()
            if np.isfinite(x["before"])), ""]
    path = out_dir / "index.md"
    path.write_text("\n".join(lines))
    return path
