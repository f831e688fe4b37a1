"""The discrepancy workflow's balances on the model's own replays: each closes on the
model it is written from, and an effect shows in it with its sign and size."""

from __future__ import annotations

import numpy as np
import pytest

from hil.analysis.records import recorded_strokes


@pytest.fixture(scope="module")
def retraction_rows(nominal_log, prm):
    """The torque balance of the nominal case's retraction replayed by the nominal model
    and by the model with a 600 N lock (travel 4 mm), both corrected by the nominal
    replay's own balance error."""
    from hil.analysis.discrepancy.blocks import stroke_blocks
    from hil.analysis.discrepancy.calibrate import fit_balance_error, model_record
    from hil.analysis.discrepancy.terms import Model, all_rows

    (retract,) = [s for s in recorded_strokes(nominal_log)[0] if s.direction == "retract"]
    m = Model.from_params(prm)

    def rows(p):
        return all_rows(m, [stroke_blocks(model_record(retract, p, "averaged")[0],
                                          m.rms_window_s)])

    nominal = rows(prm)
    err = fit_balance_error(nominal)
    locked = rows(prm.with_values({("effect_lock", "unlock_force_n"): 600.0}))
    return err.correct(nominal)["torque"], err.correct(locked)["torque"]


def test_the_torque_balance_closes_on_the_nominal_model(retraction_rows):
    nominal, _ = retraction_rows
    assert nominal.n > 300  # continuous-CDM motoring blocks of one retraction
    # [N m]: against ~0.15 N m of shaft torque on the plateau (2 ke x ~6 A)
    assert np.sqrt(np.mean(nominal.residual ** 2)) < 0.01


def test_a_lock_shows_in_the_torque_balance_at_the_retraction_start(retraction_rows):
    """The latch needs k_x F / eta more torque over its travel: the record's current
    exceeds the model's need there, by the lock column times the unlock force, and
    nowhere else. Approximate, and low: a block-mean equation over the speed ramp, on the
    ACU's rms meter, which lags the current's rise over the latch's first 0.5 mm (tick
    by tick with the true currents the torque is 75-100 % of k_x F / eta there). The
    force read back is measured 378 N for 600 N on this retraction, 467 N on six-case
    seed 0's two first retractions; the bounds hold the sign and the order."""
    from hil.analysis.discrepancy.terms import lock_column

    _, locked = retraction_rows
    col = lock_column(locked, 4.0)
    near = col > 0.0
    assert near.sum() >= 10
    force = float(col[near] @ locked.residual[near] / (col[near] @ col[near]))
    assert 600.0 * 0.5 < force < 600.0 * 1.2
    assert abs(np.mean(locked.residual[~near])) < 0.002  # [N m]: the rest of the stroke


def test_the_gap_judges_the_extension_and_the_retraction_start_where_they_are(
        nominal_log, prm):
    """gap.WINDOWS: an extension's errors carry an ``extension`` copy of every block
    signal, whole; a retraction's carry its first START_S only as ``retraction start``."""
    from hil.analysis.discrepancy.gap import BLOCK_SIGNALS, BLOCK_TICKS, stroke_errors
    from hil.analysis.replay import replay_stroke

    for s in recorded_strokes(nominal_log)[0]:
        model = replay_stroke(prm, "averaged", s)
        model = {**model, "position_mm": model["position_mm"] + 1.0}  # a known error
        err = stroke_errors(s, model, 0.0)
        ext = {k for k in err if k.endswith(", extension")}
        start = {k for k in err if k.endswith(", retraction start")}
        if s.direction == "extend":
            assert ext == {f"{n}, extension" for n in BLOCK_SIGNALS} and not start
            assert np.array_equal(err["position_mm, extension"], err["position_mm"])
        else:
            assert start and not ext
            n = err["position_mm, retraction start"].size
            assert 0 < n <= round(0.3 / (BLOCK_TICKS * 1e-3)) + 1
        # the error it was given (the replay meets the record to CAN resolution but for
        # the extension, whose pulsing drifts in phase, and at the end stop)
        assert np.median(err["position_mm"]) == pytest.approx(1.0, abs=0.05)


