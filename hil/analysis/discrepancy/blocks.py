"""Recorded strokes as 10 ms blocks: the time base of the equation-error residuals.

The ACU samples its speed PI and sends its power frame (bus voltage, DC current, V_dem)
every 10 ms; the Grounded/CDM pulsing of an extension is locked to that period. A block
is one such period, aligned on the frames, so that a block's DC power is the frame's own
average and its other quantities are averages over the same ticks: the balances then
hold block by block, whatever the phase of the limit cycle (which no model reproduces
tick by tick, DESIGN.md section 7).

Everything here is measured: nothing is simulated. Units are SI inside the blocks
(rad/s, m, N, W, A), whatever the record's units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil.analysis.records import RecordedStroke
from hil.analysis.replay import power_frame_ticks, stroke_phases

RPM = 2.0 * math.pi / 60.0
BLOCK_TICKS = 10  # ticks of 1 ms per block: the ACU's PI and power-frame period
START_S = 0.3  # "the start of a stroke": its first 0.3 s (the lock device, breakaway)


@dataclass
class StrokeBlocks:
    """One stroke's blocks. Arrays are per block; ``direction`` +1 extending, -1
    retracting (the sign of the speed while moving, seed eq. 13)."""

    case: str
    stroke: str  # extend / retract
    nz: float
    vdc_case_v: float  # the case's programmed supply voltage [V]
    direction: float
    t: np.ndarray  # block centre, from the move command [s]
    w: np.ndarray  # motor speed [rad/s]
    dw: np.ndarray  # its rate [rad/s^2]
    x: np.ndarray  # rod position (the ACU's count) [m]
    x_end: float  # the stroke's end position it travels to [m]
    force: np.ndarray  # load-cell force, + tensile [N]
    p_dc: np.ndarray  # ACU input power vdc * idc [W]
    s2: np.ndarray  # sum over the phases of i^2 [A^2] (from the rms meter)
    i_abs: np.ndarray  # sum over the phases of |i| [A] (instantaneous samples)
    vdem: np.ndarray  # V_dem [V]
    vdc: np.ndarray  # bus voltage at the ACU [V]
    idc: np.ndarray  # DC current into the bridge [A]
    cdm: np.ndarray  # share of the block's ticks in CDM (0..1)
    grounded: np.ndarray  # share in Grounded Mode (0..1)
    phase: np.ndarray  # stroke phase of the block (ramp, plateau, approach, creep, end)
    rod_minus_acu: np.ndarray  # LVDT minus the ACU's position [m] (NaN: no LVDT)
    supply: dict[str, np.ndarray] = field(default_factory=dict)  # 100 ms windows, see below
    ambient_c: float = 20.0  # the case's ambient [degC]: the model's temperatures follow it

    @property
    def n(self) -> int:
        return int(self.t.size)

    @property
    def moving(self) -> np.ndarray:
        """Blocks where the shaft turns and the bridge is driven (not braked)."""
        return (np.abs(self.w) > 20.0 * RPM) & (self.phase != "end")

    @property
    def start(self) -> np.ndarray:
        """Blocks of the stroke's first :data:`START_S`."""
        return self.t < START_S

    @property
    def label(self) -> str:
        return f"{self.case} {self.stroke}"


def _reshape(a: np.ndarray, first: int, n: int) -> np.ndarray:
    return np.asarray(a[first:first + n * BLOCK_TICKS], dtype=float).reshape(
        n, BLOCK_TICKS, *np.shape(a)[1:])


