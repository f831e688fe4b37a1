"""The gap before and after: the record against the nominal model and against the model
with the named effect, per signal and stroke, on the held-out strokes.

Both models are replayed open loop with the record's inputs (the load-cell force and the
bus voltage: :func:`hil.analysis.replay.replay_stroke`). The comparison is on **50 ms
block means**: the extension's Grounded/CDM pulsing is a limit cycle whose phase an
open-loop replay loses after ~2 s (issue 13), and tick-by-tick errors of an out-of-phase
limit cycle would swamp any effect; a 50 ms mean holds several of its periods and keeps
what the cycle averages to. The DC current is sampled and held on the ACU's 10 ms power
frames as the record is.

One signal is not an output of the replay: the supply's own voltage readback. The replay
takes the ACU's bus voltage as its input, so the supply reading it predicts is that bus
voltage plus the drop of the harness between them (``[effect_source_resistance]``: zero in
the nominal model) at the model's DC current.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil.analysis.discrepancy.blocks import START_S
from hil.analysis.records import RecordedStroke
from hil.analysis.replay import frame_mean, held, power_frame_ticks, replay_stroke

BLOCK_TICKS = 50  # 50 ms at the 1 kHz record
# A local effect is judged where it acts, not diluted over a 7 s stroke: window -> (the
# strokes it is in, its end from the move command [s]). The retraction's start is the
# lock's travel (seed 000 section 5: "the model does not simulate the lock device"); the
# extension is where the load drives the motor (the six-case plan's tensile load), so
# where the backdrive efficiency acts: pooled with the retractions, what it moves is lost
# among their errors (a hidden ratio of 0.8, six-case seed 1: the extensions' position
# 0.37 -> 0.06 mm rms with the effect fitted; all strokes pooled, 1.14 -> 1.12 mm).
WINDOWS = {"retraction start": ("retract", START_S), "extension": ("extend", math.inf)}

SIGNALS = {  # signal -> unit
    "position_mm": "mm",
    "speed_rpm": "rpm",
    "phase_current_arms": "A",
    "idc_a": "A",
    "supply_v": "V",
    "rod_gap_mm": "mm",  # the LVDT over the ACU's position (the load cell's give, backlash)
}
BLOCK_SIGNALS = ("position_mm", "speed_rpm", "phase_current_arms", "idc_a", "rod_gap_mm")
# The same signals by rod travel rather than by time: means over 10 mm bins of the
# position, each trajectory binned on its own position. A stroke whose duration the model
# misses by seconds (a bus-saturated retraction near stall, where +-3 % of a parameter
# the workflow does not fit moves it by 20 %) compares, by time, a moving record with a
# model that has stopped; by travel it compares the current and speed each needs at the
# same place of the stroke. 10 mm: the extension's Grounded/CDM pulsing, whose phase the
# replay loses, has a period of 40 ms median (80 ms p90) at Nz 2 and 14 V, 1.4 mm of
# travel (2.4 mm p90): a bin holds ~7 of them (a 50 ms block of time holds one; measured
# on a separating run of six-case friction seed 2). At 32.2 V it pulses for 2 % of the
# move. The end bins (the first and last TRAVEL_EDGE_MM of travel) are left out: they
# hold the standstill before and after the move, whose length is the duration again.
# Position itself has no travel form (it is the axis).
TRAVEL_SIGNALS = ("speed_rpm", "phase_current_arms", "idc_a")
TRAVEL_BIN_MM = 10.0
TRAVEL_EDGE_MM = 1.0
TRAVEL_MIN_TICKS = 5  # a bin a trajectory crosses in fewer ticks has no mean


def block_means(x: np.ndarray, n: int = BLOCK_TICKS) -> np.ndarray:
    """Means of whole ``n``-tick blocks from the first tick (the tail shorter than a
    block is dropped)."""
    k = x.size // n
    return x[: k * n].reshape(k, n).mean(axis=1) if k else np.zeros(0)


def travel_means(position_mm: np.ndarray, x: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Means of ``x`` over the bins ``edges`` [mm] of ``position_mm`` (NaN where a bin
    holds fewer than TRAVEL_MIN_TICKS samples)."""
    nb = edges.size - 1
    idx = np.searchsorted(edges, position_mm, side="right") - 1
    ok = (idx >= 0) & (idx < nb) & np.isfinite(x)
    n = np.bincount(idx[ok], minlength=nb)
    total = np.bincount(idx[ok], weights=x[ok], minlength=nb)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n >= TRAVEL_MIN_TICKS, total / np.maximum(n, 1), np.nan)


