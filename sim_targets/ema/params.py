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

from drivers.file_kinds import wrong_kind
from drivers.ranges import Range, check_number, quoted

from . import effect_physics as fx
from . import effects
from . import layout as L
from .kinematics import Kinematics

DEFAULT_PATH = Path(__file__).with_name("params.toml")


# (section, key) -> (low, high, low_inclusive). Ranges are physical sanity bounds, wide
# enough for any actuator of this class, narrow enough to catch unit mistakes.
SCHEMA: dict[tuple[str, str], Range] = {
    ("motor", "pole_pairs"): Range(1, 50),
    ("motor", "phase_resistance"): Range(0.0, 100.0, lo_incl=False),
    ("motor", "phase_inductance"): Range(0.0, 1.0, lo_incl=False),
    ("motor", "ke"): Range(0.0, 10.0, lo_incl=False),
    ("motor", "rotor_inertia"): Range(0.0, 1.0, lo_incl=False),
    ("electronics", "pwm_frequency"): Range(100.0, 1e6),
    ("electronics", "v_dem_threshold"): Range(0.0, 60.0),
    ("acu", "pi_rate"): Range(1.0, 1e4),
    ("acu", "kp"): Range(0.0, 100.0),
    ("acu", "ki"): Range(0.0, 1e4),
    ("acu", "integral_limit"): Range(0.0, 100.0, lo_incl=False),
    ("acu", "plateau_speed_rpm"): Range(0.0, 1e5, lo_incl=False),
    ("acu", "accel"): Range(0.0, 1e7, lo_incl=False),
    ("acu", "decel"): Range(0.0, 1e7, lo_incl=False),
    ("acu", "creep_speed_rpm"): Range(0.0, 1e5, lo_incl=False),
    ("acu", "end_tolerance"): Range(0.0, 0.05, lo_incl=False),
    ("acu", "creep_distance"): Range(0.0, 0.05, lo_incl=False),
    ("acu", "stall_zone"): Range(0.0, 0.05, lo_incl=False),
    ("acu", "hall_timeout"): Range(1e-4, 10.0),
    ("transmission", "gear_ratio"): Range(0.0, 1e4, lo_incl=False),
    ("transmission", "screw_lead"): Range(0.0, 0.1, lo_incl=False),
    ("transmission", "gearbox_inertia"): Range(0.0, 1.0),
    ("transmission", "screw_inertia"): Range(0.0, 1.0),
    ("transmission", "nut_mass"): Range(0.0, 1e3),
    ("transmission", "brake_torque"): Range(0.0, 100.0, lo_incl=False),
    ("friction", "coulomb_torque"): Range(0.0, 100.0),
    ("friction", "viscous"): Range(0.0, 10.0),
    ("friction", "stiction_speed"): Range(0.0, 1e3, lo_incl=False),
    ("efficiency", "eta_0"): Range(0.0, 1.0, lo_incl=False),
    ("efficiency", "eta_inf"): Range(0.0, 1.0, lo_incl=False),
    ("efficiency", "sigma_f"): Range(0.0, 1e7, lo_incl=False),
    ("kinematics", "g_a"): Range(0.0, 10.0, lo_incl=False),
    ("kinematics", "d_a"): Range(0.0, 10.0, lo_incl=False),
    ("kinematics", "e_a"): Range(-10.0, 10.0),
    ("kinematics", "alpha_extended"): Range(0.0, 180.0, lo_incl=False),
    ("kinematics", "leg_mass"): Range(0.0, 1e4),
    ("kinematics", "leg_cg_radius"): Range(0.0, 10.0),
    ("kinematics", "leg_inertia"): Range(0.0, 1e4),
    ("simulation", "switching_step"): Range(1e-9, 1e-4),
    ("simulation", "averaged_step"): Range(1e-7, 1e-3),
    ("simulation", "rms_window"): Range(0.0, 10.0, lo_incl=False),
    ("simulation", "record_interval"): Range(1e-5, 1.0),
    ("load_servo", "valve_natural_frequency"): Range(1.0, 5000.0),
    ("load_servo", "valve_damping"): Range(0.05, 5.0),
    ("load_servo", "valve_rated_flow"): Range(0.0, 0.1, lo_incl=False),
    ("load_servo", "valve_rated_drop"): Range(1e5, 1e8),
    ("load_servo", "supply_pressure"): Range(1e5, 1e8),
    ("load_servo", "tank_pressure"): Range(0.0, 1e7),
    ("load_servo", "laminar_drop"): Range(1.0, 1e7),
    ("load_servo", "piston_area"): Range(0.0, 1.0, lo_incl=False),
    ("load_servo", "bulk_modulus"): Range(1e7, 1e10),
    ("load_servo", "dead_volume"): Range(0.0, 1.0, lo_incl=False),
    ("load_servo", "rod_travel_min"): Range(-1.0, 0.0),
    ("load_servo", "rod_travel_max"): Range(0.0, 5.0, lo_incl=False),
    ("load_servo", "internal_leakage"): Range(0.0, 1e-8),
    ("load_servo", "moving_mass"): Range(0.0, 1e3, lo_incl=False),
    ("load_servo", "viscous_friction"): Range(0.0, 1e6),
    ("load_servo", "load_cell_stiffness"): Range(1e5, 1e11),
    ("load_servo", "load_cell_damping"): Range(0.0, 1e7),
    ("load_servo", "bypass_conductance"): Range(0.0, 1e-6, lo_incl=False),
    ("supply", "bus_capacitance"): Range(1e-6, 10.0),
    ("supply", "cv_transconductance"): Range(0.01, 1e4),
    ("supply", "cv_integral_time"): Range(1e-5, 10.0),
    ("supply", "power_limit"): Range(1.0, 1e5),
    ("supply", "current_rating"): Range(0.1, 1e3),
    ("supply", "sink_current"): Range(0.0, 1e3),
}


