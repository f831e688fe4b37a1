"""Run the EMA plant for one stroke and reduce it to the figures a test engineer reads.

This is the stand-alone use of the plant: ideal load ``Nz * F_1g(x_a)``, fixed supply.
The bench (hil) drives the same kernel through :class:`Plant` one tick at a time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import layout as L
from .kernel import advance
from .params import EmaParams, pack

RPM = 60.0 / (2.0 * math.pi)
DIRECTIONS = ("extend", "retract")
FIDELITIES = ("switching", "averaged")


class Plant:
    """One EMA plant instance: state, inputs and the compiled kernel behind a small API.

    ``advance(seconds)`` integrates in lockstep and returns the record rows it produced;
    inputs (supply voltage, load, ACU command) are plain attributes set between calls.
    """

    def __init__(self, prm: EmaParams, fidelity: str = "switching", *, start: str = "retracted"):
        if fidelity not in FIDELITIES:
            raise ValueError(f"unknown fidelity {fidelity!r}; allowed: {', '.join(FIDELITIES)}")
        self.params = prm
        self.fidelity = fidelity
        self.p, self.tab = pack(prm, fidelity)
        self.h = float(self.p[L.P_H])
        self.rec_every = max(1, round(prm["simulation", "record_interval"] / self.h))
        self.x = np.zeros(L.N_STATE)
        self.u = np.zeros(L.N_INPUT)
        self._last_buf: np.ndarray | None = None  # advance_last's record buffer
        self.x[L.S_TEND] = -1.0
        self.x[L.S_LC_KEY] = np.nan  # the kernel refreshes its load cache on the first step
        self.x[L.S_HSEC] = -1.0  # the ACU reads its Hall sensors on the first kernel call
        self.x[L.S_VACU] = -1.0  # a DC link behind a source resistance starts charged
        self.x[L.S_BL_SIDE] = 2.0  # a backlash gap closes on the side the load pushes
        if start == "retracted":
            self.x[L.S_ACU] = L.ACU_UP
        elif start == "extended":
            self.x[L.S_ACU] = L.ACU_DOWN
            self.x[L.S_TH] = self.stroke / self.p[L.P_KX]
        else:
            raise ValueError(f"start must be 'retracted' or 'extended', not {start!r}")

    def set_ambient(self, ambient_c: float) -> None:
        """Soak at ``ambient_c`` [degC]: the parameter slots become those of
        :func:`~sim_targets.ema.effects.at_ambient` of the plant's (lab) parameters; the
        state is kept. The temperature laws are per part (copper, magnets, bearings)."""
        from .effects import at_ambient

        self.p[:] = pack(at_ambient(self.params, ambient_c), self.fidelity)[0]

    @property
    def stroke(self) -> float:
        """Full rod stroke [m]."""
        return float(self.p[L.P_STROKE])

    @property
    def t(self) -> float:
        return float(self.x[L.S_T])

    @property
    def position(self) -> float:
        """Rod position x_a [m], 0 = retracted (seed eq. 13: x_a = k_x theta)."""
        return float(self.p[L.P_KX] * self.x[L.S_TH])

    def set_inputs(self, *, vdc: float | None = None, nz: float | None = None,
                   f_ext: float | None = None, cmd: float | None = None) -> None:
        """Supply voltage [V]; ideal load factor ``nz``, or an external rod force [N]
        (+ tensile) which switches the load to external; ACU command (layout.CMD_*)."""
        if vdc is not None:
            self.u[L.U_VDC] = vdc
        if nz is not None:
            self.u[L.U_NZ] = nz
            self.u[L.U_LOAD_MODE] = L.LOAD_IDEAL
        if f_ext is not None:
            self.u[L.U_FEXT] = f_ext
            self.u[L.U_LOAD_MODE] = L.LOAD_EXTERNAL
        if cmd is not None:
            self.u[L.U_CMD] = cmd

    def advance(self, seconds: float) -> np.ndarray:
        """Integrate ``seconds`` (rounded to whole grid steps); return new record rows."""
        n = int(round(seconds / self.h))
        rec = np.empty((n // self.rec_every + 1, L.N_REC))
        rows = advance(self.x, self.p, self.tab, self.u[None, :], n, rec, self.rec_every,
                       0, self.fidelity == "averaged")
        return rec[:rows]

    def advance_last(self, seconds: float) -> np.ndarray:
        """``advance(seconds)[-1].copy()``, the bench world's call once per tick: the record
        buffer is kept between calls of the same length instead of made each time."""
        n = int(round(seconds / self.h))
        buf = self._last_buf
        if buf is None or buf.shape[0] != n // self.rec_every + 1:
            buf = self._last_buf = np.empty((n // self.rec_every + 1, L.N_REC))
        rows = advance(self.x, self.p, self.tab, self.u[None, :], n, buf, self.rec_every,
                       0, self.fidelity == "averaged")
        if rows == 0:
            raise ValueError(f"advance_last({seconds!r}): no record row in {n} steps")
        return buf[rows - 1].copy()

    def advance_each(self, tick: float, u_ticks: np.ndarray) -> np.ndarray:
        """Run one tick of ``tick`` [s] per row of ``u_ticks`` (shape (n, layout.N_INPUT):
        each tick's inputs) in one compiled loop; return the record rows of all ticks (one
        per tick when ``rec_every`` is the tick's steps). The same arithmetic as setting
        ``self.u`` and calling ``advance(tick)`` once per row; ``self.u`` ends as the
        last row."""
        n = int(round(tick / self.h))
        u_ticks = np.ascontiguousarray(u_ticks, dtype=np.float64)
        if u_ticks.shape[0] == 0:
            return np.empty((0, L.N_REC))
        rec = np.empty((u_ticks.shape[0] * (n // self.rec_every + 1), L.N_REC))
        rows = advance(self.x, self.p, self.tab, u_ticks, n, rec, self.rec_every, 0,
                       self.fidelity == "averaged")
        self.u[:] = u_ticks[-1]
        return rec[:rows]

    def energy(self) -> dict[str, float]:
        """Energy accounts since t = 0 [J] and the balance residual."""
        x, p = self.x, self.p
        pos = self.position
        i0 = min(int(pos * p[L.P_TAB_INV_DX]), int(p[L.P_TAB_N]) - 2)
        jtot = float(self.tab[i0, L.T_JTOT])
        if self.u[L.U_LOAD_MODE] in (L.LOAD_SERVO, L.LOAD_BENCH_EXTERNAL):
            jtot = float(p[L.P_JBENCH])  # on the bench the leg is not there
        ia, ib = x[L.S_IA], x[L.S_IB]
        kinetic = 0.5 * jtot * float(x[L.S_W]) ** 2
        if p[L.P_BL] > 0.0 and x[L.S_BL_SIDE] == 0.0:  # backlash gap open: two bodies
            jms = float(p[L.P_JMS])
            kinetic = 0.5 * (jms * float(x[L.S_W]) ** 2 + (jtot - jms) * float(x[L.S_BL_W]) ** 2)
        e = {
            "energy_in_j": float(x[L.S_EIN]),
            "energy_out_j": float(-x[L.S_EROD]),  # work done on the load
            "copper_loss_j": float(x[L.S_ECU]),
            "friction_loss_j": float(x[L.S_EFR]),
            "transmission_loss_j": float(x[L.S_EETA]),
            "end_stop_loss_j": float(x[L.S_ESTOP]),  # and backlash impacts
            "brake_loss_j": float(x[L.S_EBRK]),
            "kinetic_j": kinetic,
            "magnetic_j": 0.5 * float(p[L.P_L]) * float(ia**2 + ib**2 + (ia + ib) ** 2),
            # losses the effect library adds (0 with the effects off)
            "iron_loss_j": float(x[L.S_EIRON]),
            "lock_work_j": float(x[L.S_ELOCK]),
            "inverter_conduction_j": float(x[L.S_ECOND]),
            "inverter_switching_j": float(x[L.S_ESW]),
        }
        out = (e["energy_out_j"] + e["copper_loss_j"] + e["friction_loss_j"]
               + e["transmission_loss_j"] + e["end_stop_loss_j"] + e["brake_loss_j"]
               + e["kinetic_j"]
               + e["magnetic_j"])
        if self.params.effects:  # keep the nominal sum's rounding exactly as it was
            out += (e["iron_loss_j"] + e["lock_work_j"] + e["inverter_conduction_j"]
                    + e["inverter_switching_j"])
        e["balance_residual_j"] = e["energy_in_j"] - out
        # Relative to the energy that flowed through the actuator in either direction.
        throughput = max(abs(e["energy_in_j"]), 1e-12) + abs(float(x[L.S_EROD]))
        e["balance_error"] = abs(e["balance_residual_j"]) / throughput
        return e


@dataclass
class StrokeResult:
    direction: str
    nz: float
    vdc: float
    fidelity: str
    trace: dict[str, np.ndarray]
    metrics: dict[str, float]
    energy: dict[str, float] = field(default_factory=dict)


def simulate_stroke(prm: EmaParams, *, nz: float, vdc: float, direction: str,
                    fidelity: str = "switching", t_max: float = 60.0,
                    settle: float = 0.05) -> StrokeResult:
    """One extension (from retracted) or retraction (from extended) under the ideal load."""
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, not {direction!r}")
    plant = Plant(prm, fidelity, start="retracted" if direction == "extend" else "extended")
    plant.set_inputs(vdc=vdc, nz=nz, cmd=L.CMD_DOWN if direction == "extend" else L.CMD_UP)
    x0 = plant.position
    chunks = []
    while plant.t < t_max:
        chunks.append(plant.advance(min(0.25, t_max - plant.t)))
        t_end = plant.x[L.S_TEND]
        if t_end >= 0.0 and plant.t >= t_end + settle:
            break
    rec = np.concatenate(chunks) if chunks else np.empty((0, L.N_REC))
    trace = {name: rec[:, i].copy() for i, name in enumerate(L.REC_NAMES)}
    energy = plant.energy()
    metrics = stroke_metrics(trace, plant, x0)
    metrics.update({"energy_in_j": energy["energy_in_j"], "energy_out_j": energy["energy_out_j"],
                    "energy_balance_error": energy["balance_error"]})
    return StrokeResult(direction, nz, vdc, fidelity, trace, metrics, energy)


def hollow(trace: dict[str, np.ndarray], on_plateau: np.ndarray, plateau_rpm: float,
           window: int = 50) -> dict[str, float]:
    """The speed "hollow" of seed 000 section 5: the largest lag [rpm] of the speed's
    ``window``-sample (50 ms) running mean behind the plateau demand, in the move's
    direction, and the time [s] and rod position [mm] where it sits. Samples within half
    a window of the plateau's ends are left out (the running mean would mix in the
    ramp). Extending under a tensile load it is the dip where the Grounded/CDM pulsing
    gives way to continuous CDM; where the speed saturates (low bus voltage) it is the
    saturation's deficit."""
    nan = float("nan")
    idx = np.flatnonzero(on_plateau)
    if idx.size <= window:
        return {"hollow_depth_rpm": nan, "hollow_t_s": nan, "hollow_position_mm": nan}
    d = np.sign(trace["speed_demand_rpm"][idx[0]])
    mean = np.convolve(trace["speed_rpm"], np.ones(window) / window, mode="same")
    # Erode the plateau by half a window each side: every sample of the mean is plateau.
    span = window + 1
    inner = np.convolve(on_plateau.astype(float), np.ones(span), mode="same") > span - 0.5
    cand = np.flatnonzero(inner)
    if not cand.size:
        return {"hollow_depth_rpm": nan, "hollow_t_s": nan, "hollow_position_mm": nan}
    lag = plateau_rpm - d * mean[cand]
    k = int(cand[np.argmax(lag)])
    return {"hollow_depth_rpm": float(lag.max()), "hollow_t_s": float(trace["t_s"][k]),
            "hollow_position_mm": float(trace["position_mm"][k])}


