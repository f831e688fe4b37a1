"""A 6032A output stage into a resistor: the smallest honest :class:`SupplyPort`.

Used by the model's own tests; the EMA-coupled port lives with the simulated world.

Physics kept (per tick ``dt``, forward in time):

* CV: the output voltage follows VSET as a first-order lag of time constant ``tau_cv_s``
  (approximation: the real programming response depends on load and direction);
* the current limit acts at once (it is the fast loop): the output voltage is clamped to
  the voltage at which the load would draw the limit current, which is the least of
  ISET (-> CC), the 50 A rating and the 1 kW autoranging envelope ``P/V`` (-> PL);
* output off: the output capacitor ``c_out_f`` discharges into the load (tau = R C).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from sim_targets.ports import REG_CC, REG_CV, REG_OFF, REG_PL, SupplyReadback

RATED_CURRENT_A = 50.0  # autoranging envelope of the 6032A: 50 A up to 20 V ...
RATED_POWER_W = 1000.0  # ... then 1000 W / V up to 60 V


class ResistiveLoadPort:
    """The supply's terminals with a resistor across them; advanced by :meth:`tick`."""

    def __init__(
        self,
        resistance_ohm: float,
        *,
        c_out_f: float = 2e-3,
        tau_cv_s: float = 10e-3,
        dt_s: float = 1e-3,
        rated_current_a: float = RATED_CURRENT_A,
        rated_power_w: float = RATED_POWER_W,
    ) -> None:
        self.resistance_ohm = resistance_ohm
        if c_out_f <= 0 or tau_cv_s <= 0 or dt_s <= 0:
            raise ValueError("c_out_f, tau_cv_s and dt_s must be > 0")
        self.c_out_f = c_out_f
        self.tau_cv_s = tau_cv_s
        self.dt_s = dt_s
        self.rated_current_a = rated_current_a
        self.rated_power_w = rated_power_w
        self._t = 0.0
        self._v = 0.0  # output capacitor voltage at the end of the last tick [V]
        self._targets = (0.0, 0.0, False)
        self._last = SupplyReadback(0.0, 0.0, REG_OFF)
        self._hooks: list[Callable[[float], None]] = []

    @property
    def resistance_ohm(self) -> float:
        """Load resistance [ohm]; may be changed between ticks (a load step)."""
        return self._r

    @resistance_ohm.setter
    def resistance_ohm(self, value: float) -> None:
        if not value > 0:
            raise ValueError(f"load resistance must be > 0 ohm, got {value!r}")
        self._r = float(value)

    # --- SupplyPort -------------------------------------------------------------------------

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self._t

    def add_tick_hook(self, hook: Callable[[float], None]) -> None:
        self._hooks.append(hook)

    def program(self, vset: float, iset: float, output_on: bool) -> None:
        self._targets = (float(vset), float(iset), bool(output_on))

    def readback(self) -> SupplyReadback:
        return self._last

    # --- the world's side -------------------------------------------------------------------

    def tick(self, dt: float | None = None) -> None:
        """Advance by ``dt`` [s] (default ``dt_s``), then call the tick hooks with the new t."""
        dt = self.dt_s if dt is None else dt
        vset, iset, on = self._targets
        v0, r = self._v, self._r
        if not on:
            v1 = v0 * math.exp(-dt / (r * self.c_out_f))
            regulation = REG_OFF
        else:
            v1 = vset + (v0 - vset) * math.exp(-dt / self.tau_cv_s)
            regulation = REG_CV
            v_cc = iset * r
            v_pl = min(self.rated_current_a * r, math.sqrt(self.rated_power_w * r))
            if v1 > min(v_cc, v_pl):
                v1, regulation = (v_cc, REG_CC) if v_cc <= v_pl else (v_pl, REG_PL)
        self._v = v1
        v_avg = 0.5 * (v0 + v1)  # the readback is the average over the tick
        self._last = SupplyReadback(v_avg, v_avg / r, regulation)
        self._t += dt
        for hook in self._hooks:
            hook(self._t)

    def run(self, seconds: float) -> None:
        """Tick for ``seconds`` [s] of simulated time."""
        for _ in range(max(0, round(seconds / self.dt_s))):
            self.tick()