SCHEMA.update(effects.schema())  # [effect_<name>] sections; absent = the effect off


class ParameterError(ValueError):
    """A parameter file is missing a key, or a value is outside its allowed range."""


@dataclass(frozen=True)
class EmaParams:
    """Validated plant parameters: ``values[(section, key)]`` in SI units."""

    values: dict[tuple[str, str], float]
    source: str  # file the values came from, for error messages and log metadata

    def __getitem__(self, key: tuple[str, str]) -> float:
        return self.values[key]

    def replace(self, **changes: float) -> EmaParams:
        """Copy with changes given as ``section__key=value``, re-validated."""
        return self.with_values({tuple(name.split("__", 1)): v for name, v in changes.items()})

    def with_values(self, changes: dict[tuple[str, str], float],
                    source: str | None = None) -> EmaParams:
        """Copy with ``{(section, key): value}`` changed, re-validated."""
        vals = dict(self.values)
        for (sec, key), v in changes.items():
            if (sec, key) not in SCHEMA:
                raise ParameterError(f"{self.source}: unknown parameter [{sec}].{key}")
            vals[(sec, key)] = float(v)
        return validate(vals, source or self.source)

    @property
    def effects(self) -> list[str]:
        """The effects that are on (``sim_targets.ema.effects``: the library's, then any
        outside it)."""
        return effects.active(self.values)

    @property
    def kinematics(self) -> Kinematics:
        v = self.values
        return Kinematics(
            g_a=v["kinematics", "g_a"], d_a=v["kinematics", "d_a"], e_a=v["kinematics", "e_a"],
            alpha_extended_deg=v["kinematics", "alpha_extended"],
            leg_mass=v["kinematics", "leg_mass"], leg_cg_radius=v["kinematics", "leg_cg_radius"],
        )