def travel_edges(s: RecordedStroke) -> np.ndarray:
    """The bins of (at least) TRAVEL_BIN_MM over the recorded stroke's travel, its end
    bins left out [mm]; none for a stroke that moved less than a bin."""
    x = s.rec["position_mm"]
    x = x[np.isfinite(x)]
    if x.size == 0:
        return np.zeros(0)
    lo, hi = float(x.min()) + TRAVEL_EDGE_MM, float(x.max()) - TRAVEL_EDGE_MM
    if hi - lo < TRAVEL_BIN_MM:
        return np.zeros(0)
    return np.linspace(lo, hi, int((hi - lo) // TRAVEL_BIN_MM) + 1)


def reached_or_stalled(means: np.ndarray, extend: bool) -> np.ndarray:
    """A model's bin means with the bins it never reached (it stopped short) given the
    value of the last bin it did, in the direction of travel: where it stalls, with its
    stall's speed and current, not left out (a model that stops short must not be
    compared only where it moved)."""
    out = means.copy()
    order = np.arange(out.size) if extend else np.arange(out.size)[::-1]
    last = np.nan
    for i in order:
        if np.isfinite(out[i]):
            last = out[i]
        else:
            out[i] = last
    return out


def dc_current_as_recorded(model_idc_a: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """The model's DC current as the record has it: the mean over each 10 ms ACU_POWER
    frame, held until the next (as :func:`hil.analysis.replay.compare` does), not a 1 ms
    value sampled at the frame."""
    return held(frame_mean(model_idc_a, frames), frames)


def supply_prediction(s: RecordedStroke, model: dict[str, np.ndarray], r_source_ohm: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(recorded, predicted) supply voltage at the supply's readback times [V]."""
    t = s.supply.get("t_s", np.zeros(0))
    rec = s.supply.get("voltage_v", np.zeros(0))
    ok = np.isfinite(rec) & (t >= s.t[0]) & (t <= s.t[-1])
    if not ok.any():
        return np.zeros(0), np.zeros(0)
    i = np.clip(np.searchsorted(s.t, t[ok]), 0, s.t.size - 1)
    idc = dc_current_as_recorded(model["idc_a"], power_frame_ticks(s))
    return rec[ok], s.rec["vdc_v"][i] + r_source_ohm * idc[i]


def unit_of(key: str) -> str:
    """The unit of a compared signal, windowed (``"signal, window"``, ``"signal, by
    travel"``) or not."""
    return SIGNALS[key.split(",")[0]]


def stroke_errors(s: RecordedStroke, model: dict[str, np.ndarray], r_source_ohm: float
                  ) -> dict[str, np.ndarray]:
    """Per signal, the model-minus-record errors the RMSE is taken over; per signal and
    window of :data:`WINDOWS` the stroke has, those of the window's blocks; and per
    signal of :data:`TRAVEL_SIGNALS`, those of its bins of travel (``", by
    travel"``; a bin the model never reaches takes its value where it stalled,
    :func:`reached_or_stalled`)."""
    out = {}
    for name in ("position_mm", "speed_rpm", "phase_current_arms"):
        out[name] = block_means(model[name]) - block_means(s.rec[name])
    idc_model = dc_current_as_recorded(model["idc_a"], power_frame_ticks(s))
    out["idc_a"] = block_means(idc_model) - block_means(s.rec["idc_a"])
    rec, pred = supply_prediction(s, model, r_source_ohm)
    out["supply_v"] = pred - rec
    lvdt = s.rec.get("rod_position_mm")
    # The LVDT's zero is its own (a bias of tens of um is usual; the rod balance fits it
    # as a nuisance): the stroke's median difference is removed, its shape is compared.
    gap_err = (block_means(model["rod_position_mm"] - model["position_mm"])
               - block_means(lvdt - s.rec["position_mm"])) if lvdt is not None \
        else np.zeros(0)
    ok = np.isfinite(gap_err)
    out["rod_gap_mm"] = gap_err - np.median(gap_err[ok]) if ok.any() else gap_err
    edges = travel_edges(s)
    if edges.size:
        for name in TRAVEL_SIGNALS:
            m = idc_model if name == "idc_a" else model[name]
            mod = reached_or_stalled(travel_means(model["position_mm"], m, edges),
                                     s.direction == "extend")
            out[f"{name}, by travel"] = mod - travel_means(s.rec["position_mm"],
                                                           s.rec[name], edges)
    t = block_means(s.t) - s.t_cmd  # block centres, from the move command [s]
    for window, (direction, t_end) in WINDOWS.items():
        if s.direction == direction:
            sel = (t >= 0.0) & (t < t_end)
            for name in BLOCK_SIGNALS:
                out[f"{name}, {window}"] = out[name][sel[:out[name].size]]
    return {k: v[np.isfinite(v)] for k, v in out.items()}


def _rmse(parts: list[np.ndarray]) -> float:
    e = np.concatenate(parts) if parts else np.zeros(0)
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


@dataclass
class Gap:
    """RMSE per signal, before (nominal) and after (with the effect), pooled over the
    held-out strokes and per stroke."""

    before: dict[str, float]
    after: dict[str, float]
    per_stroke: list[dict] = field(default_factory=list)  # label, signal, before, after
    replays: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)  # k -> after

    def shrink(self, signal: str) -> float:
        """Fraction of the held-out RMSE removed (1 = all of it, < 0 = worse)."""
        b, a = self.before.get(signal, math.nan), self.after.get(signal, math.nan)
        return 1.0 - a / b if b > 0 else math.nan

    def as_dict(self) -> dict:
        return {"before": self.before, "after": self.after,
                "shrink": {k: self.shrink(k) for k in self.before},
                "per_stroke": self.per_stroke}


def source_resistance(prm) -> float:
    return float(prm["effect_source_resistance", "r_source_ohm"])


def gap(strokes: list[RecordedStroke], labels: list[str], heldout: list[int],
        before: list[dict[str, np.ndarray]], prm_before, prm_after, fidelity: str) -> Gap:
    """``before``: the nominal model's replay of every stroke (already run); the model
    ``prm_after`` is replayed on the held-out strokes here."""
    parts_b: dict[str, list[np.ndarray]] = {k: [] for k in SIGNALS}
    parts_a: dict[str, list[np.ndarray]] = {k: [] for k in SIGNALS}
    per_stroke, replays = [], {}
    r_b, r_a = source_resistance(prm_before), source_resistance(prm_after)
    for k in heldout:
        s = strokes[k]
        after = replays[k] = replay_stroke(prm_after, fidelity, s)
        eb, ea = stroke_errors(s, before[k], r_b), stroke_errors(s, after, r_a)
        for name in eb:  # the signals, then their windows the stroke has
            parts_b.setdefault(name, []).append(eb[name])
            parts_a.setdefault(name, []).append(ea[name])
            per_stroke.append({"stroke": labels[k], "signal": name, "unit": unit_of(name),
                               "before": _rmse([eb[name]]), "after": _rmse([ea[name]])})
    return Gap({k: _rmse(v) for k, v in parts_b.items()},
               {k: _rmse(v) for k, v in parts_a.items()}, per_stroke, replays)


def confirm_switching(s: RecordedStroke, prm_before, prm_after) -> dict[str, dict[str, float]]:
    """The same before/after on one stroke with the switching kernel (every PWM
    edge): the averaged model chose the effect, the switching model confirms it."""
    b = stroke_errors(s, replay_stroke(prm_before, "switching", s), source_resistance(prm_before))
    a = stroke_errors(s, replay_stroke(prm_after, "switching", s), source_resistance(prm_after))
    return {name: {"before": _rmse([b[name]]), "after": _rmse([a[name]])} for name in SIGNALS}
