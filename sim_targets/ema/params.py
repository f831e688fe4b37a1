"""Load, validate and pack the EMA plant parameters (``params.toml``).

A parameter file is TOML: ``[section] key = { value = ..., unit = "...", note = "..." }``.
Every key of :data:`SCHEMA` must be present with a value inside its allowed range; a bad
file is refused with :class:`ParameterError` naming the file, the key and the range, so a
mistyped value never reaches a kernel.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import layout as L
from .kinematics import Kinematics

DEFAULT_PATH = Path(__file__).with_name("params.toml")


# (section, key) -> (low, high, low_inclusive). Ranges are physical sanity bounds, wide
# enough for any actuator of this class, narrow enough to catch unit mistakes.
SCHEMA: dict[tuple[str, str], tuple[float, float, bool]] = {
    ("motor", "pole_pairs"): (1, 50, True),
    ("motor", "phase_resistance"): (0.0, 100.0, False),
    ("motor", "phase_inductance"): (0.0, 1.0, False),
    ("motor", "ke"): (0.0, 10.0, False),
    ("motor", "rotor_inertia"): (0.0, 1.0, False),
    ("electronics", "pwm_frequency"): (100.0, 1e6, True),
    ("electronics", "v_dem_threshold"): (0.0, 60.0, True),
    ("acu", "pi_rate"): (1.0, 1e4, True),
    ("acu", "kp"): (0.0, 100.0, True),
    ("acu", "ki"): (0.0, 1e4, True),
    ("acu", "integral_limit"): (0.0, 100.0, False),
    ("acu", "plateau_speed_rpm"): (0.0, 1e5, False),
    ("acu", "accel"): (0.0, 1e7, False),
    ("acu", "decel"): (0.0, 1e7, False),
    ("acu", "creep_speed_rpm"): (0.0, 1e5, False),
    ("acu", "end_tolerance"): (0.0, 0.05, False),
    ("transmission", "gear_ratio"): (0.0, 1e4, False),
    ("transmission", "screw_lead"): (0.0, 0.1, False),
    ("transmission", "gearbox_inertia"): (0.0, 1.0, True),
    ("transmission", "screw_inertia"): (0.0, 1.0, True),
    ("transmission", "nut_mass"): (0.0, 1e3, True),
    ("friction", "coulomb_torque"): (0.0, 100.0, True),
    ("friction", "viscous"): (0.0, 10.0, True),
    ("friction", "stiction_speed"): (0.0, 1e3, False),
    ("efficiency", "eta_0"): (0.0, 1.0, False),
    ("efficiency", "eta_inf"): (0.0, 1.0, False),
    ("efficiency", "sigma_f"): (0.0, 1e7, False),
    ("kinematics", "g_a"): (0.0, 10.0, False),
    ("kinematics", "d_a"): (0.0, 10.0, False),
    ("kinematics", "e_a"): (-10.0, 10.0, True),
    ("kinematics", "alpha_extended"): (0.0, 180.0, False),
    ("kinematics", "leg_mass"): (0.0, 1e4, True),
    ("kinematics", "leg_cg_radius"): (0.0, 10.0, True),
    ("kinematics", "leg_inertia"): (0.0, 1e4, True),
    ("simulation", "switching_step"): (1e-9, 1e-4, True),
    ("simulation", "averaged_step"): (1e-7, 1e-3, True),
    ("simulation", "rms_window"): (0.0, 10.0, False),
    ("simulation", "record_interval"): (1e-5, 1.0, True),
    ("load_servo", "valve_natural_frequency"): (1.0, 5000.0, True),
    ("load_servo", "valve_damping"): (0.05, 5.0, True),
    ("load_servo", "valve_rated_flow"): (0.0, 0.1, False),
    ("load_servo", "valve_rated_drop"): (1e5, 1e8, True),
    ("load_servo", "supply_pressure"): (1e5, 1e8, True),
    ("load_servo", "tank_pressure"): (0.0, 1e7, True),
    ("load_servo", "laminar_drop"): (1.0, 1e7, True),
    ("load_servo", "piston_area"): (0.0, 1.0, False),
    ("load_servo", "bulk_modulus"): (1e7, 1e10, True),
    ("load_servo", "dead_volume"): (0.0, 1.0, False),
    ("load_servo", "rod_travel_min"): (-1.0, 0.0, True),
    ("load_servo", "rod_travel_max"): (0.0, 5.0, False),
    ("load_servo", "internal_leakage"): (0.0, 1e-8, True),
    ("load_servo", "moving_mass"): (0.0, 1e3, False),
    ("load_servo", "viscous_friction"): (0.0, 1e6, True),
    ("load_servo", "load_cell_stiffness"): (1e5, 1e11, True),
    ("load_servo", "load_cell_damping"): (0.0, 1e7, True),
    ("load_servo", "bypass_conductance"): (0.0, 1e-6, False),
    ("supply", "bus_capacitance"): (1e-6, 10.0, True),
    ("supply", "cv_transconductance"): (0.01, 1e4, True),
    ("supply", "cv_integral_time"): (1e-5, 10.0, True),
    ("supply", "power_limit"): (1.0, 1e5, True),
    ("supply", "current_rating"): (0.1, 1e3, True),
    ("supply", "sink_current"): (0.0, 1e3, True),
}


class ParameterError(ValueError):
    """A parameter file is missing a key, or a value is outside its allowed range."""


def _range_text(lo: float, hi: float, lo_incl: bool) -> str:
    return f"{'[' if lo_incl else '('}{lo:g}, {hi:g}]"


@dataclass(frozen=True)
class EmaParams:
    """Validated plant parameters: ``values[(section, key)]`` in SI units."""

    values: dict[tuple[str, str], float]
    source: str  # file the values came from, for error messages and log metadata

    def __getitem__(self, key: tuple[str, str]) -> float:
        return self.values[key]

    def replace(self, **changes: float) -> EmaParams:
        """Copy with changes given as ``section__key=value``, re-validated."""
        vals = dict(self.values)
        for name, v in changes.items():
            sec, _, key = name.partition("__")
            if (sec, key) not in SCHEMA:
                raise ParameterError(f"{self.source}: unknown parameter [{sec}].{key}")
            vals[(sec, key)] = float(v)
        return validate(vals, self.source)

    @property
    def kinematics(self) -> Kinematics:
        v = self.values
        return Kinematics(
            g_a=v["kinematics", "g_a"], d_a=v["kinematics", "d_a"], e_a=v["kinematics", "e_a"],
            alpha_extended_deg=v["kinematics", "alpha_extended"],
            leg_mass=v["kinematics", "leg_mass"], leg_cg_radius=v["kinematics", "leg_cg_radius"],
        )


def validate(values: dict[tuple[str, str], float], source: str) -> EmaParams:
    """Check every schema key is present, finite and in range; return :class:`EmaParams`."""
    for (sec, key), (lo, hi, lo_incl) in SCHEMA.items():
        if (sec, key) not in values:
            raise ParameterError(f"{source}: missing parameter [{sec}].{key} "
                                 f"(allowed range {_range_text(lo, hi, lo_incl)})")
        v = values[(sec, key)]
        ok = math.isfinite(v) and (v >= lo if lo_incl else v > lo) and v <= hi
        if not ok:
            raise ParameterError(f"{source}: parameter [{sec}].{key} = {v!r} is out of range; "
                                 f"allowed {_range_text(lo, hi, lo_incl)}")
    for (sec, key) in values:
        if (sec, key) not in SCHEMA:
            raise ParameterError(f"{source}: unknown parameter [{sec}].{key}")
    if values["efficiency", "eta_inf"] > values["efficiency", "eta_0"]:
        raise ParameterError(f"{source}: [efficiency].eta_inf must not exceed eta_0 "
                             "(roller-screw efficiency falls with load)")
    if values["load_servo", "tank_pressure"] >= values["load_servo", "supply_pressure"]:
        raise ParameterError(f"{source}: [load_servo].tank_pressure must be below "
                             "supply_pressure")
    if values["acu", "integral_limit"] <= values["electronics", "v_dem_threshold"]:
        raise ParameterError(f"{source}: [acu].integral_limit must exceed "
                             "[electronics].v_dem_threshold")
    return EmaParams(values=dict(values), source=source)


def load(path: str | Path | None = None) -> EmaParams:
    """Read and validate a parameter file (default: the shipped ``params.toml``)."""
    path = Path(path) if path is not None else DEFAULT_PATH
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"{path}: parameter file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None
    values: dict[tuple[str, str], float] = {}
    for sec, table in doc.items():
        if not isinstance(table, dict):
            raise ParameterError(f"{path}: top-level key {sec!r} must be a [section]")
        for key, entry in table.items():
            raw = entry.get("value") if isinstance(entry, dict) else entry
            if isinstance(raw, bool) or not isinstance(raw, (int, float)):
                raise ParameterError(f"{path}: parameter [{sec}].{key} must be a number "
                                     f"(got {raw!r})")
            values[(sec, key)] = float(raw)
    return validate(values, str(path))


def notes(path: str | Path | None = None) -> dict[tuple[str, str], str]:
    """The one-line source/assumption of every parameter in a file."""
    doc = tomllib.loads(Path(path or DEFAULT_PATH).read_text())
    return {(s, k): (e.get("note", "") if isinstance(e, dict) else "")
            for s, t in doc.items() for k, e in t.items()}


def pack(prm: EmaParams, fidelity: str) -> tuple[np.ndarray, np.ndarray]:
    """Kernel arrays ``(p, tab)`` for ``fidelity`` in {"switching", "averaged"}."""
    v = prm.values
    p = np.zeros(L.N_PARAM)
    R, Lh = v["motor", "phase_resistance"], v["motor", "phase_inductance"]
    p[L.P_R], p[L.P_L], p[L.P_INV_L] = R, Lh, 1.0 / Lh
    p[L.P_KE] = v["motor", "ke"]
    p[L.P_ND] = v["motor", "pole_pairs"]
    tau_g, lead = v["transmission", "gear_ratio"], v["transmission", "screw_lead"]
    kx = lead / (2.0 * math.pi * tau_g)
    p[L.P_KX] = kx
    p[L.P_TC] = v["friction", "coulomb_torque"]
    p[L.P_B] = v["friction", "viscous"]
    p[L.P_WS] = v["friction", "stiction_speed"]
    p[L.P_ETA0], p[L.P_ETAINF] = v["efficiency", "eta_0"], v["efficiency", "eta_inf"]
    p[L.P_INV_SIGF] = 1.0 / v["efficiency", "sigma_f"]
    p[L.P_TPWM] = 1.0 / v["electronics", "pwm_frequency"]
    p[L.P_VTH] = v["electronics", "v_dem_threshold"]
    p[L.P_TS_PI] = 1.0 / v["acu", "pi_rate"]
    p[L.P_KP], p[L.P_KI] = v["acu", "kp"], v["acu", "ki"]
    p[L.P_ILIM] = v["acu", "integral_limit"]
    rpm = 2.0 * math.pi / 60.0
    p[L.P_WPLAT] = v["acu", "plateau_speed_rpm"] * rpm
    p[L.P_ACC], p[L.P_DEC] = v["acu", "accel"], v["acu", "decel"]
    p[L.P_WCREEP] = v["acu", "creep_speed_rpm"] * rpm
    p[L.P_ENDTOL] = v["acu", "end_tolerance"]
    p[L.P_TAU_RMS] = v["simulation", "rms_window"]

    if fidelity == "switching":
        h = v["simulation", "switching_step"]
        whole = (("PWM period", L.P_TPWM, L.P_PWM_STEPS), ("PI period", L.P_TS_PI, L.P_PI_STEPS))
    elif fidelity == "averaged":
        h = v["simulation", "averaged_step"]
        whole = (("PI period", L.P_TS_PI, L.P_PI_STEPS),)
        p[L.P_PWM_STEPS] = 1  # the averaged bridge has no carrier
    else:
        raise ParameterError(f"unknown fidelity {fidelity!r}; allowed: switching, averaged")
    # Events on the grid (PWM period start, PI sample, record) must fall on whole steps so
    # that both fidelities sample the firmware at exactly the same instants.
    rec_dt = v["simulation", "record_interval"]
    for name, period in [(n, p[i]) for n, i, _ in whole] + [("record interval", rec_dt)]:
        n = period / h
        if n < 1 or abs(n - round(n)) > 1e-6 * n:
            raise ParameterError(f"{prm.source}: the {name} ({period:g} s) must be a whole "
                                 f"number of {fidelity} steps ({h:g} s)")
    for _, i, j in whole:
        p[j] = round(p[i] / h)
    p[L.P_H] = h

    try:
        tab, stroke, inv_dx = prm.kinematics.table(
            kx=kx, tau_g=tau_g,
            j_motor=v["motor", "rotor_inertia"], j_gear=v["transmission", "gearbox_inertia"],
            j_screw=v["transmission", "screw_inertia"], m_nut=v["transmission", "nut_mass"],
            j_leg=v["kinematics", "leg_inertia"],
        )
    except ValueError as exc:
        raise ParameterError(f"{prm.source}: {exc}") from None
    p[L.P_STROKE] = stroke
    p[L.P_TAB_INV_DX] = inv_dx
    p[L.P_TAB_N] = tab.shape[0]
    # On the bench the leg is absent: eq. 16 without J_l is what the cylinder drives.
    p[L.P_JBENCH] = (v["motor", "rotor_inertia"] + v["transmission", "gearbox_inertia"]
                     + v["transmission", "screw_inertia"] / tau_g**2
                     + kx**2 * v["transmission", "nut_mass"])
    _pack_servo(v, p)
    if v["load_servo", "rod_travel_min"] > 0.0 or v["load_servo", "rod_travel_max"] < stroke:
        raise ParameterError(f"{prm.source}: [load_servo] rod travel must cover the EMA "
                             f"stroke 0..{stroke:.4f} m")
    return p, tab


def _pack_servo(v: dict[tuple[str, str], float], p: np.ndarray) -> None:
    """Hydraulic load servo and supply output stage."""
    ls = {k: val for (sec, k), val in v.items() if sec == "load_servo"}
    p[L.P_WV] = 2.0 * math.pi * ls["valve_natural_frequency"]
    p[L.P_ZV] = ls["valve_damping"]
    # Rated flow is quoted at a total valve drop across two metering lands.
    p[L.P_KV] = ls["valve_rated_flow"] / math.sqrt(0.5 * ls["valve_rated_drop"])
    p[L.P_PS], p[L.P_PT] = ls["supply_pressure"], ls["tank_pressure"]
    p[L.P_DPLAM] = ls["laminar_drop"]
    p[L.P_AC] = ls["piston_area"]
    p[L.P_BETA] = ls["bulk_modulus"]
    p[L.P_V0] = ls["dead_volume"]
    p[L.P_YMIN], p[L.P_YMAX] = ls["rod_travel_min"], ls["rod_travel_max"]
    p[L.P_CLEAK] = ls["internal_leakage"]
    p[L.P_MCY] = ls["moving_mass"]
    p[L.P_BCY] = ls["viscous_friction"]
    p[L.P_KLC] = ls["load_cell_stiffness"]
    p[L.P_CLC] = ls["load_cell_damping"]
    p[L.P_CBYP] = ls["bypass_conductance"]
    p[L.P_CBUS] = v["supply", "bus_capacitance"]
    p[L.P_GCV] = v["supply", "cv_transconductance"]
    p[L.P_INV_TCV] = 1.0 / v["supply", "cv_integral_time"]
    p[L.P_PMAX] = v["supply", "power_limit"]
    p[L.P_IRATED] = v["supply", "current_rating"]
    p[L.P_ISINK] = v["supply", "sink_current"]