def stroke_blocks(s: RecordedStroke, rms_window_s: float) -> StrokeBlocks | None:
    """The blocks of a recorded stroke (None if it is shorter than two blocks).

    ``rms_window_s``: the time constant of the ACU's rms meter (the parameter file's
    ``[simulation] rms_window``). The meter is a first-order filter of the phases' mean
    square, so the block's true mean square is the meter's block mean plus the time
    constant times its rate over the block (exact for a first-order filter).
    """
    r = s.rec
    frames = power_frame_ticks(s)  # the ticks at which a power frame refreshed the record
    # A frame carries the mean over the BLOCK_TICKS ticks up to and including the one it
    # arrives on (the ACU averages the ticks since its last frame); block j covers the
    # ticks frames[j] + 1 .. frames[j + 1] and takes the frame at frames[j + 1]. One tick
    # off matters: the extension's Grounded/CDM pulsing is phase-locked to the 100 Hz PI.
    if frames.size < 3:
        return None
    first = int(frames[0]) + 1
    n = min(frames.size - 1, (s.t.size - first) // BLOCK_TICKS)
    if n < 2:
        return None
    nxt = np.minimum(frames[1:n + 1], s.t.size - 1)

    def mean(name: str) -> np.ndarray:
        return _reshape(r[name], first, n).mean(axis=1)

    t = _reshape(s.t, first, n).mean(axis=1) - s.t_cmd
    w = mean("speed_rpm") * RPM
    dw = np.gradient(w, BLOCK_TICKS * 1e-3) if n > 1 else np.zeros(n)
    ms = _reshape(r["phase_current_arms"], first, n) ** 2
    ms_mean = ms.mean(axis=1)
    ms_rate = (ms[:, -1] - ms[:, 0]) / ((BLOCK_TICKS - 1) * 1e-3)
    s2 = 3.0 * np.maximum(ms_mean + rms_window_s * ms_rate, 0.0)
    i3 = _reshape(r["phase_current_a"], first, n)
    drive = np.asarray(s.drive[first:first + n * BLOCK_TICKS]).reshape(n, BLOCK_TICKS)
    vdc = r["vdc_v"][nxt]
    idc = r["idc_a"][nxt]
    phases = stroke_phases(r["speed_demand_rpm"])
    phase = np.asarray(phases[first:first + n * BLOCK_TICKS]).reshape(n, BLOCK_TICKS)[:, -1]
    moving = np.abs(w) > 20.0 * RPM
    direction = float(np.sign(np.median(w[moving]))) if moving.any() else (
        1.0 if s.direction == "extend" else -1.0)
    x = mean("position_mm") * 1e-3
    return StrokeBlocks(
        case=s.case, stroke=s.direction, nz=s.nz, vdc_case_v=s.vdc_case_v,
        direction=direction, t=t, w=w, dw=dw, x=x,
        x_end=float(np.max(r["position_mm"]) if direction > 0 else np.min(r["position_mm"]))
        * 1e-3,
        force=mean("force_n"), p_dc=vdc * idc, s2=s2, i_abs=np.abs(i3).sum(axis=2).mean(axis=1),
        vdem=mean("v_dem_v"), vdc=vdc, idc=idc,
        cdm=(drive == "CDM").mean(axis=1), grounded=(drive == "GROUNDED").mean(axis=1),
        phase=phase,
        rod_minus_acu=(mean("rod_position_mm") - mean("position_mm")) * 1e-3,
        supply=_supply_windows(s), ambient_c=s.ambient_c,
    )


def _supply_windows(s: RecordedStroke, window_s: float = 0.1) -> dict[str, np.ndarray]:
    """The supply readbacks inside the stroke, each paired with the ACU's bus voltage and
    DC current averaged over the ``window_s`` before it: V_supply - V_acu = R_source I."""
    sup = s.supply
    out = {"t": [], "v_supply": [], "i_supply": [], "vdc": [], "idc": []}
    if not sup or sup.get("t_s") is None or sup["t_s"].size == 0:
        return {k: np.zeros(0) for k in out}
    # The ticks in (ts - window_s, ts] of each readback, by bisection of the sorted ticks.
    lo = np.searchsorted(s.t, sup["t_s"] - window_s, side="right")
    hi = np.searchsorted(s.t, sup["t_s"], side="right")
    for ts, v, i, a, b in zip(sup["t_s"], sup["voltage_v"], sup["current_a"], lo, hi,
                              strict=True):
        if b - a < 0.8 * window_s / 1e-3 or not (math.isfinite(v) and math.isfinite(i)):
            continue
        out["t"].append(ts - s.t_cmd)
        out["v_supply"].append(v)
        out["i_supply"].append(i)
        out["vdc"].append(float(np.mean(s.rec["vdc_v"][a:b])))
        out["idc"].append(float(np.mean(s.rec["idc_a"][a:b])))
    return {k: np.asarray(v, dtype=float) for k, v in out.items()}
