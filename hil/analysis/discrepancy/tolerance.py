"""The tolerance floor: what an actuator within its data sheet leaves in each region, once
the nominal parameters are re-calibrated, measured with the full model.

The linear floor of :func:`~.localise.floors` moves each region's mean through the
nuisance columns, one parameter at a time. It misses what the balances' equations do
with a changed actuator: a 2 % higher ``eta_0`` moves the Grounded/CDM pulsing of a 14 V
extension, and its block averages move with it. Measured on synthetic six-case data with
nothing hidden (seed 2): the power balance of that stroke exceeded the model by 4.5 W
(z = 8.5) over a linear floor of 3.8 W, and the workflow said ``unexplained``. The same
region in six replays of the nominal model with random +-3 % errors: up to 4.7 W (rms
3.8 W).

So the workflow replays the recorded strokes (their measured inputs) through
:data:`DRAWS` actuators drawn within the tolerance, treats each replay as a record,
compares it with the nominal model exactly as it compares the real record (the balance
error removed, the nominal re-calibration fitted), and takes per region the larger of
the largest mean and :data:`SPREAD` times the rms mean over the draws. A real record's
region must stand above that to count as structure. The draws come from a fixed random
stream of their own (never the data's seed): the floor is a property of the model and
the plan, not of the unit under test.
"""

from __future__ import annotations

import numpy as np

from hil.analysis.discrepancy.blocks import stroke_blocks
from hil.analysis.discrepancy.calibrate import BalanceError, model_records
from hil.analysis.discrepancy.candidates import CANDIDATES
from hil.analysis.discrepancy.fit import Fitter
from hil.analysis.discrepancy.localise import regions
from hil.analysis.discrepancy.terms import Model, all_rows
from sim_targets.ema.tolerance import draw

DRAWS = 6  # actuators drawn within the tolerance (one replay of every stroke each)
SPREAD = 2.0  # the rms over the draws, times this: ~95 % of a normal spread
STREAM = b"discrepancy tolerance floor"


def tolerance_floor(strokes, prm, fidelity: str, m: Model, err: BalanceError,
                    fitter: Fitter, labels: list[str], tolerance: float,
                    draws: int = DRAWS, balances=None) -> dict[tuple[str, str], float]:
    """(balance, region) -> the mean disagreement there that +-``tolerance`` on the
    actuator's parameters leaves after re-calibration [the balance's unit]. ``fitter``:
    the record's (its held-out split, noise levels and effective fractions are used,
    so that the draws are judged as the record is); ``err`` and ``balances`` (rows ->
    rows, the equations with an effect's terms in them): as the record is compared."""
    means: dict[tuple[str, str], list[float]] = {}
    for k in range(draws):
        values, _ = draw(prm.values, 100.0 * tolerance, k, STREAM)
        actuator = prm.with_values(values)
        pseudo = [ms for ms, _ in model_records(strokes, actuator, fidelity)]
        blocks = [stroke_blocks(s, m.rms_window_s) for s in pseudo]
        if any(b is None for b in blocks):  # a replay too short to block: no floor from it
            continue
        rows = all_rows(m, blocks)
        again = Fitter(err.correct(balances(rows) if balances else rows), tolerance,
                       fitter.heldout)
        again.sigma = {b: fitter.sigma.get(b, s) for b, s in again.sigma.items()}
        again.eff = {b: fitter.eff.get(b, e) for b, e in again.eff.items()}
        none = again.fit(CANDIDATES["none"])
        for g in regions(again.rows, again.residuals(none, CANDIDATES["none"]), again.sigma,
                         again.eff, labels):
            means.setdefault((g.balance, g.name), []).append(g.mean)
    return {key: max(float(np.max(np.abs(v))), SPREAD * float(np.sqrt(np.mean(np.square(v)))))
            for key, v in means.items()}