def validate(values: dict[tuple[str, str], float], source: str) -> EmaParams:
    """Check every schema key is present, finite and in range; return :class:`EmaParams`.
    Effect parameters that are absent take their off value (the nominal model)."""
    values = {**effects.off_values(), **values}
    for (sec, key), rng in SCHEMA.items():
        if (sec, key) not in values:
            raise ParameterError(f"{source}: missing parameter [{sec}].{key} "
                                 f"(allowed {rng.text(key)})")
        check_number(values[(sec, key)], rng, where=f"{source}: parameter [{sec}].{key}",
                     key=key, error=ParameterError)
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
    if values["acu", "creep_distance"] <= values["acu", "end_tolerance"]:
        raise ParameterError(f"{source}: [acu].creep_distance must exceed "
                             "[acu].end_tolerance (the creep comes before the end window)")
    if values["acu", "stall_zone"] < values["acu", "end_tolerance"]:
        raise ParameterError(f"{source}: [acu].stall_zone must not be smaller than "
                             "[acu].end_tolerance")
    if values["effect_friction_band", "to_mm"] <= values["effect_friction_band", "from_mm"]:
        raise ParameterError(f"{source}: [effect_friction_band].to_mm must exceed from_mm "
                             "(the band runs from from_mm to to_mm of rod travel)")
    return EmaParams(values=dict(values), source=source)