def stroke_metrics(trace: dict[str, np.ndarray], plant: Plant, x0: float) -> dict[str, float]:
    """Stroke figures from a trace (see ``hil simulate --help`` for their definitions).

    Speeds are signed like the trace (+ extending) except ``peak_speed_rpm`` (a
    magnitude); ``brake_speed_rpm`` is the ACU's measured speed (Hall timing) in the last
    sample before the brake engaged, ``brake_step_rpm`` the largest change of the true
    shaft speed from one sample to the next over the stroke's last 0.2 s and the brake."""
    x = plant.x
    t = trace["t_s"]
    t_end = float(x[L.S_TEND])
    completed = t_end >= 0.0
    moving = (trace["acu_mode"] == L.ACU_MOVE_DOWN) | (trace["acu_mode"] == L.ACU_MOVE_UP)
    plateau = float(plant.p[L.P_WPLAT]) * RPM
    on_plateau = moving & (np.abs(np.abs(trace["speed_demand_rpm"]) - plateau) < 1e-6 * plateau)
    speed = trace["speed_rpm"]
    t_move = float(x[L.S_TGND] + x[L.S_TCDM])
    force = trace["rod_force_n"][moving]
    idx = np.flatnonzero(moving)
    brake_speed = brake_step = float("nan")
    if completed and idx.size:
        last = int(idx[-1])
        brake_speed = float(trace["speed_measured_rpm"][last])
        tail = slice(max(0, last - 200), min(len(t), last + 3))
        brake_step = float(np.abs(np.diff(speed[tail])).max()) if len(t) > 1 else 0.0
    return {
        "completed": completed,
        "stroke_mm": abs(plant.position - x0) * 1e3,
        "stroke_time_s": t_end if completed else float("nan"),
        "plateau_speed_rpm": float(np.median(speed[on_plateau])) if on_plateau.any() else 0.0,
        "peak_speed_rpm": float(np.abs(speed[moving]).max()) if moving.any() else 0.0,
        "peak_phase_current_arms": float(trace["phase_current_arms"][moving].max())
        if moving.any() else 0.0,
        "peak_rod_force_n": float(np.abs(force).max()) if force.size else 0.0,
        "rod_force_min_n": float(force.min()) if force.size else 0.0,
        "rod_force_max_n": float(force.max()) if force.size else 0.0,
        "creep_speed_rpm": float(plant.p[L.P_WCREEP]) * RPM,
        "brake_speed_rpm": brake_speed,
        "brake_step_rpm": brake_step,
        **hollow(trace, on_plateau, plateau),
        "mode_switches": int(x[L.S_NSW]),
        "grounded_fraction": float(x[L.S_TGND]) / t_move if t_move > 0 else 0.0,
        "t_s_end": float(t[-1]) if len(t) else 0.0,
    }
