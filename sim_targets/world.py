"""The simulated world of the bench: EMA + hydraulic load servo + supply, one integration.

:class:`SimWorld` owns a :class:`~sim_targets.ema.Plant` whose kernel integrates the EMA,
the servo valve, the cylinder chambers, the load cell and the supply's output stage on
the same smooth pieces of the same steps (the load-cell force is re-evaluated at every
stage from both rods' states, so nothing is exchanged once per tick). It advances only
when :meth:`SimWorld.tick` is called, in lockstep with the bench loop, which keeps a
simulated run deterministic.

It implements the three ports of :mod:`sim_targets.ports`; the simulation targets (the
HP 6032A model behind our pyvisa backend, the ACU and I/O peers on the virtual CAN bus)
talk to it only through them. Every port call takes the world's lock: a supply monitor
thread may read while the loop ticks.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np

from . import ports
from .ema import EmaParams, Plant, load
from .ema import layout as L

RPM = 60.0 / (2.0 * math.pi)

_CMD = {ports.ACU_CMD_HOLD: L.CMD_HOLD, ports.ACU_CMD_MOVE_DOWN: L.CMD_DOWN,
        ports.ACU_CMD_MOVE_UP: L.CMD_UP, ports.ACU_CMD_STOP: L.CMD_STOP}
_REG = {L.REG_OFF: ports.REG_OFF, L.REG_CV: ports.REG_CV, L.REG_CC: ports.REG_CC,
        L.REG_PL: ports.REG_PL, L.REG_UNREG: ports.REG_UNREG}


class SimWorld:
    """EMA, hydraulic load servo and DC supply, advanced one bench tick at a time.

    ``tick`` is the bench period [s] (a whole number of kernel steps); one record row is
    kept per tick and is what every port reads. ``keep_history`` keeps all rows (tests,
    what-ifs); the bench loop logs through the drivers instead.
    """

    def __init__(self, prm: EmaParams | None = None, *, fidelity: str = "switching",
                 tick: float = 1e-3, start: str = "retracted", keep_history: bool = False):
        self.plant = Plant(prm if prm is not None else load(), fidelity, start=start)
        steps = tick / self.plant.h
        if steps < 1 or abs(steps - round(steps)) > 1e-9 * steps:
            raise ValueError(f"tick {tick:g} s must be a whole number of {fidelity} steps "
                             f"({self.plant.h:g} s)")
        self.tick_s = tick
        self.plant.rec_every = round(steps)
        p, x, u = self.plant.p, self.plant.x, self.plant.u
        u[L.U_LOAD_MODE] = L.LOAD_SERVO
        u[L.U_SUPPLY_MODE] = L.SUPPLY_MODEL
        # Hydraulics at rest: both chambers at mid pressure (zero force), load cell relaxed.
        x[L.S_P1] = x[L.S_P2] = 0.5 * (p[L.P_PS] + p[L.P_PT])
        x[L.S_YCY] = self.plant.position
        self._lock = threading.RLock()
        self._hooks: list[Callable[[float], None]] = []
        self._set_last(self._rest_row())
        self._history: list[np.ndarray] | None = [] if keep_history else None
        # Zero steps: loads (or compiles) the kernel now, not inside the first bench tick,
        # where ~0.1-3 s would be a string of overruns in a real-time run.
        self.plant.advance(0.0)

    # --- time -------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self._t

    def _set_last(self, row: np.ndarray) -> None:
        """The tick's record row, as the array and as Python floats: every port reads the
        floats (a ``tolist`` once per tick, not a numpy scalar and a ``float()`` per read,
        some 30 reads a tick). Also the simulated time, read ~10 times a tick."""
        self._last = row
        self._row = row.tolist()
        self._t = self.plant.t

    def add_tick_hook(self, hook: Callable[[float], None]) -> None:
        self._hooks.append(hook)

    def tick(self, n: int = 1) -> None:
        """Integrate ``n`` bench ticks; after each, run the hooks (the sim targets)."""
        for _ in range(n):
            with self._lock:
                self._set_last(self.plant.advance_last(self.tick_s))
                if self._history is not None:
                    self._history.append(self._last)
            t = self._t
            for hook in self._hooks:
                hook(t)

    def run_for(self, seconds: float) -> None:
        self.tick(round(seconds / self.tick_s))

    def history(self) -> dict[str, np.ndarray]:
        """Every tick's record row by name (``layout.REC_NAMES``); needs keep_history."""
        if self._history is None:
            raise RuntimeError("SimWorld(keep_history=True) is needed for history()")
        rows = np.array(self._history) if self._history else np.empty((0, L.N_REC))
        return {name: rows[:, i] for i, name in enumerate(L.REC_NAMES)}

    def last(self) -> dict[str, float]:
        """The last tick's record row by name."""
        with self._lock:
            return dict(zip(L.REC_NAMES, self._row, strict=True))

    def _rest_row(self) -> np.ndarray:
        row = np.zeros(L.N_REC)
        row[L.R_X_MM] = self.plant.position * 1e3
        row[L.R_XACU_MM] = self.plant.position * 1e3
        row[L.R_YCY_MM] = self.plant.position * 1e3
        row[L.R_XROD_MM] = self.plant.position * 1e3
        row[L.R_ACU] = self.plant.x[L.S_ACU]
        row[L.R_P1] = row[L.R_P2] = self.plant.x[L.S_P1]
        row[L.R_REG] = L.REG_OFF
        return row

    # --- the climatic chamber ------------------------------------------------------------
    def set_ambient(self, ambient_c: float) -> None:
        """The EMA soaked at ``ambient_c`` [degC] (at once: a simulated soak takes no
        time); see :meth:`~sim_targets.ema.Plant.set_ambient`."""
        with self._lock:
            self.plant.set_ambient(ambient_c)

    # --- SupplyPort ---------------------------------------------------------------------
    def program(self, vset: float, iset: float, output_on: bool) -> None:
        with self._lock:
            u = self.plant.u
            u[L.U_VSET], u[L.U_ISET] = max(vset, 0.0), max(iset, 0.0)
            u[L.U_SUPPLY_ON] = 1.0 if output_on else 0.0

    def readback(self) -> ports.SupplyReadback:
        with self._lock:
            r = self._row
            return ports.SupplyReadback(r[L.R_VSUP], r[L.R_ISUP], _REG[r[L.R_REG]])

    # --- AcuPort ------------------------------------------------------------------------
    def command(self, cmd: int, speed_limit_rpm: float = 0.0) -> None:
        if cmd not in _CMD:
            raise ValueError(f"unknown ACU command {cmd!r}; allowed {sorted(_CMD)}")
        with self._lock:
            self.plant.u[L.U_CMD] = _CMD[cmd]
            self.plant.u[L.U_WLIM] = max(speed_limit_rpm, 0.0) / RPM

    def feedback(self) -> ports.AcuFeedback:
        """What the ACU knows and reports: its rod position from the Hall edge count and
        its speed measurement from the Hall edge timing (seed eq. 13 signs: + extending),
        not the plant's true shaft angle and speed; its bus voltage (at its own DC link,
        behind any source resistance) and DC current as means over the tick."""
        with self._lock:
            r = self._row
            return ports.AcuFeedback(
                t_s=r[L.R_T], position_m=r[L.R_XACU_MM] * 1e-3, speed_rpm=r[L.R_WMEAS_RPM],
                phase_current_a=(r[L.R_IA], r[L.R_IB], r[L.R_IC]),
                phase_current_arms=r[L.R_IRMS], vdc_v=r[L.R_VDC_AVG], idc_a=r[L.R_IDC],
                v_dem_v=r[L.R_VDEM], speed_demand_rpm=r[L.R_WDEM_RPM],
                drive_mode=int(r[L.R_DRIVE]), acu_mode=int(r[L.R_ACU]))

    # --- LoadServoPort ------------------------------------------------------------------
    def set_valve(self, cmd: float) -> None:
        if not math.isfinite(cmd):
            raise ValueError(f"valve command must be finite, got {cmd!r}")
        with self._lock:
            self.plant.u[L.U_VALVE] = min(max(cmd, -1.0), 1.0)

    def set_bypass(self, open_: bool) -> None:
        with self._lock:
            self.plant.u[L.U_BYPASS] = 1.0 if open_ else 0.0

    def load_cell(self) -> float:
        """The load-cell force averaged over the last tick [N]: the I/O module's ADC is
        taken to integrate over its 1 ms sample period (a sigma-delta converter with a
        sinc filter does), which also keeps the ~1 kHz piston-on-load-cell mode from
        aliasing into the 1 kHz samples."""
        with self._lock:
            return self._row[L.R_FAVG]

    def lvdt(self) -> float:
        with self._lock:
            return self._row[L.R_YCY_MM] * 1e-3

    def chamber_pressures(self) -> tuple[float, float]:
        """The load cylinder's chamber pressures A and B at the end of the last tick [Pa]:
        what the servo's two pressure transducers read."""
        with self._lock:
            r = self._row
            return r[L.R_P1], r[L.R_P2]

    # --- accounts -----------------------------------------------------------------------
    def energy(self) -> dict[str, float]:
        """The plant's energy accounts plus the supply's: delivered energy, bus energy and
        the supply-side balance residual (supply = bridge + change of bus energy)."""
        with self._lock:
            e = self.plant.energy()
            x, p = self.plant.x, self.plant.p
            e["supply_j"] = float(x[L.S_ESUP])
            e["bus_j"] = 0.5 * float(p[L.P_CBUS]) * float(x[L.S_VBUS]) ** 2
            e["source_resistance_j"] = float(x[L.S_ERS])
            res = e["supply_j"] - e["energy_in_j"] - e["bus_j"]
            if p[L.P_RS] > 0.0:  # the ACU's DC link behind the source resistance
                c_link = float(p[L.P_CLINK])
                e["bus_j"] = 0.5 * ((float(p[L.P_CBUS]) - c_link) * float(x[L.S_VBUS]) ** 2
                                    + c_link * float(x[L.S_VACU]) ** 2)
                res = e["supply_j"] - e["energy_in_j"] - e["bus_j"] - e["source_resistance_j"]
            e["supply_balance_residual_j"] = res
            e["supply_balance_error"] = abs(res) / max(abs(e["supply_j"]), 1e-12)
            return e