def load(path: str | Path | None = None) -> EmaParams:
    """Read and validate a parameter file (default: the shipped ``params.toml``)."""
    path = Path(path) if path is not None else DEFAULT_PATH
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"{path}: parameter file not found") from None
    except IsADirectoryError:
        raise ParameterError(f"{path}: is a directory, not a parameter file") from None
    except UnicodeDecodeError:
        raise ParameterError(f"{path}: not a parameter file (not text; expected TOML)") from None
    except OSError as exc:
        raise ParameterError(f"{path}: cannot read the parameter file: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None
    other = wrong_kind(str(path), doc, "parameter")  # a plan or bench file given instead
    if other is not None:
        raise ParameterError(other)
    sections = {sec for sec, _ in SCHEMA if not sec.startswith(effects.SECTION_PREFIX)}
    if not sections & set(doc):
        raise ParameterError(f"{path}: not a parameter file: it has none of the sections "
                             f"[{'], ['.join(sorted(sections))}] (a parameter file is "
                             "like sim_targets/ema/params.toml)")
    values: dict[tuple[str, str], float] = {}
    for sec, table in doc.items():
        if not isinstance(table, dict):
            raise ParameterError(f"{path}: top-level key {sec!r} must be a [section]")
        for key, entry in table.items():
            raw = entry.get("value") if isinstance(entry, dict) else entry
            if isinstance(raw, bool) or not isinstance(raw, (int, float)):
                raise ParameterError(f"{path}: parameter [{sec}].{key} must be a number "
                                     f"(got {quoted(raw)})")
            try:
                values[(sec, key)] = float(raw)
            except OverflowError:
                values[(sec, key)] = math.inf  # refused by its range in validate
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
    # The temperature effects act on the motor constants themselves (effect_physics).
    R = fx.winding_resistance(v["motor", "phase_resistance"],
                              v["effect_winding_temperature", "t_winding_c"])
    Lh = v["motor", "phase_inductance"]
    p[L.P_R], p[L.P_L], p[L.P_INV_L] = R, Lh, 1.0 / Lh
    p[L.P_KE] = fx.magnet_ke(v["motor", "ke"], v["effect_magnet_temperature", "t_magnet_c"])
    p[L.P_ND] = v["motor", "pole_pairs"]
    tau_g, lead = v["transmission", "gear_ratio"], v["transmission", "screw_lead"]
    kx = lead / (2.0 * math.pi * tau_g)
    p[L.P_KX] = kx
    _pack_friction(v, p)
    p[L.P_TBRAKE] = v["transmission", "brake_torque"]
    p[L.P_WS] = v["friction", "stiction_speed"]
    p[L.P_ETA0], p[L.P_ETAINF] = v["efficiency", "eta_0"], v["efficiency", "eta_inf"]
    p[L.P_INV_SIGF] = 1.0 / v["efficiency", "sigma_f"]
    p[L.P_TPWM] = 1.0 / v["electronics", "pwm_frequency"]
    p[L.P_VTH] = v["electronics", "v_dem_threshold"]
    p[L.P_HALL_OFS] = v["effect_hall_offset", "offset_deg"] / 30.0  # to 30-degree units
    p[L.P_HALL_TOUT] = v["acu", "hall_timeout"]
    p[L.P_TS_PI] = 1.0 / v["acu", "pi_rate"]
    p[L.P_KP], p[L.P_KI] = v["acu", "kp"], v["acu", "ki"]
    p[L.P_ILIM] = v["acu", "integral_limit"]
    rpm = 2.0 * math.pi / 60.0
    p[L.P_WPLAT] = v["acu", "plateau_speed_rpm"] * rpm
    p[L.P_ACC], p[L.P_DEC] = v["acu", "accel"], v["acu", "decel"]
    p[L.P_WCREEP] = v["acu", "creep_speed_rpm"] * rpm
    p[L.P_ENDTOL] = v["acu", "end_tolerance"]
    p[L.P_XCREEP] = v["acu", "creep_distance"]
    p[L.P_STALL_X] = v["acu", "stall_zone"]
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
    _pack_effects(v, p, kx, tau_g)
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


def _pack_friction(v: dict[tuple[str, str], float], p: np.ndarray) -> None:
    """Shaft friction: the nominal Coulomb and viscous terms plus the friction effect's,
    all times its temperature factor; its breakaway (Stribeck) term in P_BRK."""
    k = fx.friction_temperature_factor(v["effect_friction", "temperature_c"])
    if k == 1.0:  # keep the nominal values exactly as given (a product would round)
        p[L.P_TC] = v["friction", "coulomb_torque"] + v["effect_friction", "coulomb_nm"]
        p[L.P_B] = v["friction", "viscous"] + v["effect_friction", "viscous_nms"]
        p[L.P_BRK] = v["effect_friction", "breakaway_nm"]
    else:
        p[L.P_TC] = k * (v["friction", "coulomb_torque"] + v["effect_friction", "coulomb_nm"])
        p[L.P_B] = k * (v["friction", "viscous"] + v["effect_friction", "viscous_nms"])
        p[L.P_BRK] = k * v["effect_friction", "breakaway_nm"]


def _pack_effects(v: dict[tuple[str, str], float], p: np.ndarray, kx: float,
                  tau_g: float) -> None:
    """The effect library's own slots (layout P_LOCK_F ... P_JMS; zero = off)."""
    p[L.P_LOCK_F] = v["effect_lock", "unlock_force_n"]
    p[L.P_LOCK_INV_X] = 1e3 / v["effect_lock", "travel_mm"]
    p[L.P_BDR] = 1.0 - v["effect_backdrive_efficiency", "ratio"]
    p[L.P_IRON_H] = v["effect_iron_loss", "hysteresis_w"] / fx.W_REF_IRON
    p[L.P_IRON_E] = v["effect_iron_loss", "eddy_w"] / fx.W_REF_IRON**2
    p[L.P_UTH] = v["effect_inverter_drop", "u_th_v"]
    p[L.P_RON] = v["effect_inverter_drop", "r_on_ohm"]
    p[L.P_ESW] = v["effect_inverter_drop", "e_sw_uj"] * 1e-6 / (fx.V_REF_SW * fx.I_REF_SW)
    p[L.P_FPWM] = v["electronics", "pwm_frequency"]
    rs = v["effect_source_resistance", "r_source_ohm"]
    p[L.P_RS] = rs
    p[L.P_CLINK] = fx.DC_LINK_SHARE * v["supply", "bus_capacitance"] if rs > 0.0 else 0.0
    p[L.P_BAND_F] = v["effect_friction_band", "force_n"]
    p[L.P_BAND_LO] = 1e-3 * v["effect_friction_band", "from_mm"]
    p[L.P_BAND_HI] = 1e-3 * v["effect_friction_band", "to_mm"]
    p[L.P_BL] = 0.5e-3 * v["effect_backlash", "backlash_mm"]
    p[L.P_JMS] = (v["motor", "rotor_inertia"] + v["transmission", "gearbox_inertia"]
                  + v["transmission", "screw_inertia"] / tau_g**2)
