"""Force control of the hydraulic load servo, at the bench loop's rate.

``F_dem = Nz * F_1g(x_a)`` is what the landing-gear kinematics ask for at the rod
position (seed 000 section 3.1, Fig. 1): + is tensile on the EMA rod, so the load aids an
extension and opposes a retraction. The controller is PI on the force error plus a
feed-forward of the rod velocity: an EMA moving at full speed sweeps the cylinder at
~35 mm/s, and with the oil column's stiffness (~1e7 N/m) that is ~3.5e5 N/s of force the
valve must let through. The feed-forward supplies that flow, ``x_v = A v / (K_v
sqrt(dp))``, with the valve's pressure drop corrected for the load pressure (a loaded
cylinder leaves less drop across the metering land feeding it). The PI then only has to
correct what the flow model gets wrong. Anti-windup: the integral stops while the valve
command is saturated in the direction of the error.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np

from drivers.ranges import Range


@dataclass(frozen=True)
class ForceControlConfig:
    """Gains and the load servo's nominal hydraulics (for the feed-forward).

    Defaults are tuned on the shipped servo model (sim_targets/ema/params.toml,
    [load_servo]); a real bench enters its own servo's values in the bench file's
    ``[force_control]`` section (hil/bench/config.py validates them with ``RULES``).
    """

    kp: float = 6.0e-5  # valve command per N of force error
    ki: float = 3.0e-3  # valve command per N*s
    kff: float = 1.0  # feed-forward weight (1 = the flow model as is, 0 = off)
    piston_area: float = 6.4e-4  # [m^2]
    valve_flow_gain: float = 8.91e-8  # K_v at full travel [m^3/s/sqrt(Pa)] per land
    supply_pressure: float = 210e5  # [Pa]
    tank_pressure: float = 1e5  # [Pa]
    valve_limit: float = 1.0  # |valve command| limit (normalised spool travel)
    # Rod velocity extrapolated this many ticks ahead: the speed arrives one tick late over
    # CAN, the valve command acts one tick later, and the 150 Hz spool lags ~1.5 ms more.
    # Measured on the simulated bench (Nz 1, 28 V extension, force-tracking RMS error):
    # lead 1 -> 0.64 %, 2 -> 0.46 %, 3 -> 0.39 %; higher PI gains instead go unstable.
    ff_lead: float = 3.0

    RULES = {"kp": Range(0.0, 1.0, unit="1/N"), "ki": Range(0.0, 100.0, unit="1/(N s)"),
             "kff": Range(0.0, 2.0), "piston_area": Range(1e-6, 1.0, unit="m^2"),
             "valve_flow_gain": Range(1e-12, 1e-3, unit="m^3/s/sqrt(Pa)"),
             "supply_pressure": Range(1e5, 1e8, unit="Pa"),
             "tank_pressure": Range(0.0, 1e7, unit="Pa"), "valve_limit": Range(0.01, 1.0),
             "ff_lead": Range(0.0, 5.0, unit="ticks")}


class ForceController:
    """PI + velocity feed-forward, one call per loop tick of ``dt`` [s]."""

    def __init__(self, cfg: ForceControlConfig, dt: float):
        self.cfg = cfg
        self.dt = dt
        self.integral = 0.0  # [valve command]
        self.saturated = False
        self.last_ff = 0.0
        self._v_prev: float | None = None

    def reset(self) -> None:
        self.integral = 0.0
        self.saturated = False
        self._v_prev = None

    def feed_forward(self, v_rod: float, f_meas: float) -> float:
        """Valve command that passes the flow ``A v_rod`` [m/s] at the present load [N]."""
        c = self.cfg
        if v_rod == 0.0:
            return 0.0
        # Extending (v > 0) fills chamber A from P: its land sees ps - pA; with a
        # double-rod cylinder pA - pB = F / A and pA + pB ~ ps + pt, so the drop is
        # (ps - pt - F/A) / 2 (and with the other sign for a retraction).
        p_load = f_meas / c.piston_area
        drop = 0.5 * (c.supply_pressure - c.tank_pressure - math.copysign(1.0, v_rod) * p_load)
        drop = max(drop, 0.05 * (c.supply_pressure - c.tank_pressure))  # near stall
        return c.kff * c.piston_area * v_rod / (c.valve_flow_gain * math.sqrt(drop))

    def update(self, f_dem: float, f_meas: float, v_rod: float) -> float:
        """Valve command for demand ``f_dem`` [N], load cell ``f_meas`` [N] and rod
        velocity ``v_rod`` [m/s] (+ extending)."""
        c = self.cfg
        e = f_dem - f_meas
        v_prev = self._v_prev if self._v_prev is not None else v_rod
        self._v_prev = v_rod
        ff = self.feed_forward(v_rod + c.ff_lead * (v_rod - v_prev), f_meas)
        self.last_ff = ff
        u = c.kp * e + self.integral + ff
        lim = c.valve_limit
        u_sat = min(max(u, -lim), lim)
        self.saturated = u_sat != u
        # Conditional integration: hold the integral while saturated the same way.
        if not self.saturated or (u > lim) != (e > 0.0):
            self.integral += c.ki * e * self.dt
            self.integral = min(max(self.integral, -lim), lim)
        return u_sat


class ForceDemand:
    """``F_dem(x_a) = Nz * F_1g(x_a)`` from the landing-gear kinematics [N, + tensile]."""

    def __init__(self, x_m: np.ndarray, f1g_n: np.ndarray):
        self.x = np.asarray(x_m, dtype=float)
        self.f1g = np.asarray(f1g_n, dtype=float)
        if not (self.x.ndim == 1 and self.x.shape == self.f1g.shape and len(self.x) >= 2
                and np.all(np.diff(self.x) > 0.0)):
            raise ValueError("F_1g(x_a) needs >= 2 points at increasing rod positions")
        self._xs, self._fs = self.x.tolist(), self.f1g.tolist()  # for the per-tick lookup

    @classmethod
    def from_params(cls, prm) -> ForceDemand:
        s = prm.kinematics.sample()
        return cls(s["x"], s["f1g"])

    def __call__(self, nz: float, x_a: float) -> float:
        return nz * self.f1g_at(x_a)

    def f1g_at(self, x_a: float) -> float:
        """``F_1g`` at rod position ``x_a`` [m], as ``np.interp(x_a, x, f1g)`` gives it, bit
        for bit (its expressions, in its order; ends held beyond the stroke), for a
        scalar in ~1/5 of its time: once per bench tick."""
        xs, fs = self._xs, self._fs
        if not x_a < xs[-1]:  # at or beyond the extended end (NaN: NaN, as np.interp)
            return fs[-1] if x_a >= xs[-1] else x_a
        j = bisect_right(xs, x_a) - 1
        if j < 0:
            return fs[0]
        x0 = xs[j]
        if x0 == x_a:
            return fs[j]
        slope = (fs[j + 1] - fs[j]) / (xs[j + 1] - x0)
        return slope * (x_a - x0) + fs[j]

    @property
    def stroke(self) -> float:
        return float(self.x[-1])
