"""The identification core: residuals -> localise -> fit -> judge, on recorded strokes.

:func:`identify` works on :class:`~hil.analysis.records.RecordedStroke` arrays and a
parameter set, so data from another rig can be analysed without our log files (build the
strokes from your arrays). :func:`hil.analysis.discrepancy.run` wraps it for run logs and
adds the model file, the re-simulation and the report.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field, replace

import numpy as np

from hil.analysis.discrepancy.blocks import StrokeBlocks, stroke_blocks
from hil.analysis.discrepancy.calibrate import BalanceError, fit_balance_error, model_records
from hil.analysis.discrepancy.candidates import CANDIDATES, with_fit
from hil.analysis.discrepancy.findings import Finding, findings
from hil.analysis.discrepancy.fit import GRID_COLUMNS, Fit, Fitter
from hil.analysis.discrepancy.localise import Region, floors, regions, structure
from hil.analysis.discrepancy.terms import Model, Rows, all_rows
from hil.analysis.discrepancy.tolerance import tolerance_floor
from hil.analysis.discrepancy.verdict import (
    EFFECT_MARGIN,
    SHARE_STRUCTURE,
    Z_STRUCTURE,
    Verdict,
    explained,
    judge,
)
from hil.analysis.records import RecordedStroke

# How many of the leading candidates are judged on their own replayed models when their
# first-order terms leave the record unexplained (each costs a replay of every stroke,
# and six more when structure stands above the linear floors).
OWN_MODEL_MAX = 3
# Gauss-Newton steps on the named effect's own replayed model, until a step moves no
# coefficient by more than GN_TOL of it: they refine its magnitude, never the verdict.
# First-order terms left a hidden backdrive ratio of 0.8 at 0.83-0.92 (six-case seeds
# 0-4: magnitude -6 to -41 %): they see only part of what the ratio does to the
# extension's pulsing. Judging every candidate on its stepped model instead moved the
# scores of the look-alikes apart by noise: friction and an iron loss, ambiguous on
# six-case seed 0 (friction 17 ahead), became iron_loss by 164, a wrong name.
GN_STEPS = 3
GN_TOL = 0.05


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


def balance_error(strokes: list[RecordedStroke], prm, fidelity: str, m: Model,
                  balances=None
                  ) -> tuple[BalanceError, list[dict[str, np.ndarray]], dict[str, Rows]]:
    """The balances' own error (in the equations of ``m``, or of ``balances(rows)``: the
    rows of those equations with an effect's terms in them) on the replay of ``strokes``
    by the model ``prm``; also the raw replays and the replay's rows with that error
    removed (what the equations leave on exact data)."""
    replays, model_blocks = [], []
    for ms, raw in model_records(strokes, prm, fidelity):
        replays.append(raw)
        model_blocks.append(stroke_blocks(ms, m.rms_window_s))
    # (a replay too short for blocks would shift the per-stroke regions of the floor by
    # one stroke: only the record's strokes with blocks are replayed, so it does not occur)
    own = all_rows(m, [b for b in model_blocks if b is not None])
    if balances is not None:
        own = balances(own)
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


def steppable(cand) -> bool:
    """Its terms' coefficients are physical values that a step can move: every candidate
    but one whose term is a replayed column per grid value (the Hall offset's scale)."""
    return not any(GRID_COLUMNS.get(t, ("",))[0].endswith(":replayed") for t in cand.terms)


def own_model_steps(best: Fit, strokes, blocks, prm, m: Model, fidelity: str,
                    fitter: Fitter, steps: int = 1, step_grid: bool = False):
    """Gauss-Newton on ``best``'s own replayed model: replay the model with the effect at
    its coefficients, refit the effect's terms on top of what that replay leaves, step
    them (within their bounds), and again until no coefficient moves by more than
    :data:`GN_TOL` of it or ``steps`` replays are done. A grid candidate is stepped only
    with ``step_grid`` (and if :func:`steppable`), at its chosen grid value (the lock's
    force at its travel). Updates ``best.coefficients`` in place; returns the last
    replay's model, balances, balance error, floors, fitter and refit."""
    cand = CANDIDATES[best.candidate]
    stepping = steppable(cand) and (step_grid or not cand.grid)
    if stepping and cand.grid:  # the refit at the chosen value, not a new grid search
        cand = replace(cand, grid={k: (v,) for k, v in best.grid.items()})
    for _ in range(steps if stepping else 1):
        prm_best = with_fit(prm, best)
        at = dict(best.coefficients)  # the replayed model's values (best's move below)

        def balances(rows: dict[str, Rows], at=at) -> dict[str, Rows]:
            # The balances with the effect's terms in them, at its fitted values: their
            # error on the effect's replay is then only the equations' (the smooth basis
            # need not carry the effect: a backdrive ratio acts on aiding blocks only).
            fitted = replace(best, coefficients=at)
            return {b: replace(r, residual=r.residual - fitter.effect_part(fitted, cand, r))
                    for b, r in rows.items()}

        err, _, own = balance_error(strokes, prm_best, fidelity, m, balances)
        again = Fitter(err.correct(balances(all_rows(m, blocks))), fitter.tolerance,
                       fitter.heldout)
        again.sigma, again.eff = fitter.sigma, fitter.eff  # the same noise as every one
        refit = again.fit(cand)
        if not stepping:  # the Hall offset's terms are per grid value: no step to add
            break
        moved = False
        for t, lo, hi in zip(cand.terms, cand.lower, cand.upper, strict=True):
            old = at.get(t, 0.0)
            new = best.coefficients[t] = min(max(old + refit.coefficients.get(t, 0.0), lo),
                                             hi)
            moved |= abs(new - old) > GN_TOL * max(abs(new), abs(old))
        if not moved:
            break
    return prm_best, balances, err, own, again, refit


def neighbours(cand, grid: dict[str, float]) -> list[dict[str, float]]:
    """The grid points next to ``grid`` on ``cand``'s grid, one parameter at a time."""
    out = []
    for k, v in grid.items():
        values = sorted(cand.grid[k])
        i = values.index(v)
        out += [{**grid, k: values[j]} for j in (i - 1, i + 1) if 0 <= j < len(values)]
    return out


def on_own_model(best: Fit, none: Fit, strokes, blocks, prm, m: Model, fidelity: str,
                 fitter: Fitter, labels: list[str]) -> list[Region]:
    """Judge ``best`` on its own model: the record compared with the model that has the
    effect on at its fitted values, replayed (the linear terms are only the effect's first
    order: a lower backdrive efficiency also moves the extension's pulsing, a 70 K hotter
    winding its braking currents). The balances' error is re-measured on that replay,
    the nominal re-calibration and the effect's own terms refitted on top (what the
    smooth error basis cannot carry of the effect, such as the backlash's step in the
    LVDT where the load changes sign, is the effect's, not structure left over).

    Updates ``best`` in place: ``score_own`` and ``explained_own`` (the held-out score,
    and the share of the nominal model's held-out disagreement, where the effect acts,
    that this comparison removes) and, for an effect without a grid parameter, its
    coefficients by the refit's step (one Gauss-Newton step on the replayed model; the
    winner's magnitude is refined further once it is named, :func:`own_model_steps`).
    Returns the regions that still stand out, over that model's own floors: its
    balances' error and its tolerance floor (an actuator with the effect varies around
    it, not around the nominal one: a 70 K hotter winding makes the pulsing's braking
    power twice as sensitive to +-3 % of the others, measured on six-case seed 1 before
    the balances carried the effect's terms: 12.6 W of floor against 5.5 W)."""
    cand = CANDIDATES[best.candidate]
    steps = functools.partial(own_model_steps, strokes=strokes, blocks=blocks, prm=prm, m=m,
                              fidelity=fidelity, fitter=fitter)
    prm_best, balances, err, own, again, refit = steps(best)
    if cand.grid and not steppable(cand):
        # A grid value no step can move (the Hall offset's): its neighbours on the grid
        # judged on their own models too, the best of them kept. The first-order terms
        # chose 35 degrees for a true 30 on six-case seed 4, whose own model then left
        # the torque balance standing out at high speed.
        for alt in neighbours(cand, best.grid):
            tried = steps(replace(best, grid=alt, coefficients=dict(best.coefficients)))
            if tried[-1].score_heldout < refit.score_heldout:
                best.grid = alt
                prm_best, balances, err, own, again, refit = tried
    best.score_own = refit.score_heldout
    best.explained_own = explained(replace(refit, support=best.support), none)
    regs = regions(again.rows, again.residuals(refit, cand), again.sigma, again.eff, labels)
    return standing_out(regs, floors(again.rows, labels, fitter.tolerance, own),
                        lambda: tolerance_floor(strokes, prm_best, fidelity, m, err, again,
                                                labels, fitter.tolerance, balances=balances))


def standing_out(regs: list[Region], linear: dict[tuple[str, str], float], tolerance_of
                 ) -> list[Region]:
    """The regions of ``regs`` that stand out above the ``linear`` floors and, if any
    does, above the tolerance floor too (``tolerance_of()``: six replays of every
    stroke, so only measured when it can change the answer)."""
    left = structure(regs, Z_STRUCTURE, SHARE_STRUCTURE, linear)
    return structure(left, Z_STRUCTURE, SHARE_STRUCTURE, tolerance_of()) if left else left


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
    # tolerance moves linearly, and what an actuator within it leaves (replayed, once).
    linear = floors(fitter.rows, labels, tolerance, own)
    tolerance_of = functools.cache(lambda: tolerance_floor(strokes, prm, fidelity, m, err,
                                                           fitter, labels, tolerance))

    remaining: dict[str, list[Region]] = {}
    all_regions: list[Region] = []
    for n, f in fits.items():
        regs = regions(fitter.rows, fitter.residuals(f, CANDIDATES[n]), fitter.sigma,
                       fitter.eff, labels)
        if n == "none":
            all_regions = regs
        remaining[n] = standing_out(regs, linear, tolerance_of)
    t_floor = time.perf_counter()
    found = findings(strokes, replays)
    one_ambient = len({s.ambient_c for s in strokes}) == 1
    verdict = judge(fits, remaining, found, one_ambient=one_ambient)
    if verdict.verdict == "unexplained":
        # The leading candidates by score, judged on their own models (on_own_model):
        # their first-order terms did not account for the record; their models may.
        for f in [f for f in verdict.ranked if f.candidate != "none"
                  and fits["none"].score - f.score >= EFFECT_MARGIN][:OWN_MODEL_MAX]:
            remaining[f.candidate] = on_own_model(f, fits["none"], strokes, blocks, prm, m,
                                                  fidelity, fitter, labels)
        verdict = judge(fits, remaining, found, one_ambient=one_ambient)
    win = fits.get(verdict.effect) if verdict.verdict == "effect" else None
    if win is not None and steppable(CANDIDATES[win.candidate]):
        # Named: its magnitude refined on its own model (a hidden backdrive ratio of 0.8
        # read 0.92 on its first-order terms, six-case seed 0; 0.81 refined). The lock's
        # force too: the ACU's rms meter lags the current's rise, the replay's as the
        # record's, so the own model sees the force the first-order terms read low.
        own_model_steps(win, strokes, blocks, prm, m, fidelity, fitter, GN_STEPS,
                        step_grid=True)
    t3 = time.perf_counter()
    return Identification(verdict, fits, all_regions, strokes, blocks, held, replays,
                          fitter.rows, err, found,
                          {"balances_s": t1 - t0, "nominal_replay_s": t2 - t1,
                           "fit_s": t_fit - t2, "structure_s": t_floor - t_fit,
                           "own_models_s": t3 - t_floor})