def test_the_gap_by_travel_compares_where_the_rod_is_not_when(nominal_log, prm):
    """gap.TRAVEL_SIGNALS: a model whose stroke lags the record by 0.4 s, with a current
    1 A high, errs by seconds of a moving record against a model at rest when compared by
    time, and by the 1 A alone when compared by travel (its bins of 10 mm of rod travel,
    each trajectory on its own position)."""
    from hil.analysis.discrepancy.gap import stroke_errors
    from hil.analysis.discrepancy.run import EFFECT_SIGNAL
    from hil.analysis.replay import replay_stroke

    lag = 400  # ticks of 1 ms
    compared = set()
    for s in recorded_strokes(nominal_log)[0]:
        model = replay_stroke(prm, "averaged", s)
        late = {k: (np.concatenate([np.repeat(v[:1], lag, axis=0), v[:-lag]])
                    if isinstance(v, np.ndarray) and v.dtype != object else v)
                for k, v in model.items()}
        late["phase_current_arms"] = late["phase_current_arms"] + 1.0
        err = stroke_errors(s, late, 0.0)
        by_travel = err["phase_current_arms, by travel"]
        assert by_travel.size > 15  # 10 mm bins over ~230 mm of travel
        assert np.median(by_travel) == pytest.approx(1.0, abs=0.1)
        assert np.sqrt(np.mean(err["speed_rpm, by travel"] ** 2)) < 100.0  # [rpm]
        assert np.sqrt(np.mean(err["speed_rpm"] ** 2)) > 500.0  # by time: the lag's
        compared |= set(err)
    assert set(EFFECT_SIGNAL.values()) <= compared  # every effect's judged signal is one


def test_the_rod_balance_leaves_out_blocks_where_the_load_cell_feels_nothing(
        nominal_log, prm):
    """terms.FORCE_OPEN_N: where the load cell reads ~0 N (a backlash's gap open, the
    servo pushing through its dead zone) the rod's place in the play is not a function of
    the force, so those blocks are not rod rows; every other block of the stroke is."""
    from hil.analysis.discrepancy.blocks import stroke_blocks
    from hil.analysis.discrepancy.terms import FORCE_OPEN_N, Model, rod_rows

    m = Model.from_params(prm)
    for s in recorded_strokes(nominal_log)[0]:
        b = stroke_blocks(s, m.rms_window_s)
        b.force[5:12] = 0.3  # [N]: seven blocks of an open gap
        rows = rod_rows(m, [b])
        kept = np.isfinite(b.rod_minus_acu) & (b.phase != "end")
        assert rows.n == int((kept & (np.abs(b.force) >= FORCE_OPEN_N)).sum())
        assert rows.n >= int(kept.sum()) - 7 - 5  # the seven, and the few the force crosses 0


def test_a_model_that_stops_short_is_compared_where_it_stalls_not_left_out(
        nominal_log, prm):
    """gap.reached_or_stalled: the bins of travel a model never reaches take its value
    where it stopped (speed ~0), so a stalled model is not judged only where it moved."""
    from hil.analysis.discrepancy.gap import stroke_errors, travel_edges
    from hil.analysis.replay import replay_stroke

    for s in recorded_strokes(nominal_log)[0]:
        model = replay_stroke(prm, "averaged", s)
        x = model["position_mm"]
        half = int(np.argmax(np.abs(x - x[0]) > 0.5 * np.ptp(x)))  # halfway through
        stuck = {**model, "position_mm": np.where(np.arange(x.size) < half, x, x[half]),
                 "speed_rpm": np.where(np.arange(x.size) < half, model["speed_rpm"], 0.0)}
        err = stroke_errors(s, stuck, 0.0)["speed_rpm, by travel"]
        assert err.size == travel_edges(s).size - 1  # every bin of the record compared
        far = err[np.abs(err) > 1000.0]  # [rpm]: the bins past the stall
        assert 0.3 * err.size < far.size < 0.7 * err.size
