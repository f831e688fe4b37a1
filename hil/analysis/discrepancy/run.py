"""``hil discrepancy`` on run logs: read the strokes, identify, write the model with the
named effect, re-simulate the held-out strokes before and after, and keep it all in one
result (JSON-able) and one output folder (summary.json, the new model, figures).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from hil.analysis.discrepancy.candidates import physical, with_fit
from hil.analysis.discrepancy.gap import Gap, confirm_switching, gap
from hil.analysis.discrepancy.model_file import write_model
from hil.analysis.discrepancy.separate import separating_plan
from hil.analysis.discrepancy.workflow import DiscrepancyError, Identification, identify
from hil.analysis.records import RecordedStroke, recorded_strokes

# The signal each effect moves most (docs/effects.md), where it moves it: the one its gap
# shrink is judged on (a window of gap.WINDOWS, or "by travel", after the comma).
#
# Currents and speeds are judged by travel (gap.TRAVEL_SIGNALS: at the same place of the
# stroke), for every effect alike. By time, a bus-saturated retraction near stall compares
# a model that has stopped with a record still moving, because +-3 % of a parameter the
# workflow does not fit moves that stroke's duration by seconds (the magnets' seed 4: the
# `limit` retraction 22.66 s recorded, 18.33 s nominal, 22.33 s with the truth's magnets
# and its own +3 % phase resistance). Both forms are in every gap table, and the recovery
# table shows the by-time figure beside the judged one (docs/discrepancy.md).
#
# Which signal follows from where the effect acts. One in the torque (the magnets' ke and
# kt, a shaft torque, a commutation angle) takes more current at the same place: the rms
# phase current, or for a shaft torque the DC current (the power it costs; the phase
# current carries the extension's pulsing too: measured on friction's separating runs,
# seeds 0-3, before it was judged by travel). One in the voltage loop (a hotter winding,
# an inverter's drop) takes the same current for the same torque and lowers the speed
# the bus allows (docs/effects.md's signature table: V_dem, the stroke time and the
# creep's speed): the speed. Measured (the DC current compared as the record has it,
# 10 ms frame means): by travel the winding's DC current shrinks 53-92 % (six-case seeds
# 0-4) and the inverter drop's 2-90 % (its three named seeds: the extension's pulsing in
# it), their speed 87-96 % and 75-93 %; by time their DC current shrinks 84-93 % and
# 86-91 %, so neither's recovery rests on this choice.
EFFECT_SIGNAL = {
    "lock": "phase_current_arms, retraction start",
    "winding_temperature": "speed_rpm, by travel",
    "magnet_temperature": "phase_current_arms, by travel",
    "friction": "idc_a, by travel",
    # The extension's position: the pulsing's braking sets its speed, and the paper's gap
    # for this effect is when the drive turns continuous (docs/discrepancy.md). Its
    # braking current (the signature table's signal) is the pulsing's, whose phase the
    # replay loses: at the true ratio (six-case seed 2) its held-out rmse shrinks 52 %,
    # at 0.05 either side of it 36-38 %; the position 69-84 % over 0.75-0.9.
    "backdrive_efficiency": "position_mm, extension",
    "iron_loss": "idc_a, by travel",
    "inverter_drop": "speed_rpm, by travel",
    "source_resistance": "supply_v",
    "backlash": "rod_gap_mm",
    "hall_offset": "phase_current_arms, by travel",
}


@dataclass
class Result:
    logs: list[str]
    model_in: str
    ident: Identification
    params: dict[str, float]  # the named effect's physical parameters
    params_std: dict[str, float]
    gap: Gap | None
    model_out: str | None
    separating_plan: str | None
    confirmation: dict | None = None
    warnings: list[str] = field(default_factory=list)
    wall_s: float = math.nan

    def as_dict(self) -> dict:
        v = self.ident.verdict
        none = self.ident.fits["none"].score
        return {
            "verdict": v.verdict,
            "effect": v.effect,
            "rivals": v.rivals,
            "reason": v.reason,
            "params": self.params,
            "params_std": self.params_std,
            "candidates": [
                {"name": f.candidate, "score": f.score,
                 "gain_over_none": none - f.score, "k": f.k,
                 "params": physical(f)[0]}
                for f in v.ranked],
            "localisation": [g.as_dict() for g in self.ident.regions[:12]],
            "findings": [f.as_dict() for f in self.ident.findings],
            "remaining": [g.as_dict() for g in v.remaining[:12]],
            "signal": EFFECT_SIGNAL.get(v.effect) if v.effect else None,
            "rmse_before": self.gap.before if self.gap else None,
            "rmse_after": self.gap.after if self.gap else None,
            "gap": self.gap.as_dict() if self.gap else None,
            "confirmation_switching": self.confirmation,
            "model_in": self.model_in,
            "model_out": self.model_out,
            "separating_plan": self.separating_plan,
            "strokes": self.ident.labels,
            "heldout": [self.ident.labels[k] for k in sorted(self.ident.heldout)],
            "logs": self.logs,
            "warnings": self.warnings,
            "timings_s": {**self.ident.timings, "total_s": self.wall_s},
        }


def load_strokes(logs: list[str | Path]) -> tuple[list[RecordedStroke], list[str]]:
    """Every stroke of every log; with several logs the case names get the log's stem (so
    the held-out split and the labels keep them apart)."""
    strokes, warnings = [], []
    for p in logs:
        got, _, warn = recorded_strokes(p)
        if len(logs) > 1:
            got = [dataclasses.replace(s, case=f"{Path(p).stem}:{s.case}") for s in got]
        strokes += got
        warnings += [f"{p}: {w}" for w in warn]
    return strokes, warnings


def run(logs: list[str | Path], *, model: str | Path | None = None,
        out: str | Path | None = None, tolerance: float = 0.03, fidelity: str = "averaged",
        confirm: bool = True) -> Result:
    from sim_targets.ema import load

    t0 = time.perf_counter()
    strokes, warnings = load_strokes(logs)
    prm = load(model)
    ident = identify(strokes, prm, tolerance=tolerance, fidelity=fidelity)
    v = ident.verdict
    out_dir = Path(out) if out is not None else None
    params, std, model_out, the_gap, plan, conf = {}, {}, None, None, None, None
    held = sorted(ident.heldout) or list(range(len(ident.strokes)))
    if v.verdict == "effect":
        params, std = physical(ident.fits[v.effect])
        prm_after = with_fit(prm, ident.fits[v.effect])
        the_gap = gap(ident.strokes, ident.labels, held, ident.replays, prm, prm_after,
                      fidelity)
        if confirm:
            worst = max(held, key=lambda k: ident.blocks[k].n)
            conf = {"stroke": ident.labels[worst],
                    "rmse": confirm_switching(ident.strokes[worst], prm, prm_after)}
        if out_dir is not None:
            note = (f"Written by hil discrepancy from {', '.join(map(str, logs))}:\n"
                    f"the model {prm.source} with the effect {v.effect} switched on at\n"
                    + ", ".join(f"{k} = {x:.6g} +- {std.get(k, math.nan):.2g}"
                                for k, x in params.items()) + f"\n({v.reason}).")
            model_out = str(write_model(prm.source, v.effect, params,
                                        out_dir / f"model_{v.effect}.toml", note))
    elif v.verdict == "ambiguous" and out_dir is not None:
        fitted = {r: with_fit(prm, ident.fits[r]) for r in v.rivals[:2]}
        path, runs = separating_plan(v.rivals, fitted, ident.strokes, out_dir)
        plan = str(path)
    res = Result([str(p) for p in logs], str(prm.source), ident, params, std, the_gap,
                 model_out, plan, conf, warnings)
    res.wall_s = time.perf_counter() - t0
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "summary.json").write_text(json.dumps(res.as_dict(), indent=1,
                                                         default=_jsonable))
        from hil.analysis.discrepancy.figures import write_figures

        write_figures(res, out_dir)
    return res


def _jsonable(x):
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON")


__all__ = ["DiscrepancyError", "Result", "run"]
