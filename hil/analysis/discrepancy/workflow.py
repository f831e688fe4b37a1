"""The identification core: residuals -> localise -> fit -> judge, on recorded strokes.

:func:`identify` works on :class:`~hil.analysis.records.RecordedStroke` arrays and a
parameter set, so data from another rig can be analysed without our log files (build the
strokes from your arrays). :func:`hil.analysis.discrepancy.run` wraps it for run logs and
adds the model file, the re-simulation and the report.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from hil.analysis.discrepancy.blocks import StrokeBlocks, stroke_blocks
from hil.analysis.discrepancy.calibrate import BalanceError, fit_balance_error, model_record
from hil.analysis.discrepancy.candidates import CANDIDATES, with_fit
from hil.analysis.discrepancy.findings import Finding, findings
from hil.analysis.discrepancy.fit import GRID_COLUMNS, Fit, Fitter
from hil.analysis.discrepancy.localise import Region, floors, regions, structure
from hil.analysis.discrepancy.terms import Model, Rows, all_rows
from hil.analysis.discrepancy.tolerance import combined, tolerance_floor
from hil.analysis.discrepancy.verdict import (
    SHARE_STRUCTURE,
    Z_STRUCTURE,
    Verdict,
    close_rivals,
    judge,
    passes_gain,
)
from hil.analysis.records import RecordedStroke


class DiscrepancyError(ValueError):
    """The data cannot be analysed (no usable stroke, a needed signal missing)."""


@dataclass
class Identification:
    verdict: Verdict
    fits: dict[str, Fit]
    regions: list[Region]  # the nominal model's disagreement, most significant first
    strokes: list[RecordedStroke]
    blocks: list[StrokeBlocks]
    heldout: set[int]
    replays: list[dict[str, np.ndarray]]  # the nominal model's replay of every stroke
    rows: dict[str, Rows] = field(default_factory=dict)
    balance_error: BalanceError | None = None
    findings: list[Finding] = field(default_factory=list)  # the paper's two gaps
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def labels(self) -> list[str]:
        return [b.label for b in self.blocks]


def split(blocks: list[StrokeBlocks]) -> set[int]:
    """Held-out strokes: every other case in the order the record has them (so both
    directions and every load factor of a six-case plan are on both sides); with a
    single case, every other stroke; with a single stroke, none (then the training score
    is the judgement)."""
    cases: list[str] = []
    for b in blocks:
        if b.case not in cases:
            cases.append(b.case)
    if len(cases) > 1:
        return {k for k, b in enumerate(blocks) if cases.index(b.case) % 2 == 1}
    return {k for k in range(len(blocks)) if k % 2 == 1} if len(blocks) > 1 else set()


NEEDED = ("speed_rpm", "phase_current_arms", "idc_a", "vdc_v", "v_dem_v", "force_n",
          "position_mm", "speed_demand_rpm")


def check_strokes(strokes: list[RecordedStroke]) -> None:
    if not strokes:
        raise DiscrepancyError("no stroke to analyse")
    for s in strokes:
        missing = [f for f in NEEDED if f not in s.rec or not np.isfinite(s.rec[f]).any()]
        if missing:
            raise DiscrepancyError(
                f"{s.case} {s.direction}: the record lacks {', '.join(missing)}; the "
                "balances need the ACU's speed, rms current, DC bus voltage and current, "
                "V_dem and speed demand, and the load-cell force")


def balance_error(strokes: list[RecordedStroke], prm, fidelity: str, m: Model
                  ) -> tuple[BalanceError, list[dict[str, np.ndarray]], dict[str, Rows]]:
    """The balances' own error (in the equations of ``m``) on the replay of ``strokes``
    by the model ``prm``; also the raw replays and the replay's rows with that error
    removed (what the equations leave on exact data)."""
    replays, model_blocks = [], []
    for s in strokes:
        ms, raw = model_record(s, prm, fidelity)
        replays.append(raw)
        model_blocks.append(stroke_blocks(ms, m.rms_window_s))
    # (a replay too short for blocks would shift the per-stroke regions of the floor by
    # one stroke: only the record's strokes with blocks are replayed, so it does not occur)
    own = all_rows(m, [b for b in model_blocks if b is not None])
    err = fit_balance_error(own)
    return err, replays, err.correct(own)


def add_replayed_terms(rows: dict[str, Rows], strokes, blocks, prm, m: Model, fidelity: str,
                       base: BalanceError, names: tuple[str, ...]) -> None:
    """The columns of the terms that have no closed form (the Hall offset), into ``rows``:
    per grid value, the nominal model with the effect at that value is replayed on every
    stroke, the balances' error on that replay fitted (as for the nominal model's own,
    ``base``), and the difference of the two, evaluated at the record's operating points,
    is the column (the change of each balance per unit of the term's scale)."""
    from sim_targets.ema.effects import EFFECTS

    for name in names:
        cand = CANDIDATES[name]
        if not any(t in GRID_COLUMNS and GRID_COLUMNS[t][0].endswith(":replayed")
                   for t in cand.terms):
            continue
        ((key, values),) = cand.grid.items()
        (term,) = cand.terms
        section = EFFECTS[name].section
        for r in rows.values():
            r.columns[f"{name}:replayed"] = np.ones(r.n)
        for v in values:
            err, _, _ = balance_error(strokes, prm.with_values({(section, key): v}), fidelity, m)
            for r in rows.values():
                r.columns[f"{term}@{v:g}"] = err.predict(r) - base.predict(r)


def _structure_on(best: Fit, strokes, blocks, prm, m: Model, fidelity: str, fitter: Fitter,
                  labels: list[str]) -> list[Region]:
    """The regions that still stand out when the record is compared with the model that
    has ``best``'s effect on at its fitted values (nominal re-calibration refitted), over
    that model's own floors: its balances' error and its tolerance floor (an actuator
    with the effect varies around it, not around the nominal one: a 70 K hotter winding
    makes the pulsing's braking power twice as sensitive to +-3 % of the others,
    measured on six-case seed 1: 12.6 W of floor against 5.5 W)."""
    prm_best = with_fit(prm, best)
    err, _, own = balance_error(strokes, prm_best, fidelity, m)
    again = Fitter(err.correct(all_rows(m, blocks)), fitter.tolerance, fitter.heldout)
    again.sigma, again.eff = fitter.sigma, fitter.eff  # the same noise as every candidate
    # The effect's own terms are refitted too (on top of its replayed model): what the
    # balances' smooth error basis cannot carry of it (the backlash's step in the LVDT
    # at the load's sign change) is the effect's, not structure left over.
    cand = CANDIDATES[best.candidate]
    refit = again.fit(cand)
    regs = regions(again.rows, again.residuals(refit, cand), again.sigma, again.eff, labels)
    tol = tolerance_floor(strokes, prm_best, fidelity, m, err, again, labels,
                          fitter.tolerance)
    return structure(regs, Z_STRUCTURE, SHARE_STRUCTURE,
                     combined(floors(again.rows, labels, fitter.tolerance, own), tol))


def identify(strokes: list[RecordedStroke], prm, *, tolerance: float = 0.03,
             fidelity: str = "averaged", heldout: set[int] | None = None,
             candidates: tuple[str, ...] | None = None) -> Identification:
    """Residuals of the nominal model ``prm`` on the strokes, where they disagree, every
    candidate fitted and judged on held-out strokes, and the verdict.

    ``tolerance``: how far (relative) the nominal parameters may be re-calibrated before
    a disagreement counts as an effect (a data sheet's +-3 % by default).
    """
    check_strokes(strokes)
    t0 = time.perf_counter()
    m = Model.from_params(prm)
    pairs = [(s, stroke_blocks(s, m.rms_window_s)) for s in strokes]
    pairs = [(s, b) for s, b in pairs if b is not None]
    if not pairs:
        raise DiscrepancyError("every stroke is too short to analyse (under 20 ms)")
    strokes = [s for s, _ in pairs]
    blocks = [b for _, b in pairs]
    rows = all_rows(m, blocks)
    t1 = time.perf_counter()
    # The balances' own error, on the nominal model's replay of the same strokes.
    err, replays, own = balance_error(strokes, prm, fidelity, m)
    rows = err.correct(rows)
    t2 = time.perf_counter()
    held = split(blocks) if heldout is None else set(heldout)
    names = candidates or tuple(CANDIDATES)
    if "none" not in names:
        names = ("none", *names)
    add_replayed_terms(rows, strokes, blocks, prm, m, fidelity, err, names)
    fitter = Fitter(rows, tolerance, held, floor=err.spread)
    fits = {n: fitter.fit(CANDIDATES[n]) for n in names}
    labels = [b.label for b in blocks]
    t_fit = time.perf_counter()
    # Structure must stand above what the equations leave on the model, what the
    # tolerance moves linearly, and what an actuator within it leaves (replayed).
    floor = combined(floors(fitter.rows, labels, tolerance, own),
                     tolerance_floor(strokes, prm, fidelity, m, err, fitter, labels, tolerance))
    t_floor = time.perf_counter()
    remaining: dict[str, list[Region]] = {}
    all_regions: list[Region] = []
    for n, f in fits.items():
        res = fitter.residuals(f, CANDIDATES[n])
        regs = regions(fitter.rows, res, fitter.sigma, fitter.eff, labels)
        if n == "none":
            all_regions = regs
        remaining[n] = structure(regs, Z_STRUCTURE, SHARE_STRUCTURE, floor)
    verdict = judge(fits, remaining)
    best = next((f for f in verdict.ranked if f.candidate != "none"), None)
    if verdict.verdict == "unexplained" and best is not None and remaining[best.candidate] \
            and passes_gain(best, fits["none"]):
        # The structure test of a winner, on its own model: the linear terms are the
        # effect's first order, and a large effect (a 70 K hotter winding) also changes
        # what the balances' simplifications leave (the pulsing's braking currents). So
        # the model with the effect on at its fitted values is replayed, the balances'
        # own error re-measured on it, and only the nominal re-calibration refitted.
        remaining[best.candidate] = _structure_on(best, strokes, blocks, prm, m, fidelity,
                                                  fitter, labels)
        # The close rivals on their own models too, when the best still leaves structure
        # there: a rival that leaves none splits the evidence (ambiguous, verdict.py).
        for f in close_rivals(best, fits) if remaining[best.candidate] else []:
            if remaining[f.candidate]:
                remaining[f.candidate] = _structure_on(f, strokes, blocks, prm, m, fidelity,
                                                       fitter, labels)
        verdict = judge(fits, remaining)
    t3 = time.perf_counter()
    return Identification(verdict, fits, all_regions, strokes, blocks, held, replays,
                          fitter.rows, err, findings(strokes, replays),
                          {"balances_s": t1 - t0, "nominal_replay_s": t2 - t1,
                           "fit_s": t_fit - t2, "tolerance_floor_s": t_floor - t_fit,
                           "structure_s": t3 - t_floor})
