"""The balances' own error, measured on the nominal model: what remains when the model is
its own record.

The balances of :mod:`.terms` are the model's equations written for block averages, with
simplifications (the pair current from the rms meter, the commutation drop of an ideal
six-step drive, the efficiency law applied to block means). Their error is small but
systematic, and it would read as a small effect. So the workflow replays every recorded
stroke through the nominal model (open loop, the recorded force and bus voltage as
inputs: :func:`hil.analysis.replay.replay_stroke`), turns the model's outputs into a record
of the same form, and fits each balance's residual on that model record with a few smooth
terms of its operating point. That fit, evaluated at the real record's operating points,
is subtracted from the real residual: the workflow compares the record with the nominal
model *in the balances' own representation*, and only differences between the two
remain.

The replay is also the "before" of the gap-shrink comparison and the source of the
signal-level localisation, so it is run once and kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from hil.analysis.discrepancy.blocks import BLOCK_TICKS, RPM
from hil.analysis.discrepancy.terms import Rows
from hil.analysis.records import RecordedStroke
from hil.analysis.replay import power_frame_ticks, replay_stroke

# Smooth functions of the operating point the balance error is fitted with, per balance.
BASIS = {
    "power": ("one", "w", "w2", "s2", "ws2", "f", "wf", "start"),
    "power_pulsing": ("one", "w", "w2", "s2", "ws2", "f", "wf", "start"),
    "voltage": ("one", "w", "i", "wi", "i2", "a"),
    "torque": ("one", "w", "i", "wi", "i2", "a", "start"),
    "supply": ("one",),
    "rod": ("one", "f"),
}


# The first 0.8 s of a stroke in bins [s from the move command], per direction: the
# block-mean power equation's error after the ramp is a transient of its own (measured on
# the nominal model's replay of six-case retractions: +6 W at 4-6 mm from the extended
# end, 0.15-0.2 s in, where the speed loop settles), no smooth function of the operating
# point. On the model's own replay it is no effect: fitted there, it never takes one
# from the record (the lock's latch is in the record only).
START_BINS = (0.0, 0.1, 0.2, 0.3, 0.45, 0.6, 0.8)


def _start_columns(rows: Rows) -> list[np.ndarray]:
    d = rows.features.get("direction", np.zeros(rows.n))
    return [((d == sign) & (rows.t >= lo) & (rows.t < hi)).astype(float)
            for sign in (1.0, -1.0) for lo, hi in zip(START_BINS[:-1], START_BINS[1:],
                                                       strict=True)]


def _basis(rows: Rows, balance: str) -> np.ndarray:
    f = rows.features
    w = f.get("speed_rpm", np.zeros(rows.n)) * RPM / 500.0  # scaled ~1 at 4800 rpm
    i = f.get("current_a", np.zeros(rows.n)) / 10.0
    frc = f.get("force_n", np.zeros(rows.n)) / 1000.0
    acc = f.get("accel", np.zeros(rows.n)) / 5000.0  # ~1 on the ramp (0 -> 5000 rpm in 0.1 s)
    cols = {"one": np.ones(rows.n), "w": w, "w2": w * w, "s2": i * i, "ws2": w * i * i,
            "f": frc, "wf": w * frc, "i": i, "wi": w * i, "i2": i * i, "a": acc}
    out = [cols[n] for n in BASIS[balance] if n != "start"]
    if "start" in BASIS[balance]:
        out += _start_columns(rows)
    return np.column_stack(out)


@dataclass
class BalanceError:
    """Per balance, the coefficients of its error on the nominal model (over the basis)."""

    coefficients: dict[str, np.ndarray]
    # rms of what the fit leaves on the model record [balance unit]: how well the balance
    # itself represents the model, below which no disagreement can be trusted
    spread: dict[str, float] = field(default_factory=dict)

    def predict(self, rows: Rows) -> np.ndarray:
        c = self.coefficients.get(rows.balance)
        if c is None or rows.n == 0:
            return np.zeros(rows.n)
        return _basis(rows, rows.balance) @ c

    def correct(self, rows: dict[str, Rows]) -> dict[str, Rows]:
        return {k: replace(r, residual=r.residual - self.predict(r)) for k, r in rows.items()}


def fit_balance_error(model_rows: dict[str, Rows]) -> BalanceError:
    out, spread = {}, {}
    for name, r in model_rows.items():
        if r.n < 20:
            continue
        x = _basis(r, name)
        coef, *_ = np.linalg.lstsq(x, r.residual, rcond=None)
        out[name] = coef
        spread[name] = float(np.sqrt(np.mean((r.residual - x @ coef) ** 2)))
    return BalanceError(out, spread)


def model_record(s: RecordedStroke, prm, fidelity: str
                 ) -> tuple[RecordedStroke, dict[str, np.ndarray]]:
    """The model's replay of a recorded stroke, as a record of the same form (its ACU's
    measurements; the DC current and bus voltage averaged over each power frame, as the
    ACU reports them; the model's LVDT, :func:`~hil.analysis.replay.replay_stroke`).
    Returns (that record, the raw replay)."""
    m = replay_stroke(prm, fidelity, s)
    rec = dict(s.rec)
    for k in ("position_mm", "speed_rpm", "phase_current_arms", "v_dem_v", "speed_demand_rpm",
              "phase_current_a", "rod_position_mm"):
        rec[k] = m[k]
    frames = power_frame_ticks(s)
    rec["idc_a"] = frame_held(m["idc_a"], frames)
    rec["vdc_v"] = frame_held(m["vdc_v"], frames)
    return replace(s, rec=rec, drive=m["drive_mode"]), m


def model_records(strokes: list[RecordedStroke], prm, fidelity: str
                  ) -> list[tuple[RecordedStroke, dict[str, np.ndarray]]]:
    """:func:`model_record` of every stroke, in order. (Not in threads: the kernel keeps
    the GIL. Its ``nogil`` was removed when three real-time tests failed on a slow host;
    the cause was the tests' real clock, not the kernel (tests/fake_time.py), and the
    threads were not brought back, nor measured again.)"""
    return [model_record(s, prm, fidelity) for s in strokes]


def frame_held(values: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """``values`` as a frame at each of ``frames`` reports them: the mean over the
    ``BLOCK_TICKS`` ticks before it, held until the next frame."""
    out = values.copy()
    if frames.size == 0:
        return out
    csum = np.concatenate([[0.0], np.cumsum(values)])
    ends = np.asarray(frames, dtype=np.int64) + 1
    means = (csum[ends] - csum[np.maximum(ends - BLOCK_TICKS, 0)]) \
        / np.maximum(1, np.minimum(BLOCK_TICKS, ends))
    idx = np.searchsorted(frames, np.arange(values.size), side="right") - 1
    ok = idx >= 0
    out[ok] = means[idx[ok]]
    return out
