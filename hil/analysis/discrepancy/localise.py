"""Where the record and the model disagree: which balances, strokes, phases of the stroke
and operating regions, in words and in numbers.

Every balance's residual (the record against the nominal model, after the balances' own
error is removed, :mod:`.calibrate`) is grouped by region: the stroke, its direction and
phase, its start (first 0.3 s), the load sign (aiding or opposing), speed, current and
position bands, and whether the ACU was pulsing (Grounded Mode in the block). A region
stands out when its mean residual is many standard errors from zero, the standard error
counting the effective (not the nominal) number of blocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.analysis.discrepancy.terms import BALANCES, Rows
from sim_targets.ema.signatures import RESOLUTION

WHAT = {"power": "DC power into the bridge",
        "power_pulsing": "DC power into the bridge (Grounded/CDM pulsing)",
        "voltage": "the CDM voltage demand",
        "torque": "the torque of the measured current (CDM)",
        "supply": "the supply's voltage over the ACU's", "rod": "the LVDT over the ACU's position"}
# The resolution floor of each balance, from the signature table's (its unit; power: per
# volt of bus, a DC current).
RESOLUTION_OF = {"power": RESOLUTION["i_dc"], "power_pulsing": RESOLUTION["i_dc"],
                 "voltage": RESOLUTION["v_dem"], "supply": RESOLUTION["v_drop"],
                 # the rms current's, as a torque at the data sheet's 2 ke = 0.024 N m/A
                 "torque": RESOLUTION["i_rms"] * 0.024,
                 "rod": RESOLUTION["x_gap"] * 1e-3}
UNIT_SCALE = {"W": (1.0, "W"), "V": (1.0, "V"), "m": (1e3, "mm"), "N m": (1.0, "N m")}


@dataclass(frozen=True)
class Region:
    balance: str
    name: str  # in words: "retraction, start (first 0.3 s)"
    n: int
    mean: float  # mean residual, the balance's unit (record minus model)
    z: float  # mean / standard error
    share: float  # |mean| / the balance's noise level

    def text(self) -> str:
        scale, unit = UNIT_SCALE[BALANCES[self.balance]]
        sign = "exceeds" if self.mean > 0 else "falls short of"
        return (f"{self.name}: {WHAT[self.balance]} {sign} the model by "
                f"{abs(self.mean) * scale:.3g} {unit} (z = {self.z:.0f}, {self.n} blocks)")

    def as_dict(self) -> dict:
        scale, unit = UNIT_SCALE[BALANCES[self.balance]]
        return {"balance": self.balance, "region": self.name, "blocks": self.n,
                "mean": self.mean * scale, "unit": unit, "z": self.z, "text": self.text()}


def _direction(d: float) -> str:
    return "extension" if d > 0 else "retraction"


def _groups(rows: Rows, labels: list[str]) -> dict[str, np.ndarray]:
    """Region name -> row mask."""
    f, out = rows.features, {}
    n = rows.n
    if n == 0:
        return out
    direction = f.get("direction", np.zeros(n))
    for d in (1.0, -1.0):
        dm = direction == d
        if not dm.any():
            continue
        dn = _direction(d)
        out[dn] = dm
        if "start" in f:
            out[f"{dn}, start (first 0.3 s)"] = dm & f["start"]
        for ph in ("ramp", "plateau", "approach", "creep"):
            if "phase" in f:
                out[f"{dn}, {ph}"] = dm & (f["phase"] == ph)
        if "aiding" in f:
            out[f"{dn}, load aiding the motion"] = dm & f["aiding"]
            out[f"{dn}, load opposing the motion"] = dm & ~f["aiding"]
        if "grounded" in f:
            out[f"{dn}, Grounded/CDM pulsing"] = dm & (f["grounded"] > 0)
            out[f"{dn}, continuous CDM"] = dm & (f["grounded"] == 0)
        if "x_mm" in f:
            for lo in range(0, 240, 40):
                out[f"{dn}, rod at {lo}-{lo + 40} mm"] = dm & (f["x_mm"] >= lo) & (
                    f["x_mm"] < lo + 40)
    if "speed_rpm" in f:
        for lo, hi in ((0, 1000), (1000, 3000), (3000, 4500), (4500, 1e9)):
            out[f"speed {lo}-{hi if hi < 1e9 else 'up'} rpm"] = (f["speed_rpm"] >= lo) & (
                f["speed_rpm"] < hi)
    if "current_a" in f:
        for lo, hi in ((0, 5), (5, 10), (10, 20), (20, 1e9)):
            out[f"current {lo}-{hi if hi < 1e9 else 'up'} A"] = (f["current_a"] >= lo) & (
                f["current_a"] < hi)
    for k, label in enumerate(labels):
        out[f"stroke {label}"] = rows.stroke == k
    return out


def regions(rows: dict[str, Rows], residual: dict[str, np.ndarray], sigma: dict[str, float],
            eff: dict[str, float], labels: list[str], min_blocks: int = 10) -> list[Region]:
    """Every region of every balance with its statistics, most significant first."""
    out = []
    for b, r in rows.items():
        if r.n == 0 or b not in residual:
            continue
        res = residual[b]
        for name, mask in _groups(r, labels).items():
            n = int(mask.sum())
            if n < min_blocks:
                continue
            mean = float(res[mask].mean())
            se = sigma[b] / math.sqrt(max(n * eff[b], 1.0))
            out.append(Region(b, name, n, mean, mean / se if se > 0 else 0.0,
                              abs(mean) / sigma[b] if sigma[b] > 0 else 0.0))
    out.sort(key=lambda g: -abs(g.z))
    return out


def floors(rows: dict[str, Rows], labels: list[str], tolerance: float,
           model_rows: dict[str, Rows] | None = None) -> dict[tuple[str, str], float]:
    """(balance, region) -> the smallest mean disagreement there that can be trusted as
    structure [the balance's unit], the root sum square of two floors:

    * what the nominal parameters' tolerance moves the region's mean by: +-``tolerance``
      on each of them, through its nuisance column (linear; the signature tool's noise
      floor, ``sim_targets/ema/signatures.py``, measures the same with the full model).
      One global re-calibration cannot also fit every region: a region-sized share of
      this is what a +-3 % actuator leaves whatever effect is (or is not) hidden;
    * what the balance's own equations leave in that region on the nominal model's
      replay of the same strokes (``model_rows``, the balance error already removed):
      the block-mean equations cannot be trusted below their error on exact data;
    * the resolution of what the balance is read from (the signature table's floors,
      ``sim_targets/ema/signatures.py`` RESOLUTION): a micrometre of LVDT-over-Hall-count
      is no finding, however many blocks agree on it.
    """
    out: dict[tuple[str, str], float] = {}
    for b, r in rows.items():
        nuis = [c for n, c in r.columns.items()  # the relative ones (offsets are free)
                if n.startswith("nuisance:") and not n.endswith("offset")]
        own = model_rows.get(b) if model_rows else None
        own_groups = _groups(own, labels) if own is not None and own.n else {}
        for name, mask in _groups(r, labels).items():
            if not mask.any():
                continue
            par = math.sqrt(sum((tolerance * float(c[mask].mean())) ** 2 for c in nuis))
            om = own_groups.get(name)
            rep = abs(float(own.residual[om].mean())) if om is not None and om.any() else 0.0
            res = RESOLUTION_OF[b]
            if b.startswith("power"):  # a DC-current resolution, at the region's bus
                res *= float(np.mean(r.features["vdc_v"][mask]))
            out[b, name] = math.sqrt(par * par + rep * rep + res * res)
    return out


def structure(regs: list[Region], z_min: float, share_min: float,
              floor: dict[tuple[str, str], float] | None = None) -> list[Region]:
    """The regions where a systematic disagreement stands out of the noise (and above
    ``floor``, see :func:`floors`)."""
    floor = floor or {}
    return [g for g in regs if abs(g.z) >= z_min and g.share >= share_min
            and abs(g.mean) > floor.get((g.balance, g.name), 0.0)]
