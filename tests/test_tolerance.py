"""The tolerance floor of the discrepancy workflow: what an actuator within its data
sheet (+-3 % on the parameters hil synth perturbs) leaves in each region of the balances,
measured by replaying the record's strokes through drawn actuators."""

from __future__ import annotations

import numpy as np

from hil.analysis.discrepancy.tolerance import STREAM, tolerance_floor
from hil.bench.synth import PERTURBED, draw_errors
from sim_targets.ema.tolerance import TOLERANCED, draw


def test_the_workflow_draws_its_own_actuators_never_the_datas(prm):
    """The floor's draws come from a stream of their own: with the data's seed they are
    not the synthetic truth's errors (the workflow must not know them)."""
    assert PERTURBED is TOLERANCED
    for seed in range(5):
        truth, _ = draw_errors(prm, 3.0, seed)
        mine, _ = draw(prm, 3.0, seed, STREAM)
        assert set(mine) == set(truth)
        assert all(mine[k] != truth[k] for k in truth)
        assert all(abs(mine[k] / prm[k] - 1.0) <= 0.03 + 1e-12 for k in mine)


def test_the_floor_is_what_drawn_actuators_leave_after_recalibration(nominal_log, prm):
    from hil.analysis.discrepancy.blocks import stroke_blocks
    from hil.analysis.discrepancy.candidates import CANDIDATES
    from hil.analysis.discrepancy.fit import Fitter
    from hil.analysis.discrepancy.localise import regions
    from hil.analysis.discrepancy.terms import Model, all_rows
    from hil.analysis.discrepancy.workflow import balance_error, split
    from hil.analysis.records import recorded_strokes

    strokes = recorded_strokes(nominal_log)[0]
    m = Model.from_params(prm)
    blocks = [stroke_blocks(s, m.rms_window_s) for s in strokes]
    labels = [b.label for b in blocks]
    err, _, _ = balance_error(strokes, prm, "averaged", m)
    fitter = Fitter(err.correct(all_rows(m, blocks)), 0.03, split(blocks), floor=err.spread)
    floor = tolerance_floor(strokes, prm, "averaged", m, err, fitter, labels, 0.03, draws=3)
    # every region the record has gets a floor; the tolerance moves the power balance
    none = fitter.fit(CANDIDATES["none"])
    regs = regions(fitter.rows, fitter.residuals(none, CANDIDATES["none"]), fitter.sigma,
                   fitter.eff, labels)
    assert {(g.balance, g.name) for g in regs} <= set(floor)
    assert all(np.isfinite(v) and v >= 0.0 for v in floor.values())
    assert floor["power", "extension"] > 0.05  # [W]: +-3 % of ~100 W of losses, re-fitted
    # a tighter data sheet, a lower floor: the same draws at a third of the tolerance
    # (not a third of the floor: the floor also holds what the balances' equations leave
    # on any replay, measured here 0.77 W at 1 % against 1.16 W at 3 %)
    tight = tolerance_floor(strokes, prm, "averaged", m, err, fitter, labels, 0.01, draws=3)
    assert tight["power", "extension"] < 0.8 * floor["power", "extension"]
