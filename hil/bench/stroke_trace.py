"""One stroke's per-tick samples and the measurements the plan judges it by (names and
units: :data:`hil.plans.criteria.MEASUREMENTS`)."""

from __future__ import annotations

import numpy as np

from drivers.acu import AcuMode, DriveMode

# ACU modes in which the EMA is still being driven (before the brake engages).
ACU_MOVING = frozenset((AcuMode.MOVE_UP, AcuMode.MOVE_DOWN))


class StrokeTrace:
    """Per-tick samples of one stroke (what its measurements are computed from)."""

    NAMES = ("t", "position_m", "speed_rpm", "speed_demand_rpm", "irms", "vdc", "idc",
             "drive", "demand_n", "actual_n", "moving", "acu_moving")

    def __init__(self):
        self.cols: dict[str, list[float]] = {n: [] for n in self.NAMES}
        self.appends = tuple(self.cols[n].append for n in self.NAMES)
        self.supply_v: list[float] = []
        self.supply_i: list[float] = []
        self.lateness_us: list[float] = []

    def add(self, *values: float) -> None:
        """One tick's samples, in the order of :attr:`NAMES` (the per-tick hot path)."""
        for append, v in zip(self.appends, values, strict=True):
            append(v)

    def arrays(self) -> dict[str, np.ndarray]:
        return {n: np.asarray(c, dtype=float) for n, c in self.cols.items()}


def stroke_measurements(tr: StrokeTrace, *, t_cmd: float, t_end: float | None,
                        x0: float, x1: float, dt: float) -> dict[str, float]:
    """The stroke's measurements (names and units: ``hil.plans.plan_file.MEASUREMENTS``)."""
    a = tr.arrays()
    mv = a["moving"] > 0.5
    nan = float("nan")

    def over(name, fn, default=nan):
        v = a[name][mv]
        return float(fn(v)) if v.size else default

    demand, actual = a["demand_n"][mv], a["actual_n"][mv]
    peak_dem = float(np.abs(demand).max()) if demand.size else 0.0
    err = demand - actual
    rms = float(np.sqrt(np.mean(err**2))) if err.size else nan
    wdem = np.abs(a["speed_demand_rpm"][mv])
    plateau = wdem.max() if wdem.size else 0.0
    on_plateau = wdem >= 0.995 * plateau if plateau > 0 else np.zeros(0, bool)
    drive = a["drive"][mv]
    active = drive[(drive == DriveMode.GROUNDED) | (drive == DriveMode.CDM)]
    switches = int(np.count_nonzero(np.diff(active) != 0)) if active.size else 0
    acu_moving = np.flatnonzero(mv & (a["acu_moving"] > 0.5))
    brake_speed = (float(a["speed_rpm"][acu_moving[-1]])
                   if t_end is not None and acu_moving.size else nan)
    return {
        "completed": 1.0 if t_end is not None else 0.0,
        "stroke_time_s": (t_end - t_cmd) if t_end is not None else nan,
        "stroke_mm": abs(x1 - x0) * 1e3,
        "peak_phase_current_arms": over("irms", np.max),
        "plateau_speed_rpm": float(np.median(a["speed_rpm"][mv][on_plateau]))
        if on_plateau.any() else nan,
        "peak_speed_rpm": over("speed_rpm", lambda v: np.abs(v).max()),
        "brake_speed_rpm": brake_speed,
        "force_tracking_rms_pct": 100.0 * rms / peak_dem if peak_dem > 0 else nan,
        "force_tracking_max_n": float(np.abs(err).max()) if err.size else nan,
        "peak_force_n": over("actual_n", lambda v: np.abs(v).max()),
        "peak_supply_current_a": max(tr.supply_i) if tr.supply_i else nan,
        "min_bus_voltage_v": min(tr.supply_v) if tr.supply_v else nan,
        "mode_switches": float(switches),
        "grounded_fraction_pct": 100.0 * float(np.mean(drive == DriveMode.GROUNDED))
        if drive.size else nan,
        "energy_j": float(np.sum(a["vdc"][mv] * a["idc"][mv]) * dt),
        "loop_lateness_p99_us": float(np.percentile(tr.lateness_us, 99))
        if tr.lateness_us else nan,
    }
