"""The candidate explanations the workflow tries: "none" (the nominal parameters within
their tolerance) and each effect of the library, as named terms of the balances.

A candidate's coefficients are its terms' multipliers (:mod:`.terms`); ``to_params`` turns
them into the effect's physical parameters (``sim_targets/ema/effects.py``), and
``bounds`` keeps them inside the effect's own bounds. An effect with a parameter that does
not enter linearly has a ``grid`` of it, tried one value at a time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sim_targets.ema.effect_physics import BETA_NDFEB


@dataclass(frozen=True)
class Candidate:
    name: str  # "none" or an effect of the library
    terms: tuple[str, ...]  # column names, "effect:coefficient"
    lower: tuple[float, ...]  # bounds of the coefficients
    upper: tuple[float, ...]
    to_params: Callable[[dict[str, float], dict[str, float]], dict[str, float]]
    grid: dict[str, tuple[float, ...]] = field(default_factory=dict)  # nonlinear params

    @property
    def k(self) -> int:
        """Free parameters (the grid counts as one each)."""
        return len(self.terms) + len(self.grid)


# Hall offsets tried [electrical degrees]: both signs, 5 degrees apart where the default
# (30) is, so the grid alone is within 17 % of it.
HALL_OFFSET_GRID = (-45.0, -30.0, -20.0, -10.0, 10.0, 20.0, 25.0, 30.0, 35.0, 45.0)


def _coef(c: dict[str, float], term: str) -> float:
    return float(c.get(term, 0.0))


CANDIDATES: dict[str, Candidate] = {c.name: c for c in (
    Candidate("none", (), (), (), lambda c, g: {}),
    Candidate("lock", ("lock:unlock_force_n",), (0.0,), (5000.0,),
              lambda c, g: {"unlock_force_n": _coef(c, "lock:unlock_force_n"),
                            "travel_mm": g["travel_mm"]},
              grid={"travel_mm": (1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0)}),
    Candidate("winding_temperature", ("winding_temperature:dT",), (-60.0,), (180.0,),
              lambda c, g: {"t_winding_c": 20.0 + _coef(c, "winding_temperature:dT")}),
    Candidate("magnet_temperature", ("magnet_temperature:dT",), (-60.0,), (160.0,),
              lambda c, g: {"t_magnet_c": 20.0 + _coef(c, "magnet_temperature:dT")}),
    Candidate("friction", ("friction:coulomb_nm", "friction:viscous_nms",
                           "friction:breakaway_nm"), (0.0, 0.0, 0.0), (1.0, 1e-3, 1.0),
              lambda c, g: {"coulomb_nm": _coef(c, "friction:coulomb_nm"),
                            "viscous_nms": _coef(c, "friction:viscous_nms"),
                            "breakaway_nm": _coef(c, "friction:breakaway_nm")}),
    Candidate("backdrive_efficiency", ("backdrive_efficiency:dratio",), (-0.7,), (0.2,),
              lambda c, g: {"ratio": 1.0 + _coef(c, "backdrive_efficiency:dratio")}),
    Candidate("iron_loss", ("iron_loss:hysteresis_w", "iron_loss:eddy_w"), (0.0, 0.0),
              (200.0, 200.0),
              lambda c, g: {"hysteresis_w": _coef(c, "iron_loss:hysteresis_w"),
                            "eddy_w": _coef(c, "iron_loss:eddy_w")}),
    # The switching energy is not fitted (kept off): at its default (30 uJ) it draws
    # 0.2-1.3 W on the six-case plan, under the power balance's floor, and scales with the
    # current like the threshold's conduction loss; fitted, it took that loss instead
    # (185-740 uJ for a true 30, the threshold 0.01-0.2 V for a true 0.3).
    Candidate("inverter_drop", ("inverter_drop:u_th_v", "inverter_drop:r_on_ohm"),
              (0.0, 0.0), (3.0, 0.5),
              lambda c, g: {"u_th_v": _coef(c, "inverter_drop:u_th_v"),
                            "r_on_ohm": _coef(c, "inverter_drop:r_on_ohm"),
                            "e_sw_uj": 0.0}),
    Candidate("source_resistance", ("source_resistance:r_source_ohm",), (0.0,), (2.0,),
              lambda c, g: {"r_source_ohm": _coef(c, "source_resistance:r_source_ohm")}),
    Candidate("backlash", ("backlash:backlash_mm",), (0.0,), (2.0,),
              lambda c, g: {"backlash_mm": _coef(c, "backlash:backlash_mm")}),
    # A Hall offset moves the balances by no closed form (commutation off the back-EMF's
    # corners: the pair sees less of it, the current's shape changes), so its column is
    # the model's own: per offset of the grid, what the nominal model replayed with that
    # offset moves each balance by, as a smooth function of the operating point
    # (workflow.add_replayed_terms). The scale is the column's fidelity, near 1.
    Candidate("hall_offset", ("hall_offset:scale",), (0.75,), (1.25,),
              lambda c, g: {"offset_deg": g["offset_deg"]},
              grid={"offset_deg": HALL_OFFSET_GRID}),
)}

# Nuisance terms: the nominal parameters re-calibrated within their tolerance, a relative
# change per unit coefficient (the offsets are in the balance's own unit).
NUISANCE_RELATIVE = ("nuisance:R", "nuisance:ke", "nuisance:kt", "nuisance:L", "nuisance:Tc",
                     "nuisance:B", "nuisance:eta0", "nuisance:eta_inf", "nuisance:sigma_f",
                     "nuisance:J")
# No prior: a calibration offset is free (a per-balance offset; the DC-current sensor's)
NUISANCE_OFFSETS = {"nuisance:offset": 1.0, "nuisance:idc_offset": 1.0}


def magnet_delta_ke(dt: float) -> float:
    """Relative change of ke for a magnet temperature rise ``dt`` [K]."""
    return BETA_NDFEB * dt


def coefficient_arrays(c: Candidate) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(c.lower, dtype=float), np.asarray(c.upper, dtype=float)


def physical(fit) -> tuple[dict[str, float], dict[str, float]]:
    """A fit's effect parameters in the library's units, and their standard errors
    (propagated through the candidate's mapping, which is affine per coefficient)."""
    cand = CANDIDATES[fit.candidate]
    coef = fit.effect_coefficients()
    values = on_bounds(fit.candidate, cand.to_params(coef, fit.grid))
    std = {}
    for term, sd in fit.std.items():
        if term not in cand.terms or not math.isfinite(sd):
            continue
        up = on_bounds(fit.candidate,
                       cand.to_params({**coef, term: coef.get(term, 0.0) + sd}, fit.grid))
        for k, v in up.items():
            if v != values[k]:
                std[k] = abs(v - values[k])
    return values, std


def on_bounds(effect: str, values: dict[str, float]) -> dict[str, float]:
    """``values`` of ``effect``'s parameters, any that lies outside its range by no more
    than rounding put on the bound: a coefficient fitted (or stepped) onto its bound can
    land a rounding step beyond it, e.g. ``eddy_w = -2.2e-16`` (CI's iron-loss run), which
    the parameter file's range check would refuse. A value further out, or beyond an open
    bound, is left as it is (and refused there)."""
    from sim_targets.ema.effects import EFFECTS

    out = {}
    for key, x in values.items():
        b = EFFECTS[effect].param(key).bounds
        tol = 1e-9 * max(1.0, abs(b.lo), abs(b.hi))
        if b.lo_incl and b.lo - tol <= x < b.lo:
            x = b.lo
        elif b.hi_incl and b.hi < x <= b.hi + tol:
            x = b.hi
        out[key] = x
    return out


def with_fit(prm, fit):
    """The model ``prm`` with ``fit``'s effect switched on at its fitted values."""
    from sim_targets.ema.effects import EFFECTS

    section = EFFECTS[fit.candidate].section
    return prm.with_values({(section, k): x for k, x in physical(fit)[0].items()})
