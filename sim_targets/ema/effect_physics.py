"""The physics of the effect library (:mod:`.effects`): constants, laws and the compiled
helpers the kernel calls where each effect sits, and the same formulas for recorded data.

Every formula lives here once. The kernel (:mod:`.kernel`, :mod:`.bridge`) calls the
``@njit`` helpers with scalars; :mod:`.params` uses the laws to pack the ``P_*`` slots;
the discrepancy workflow evaluates an effect's contribution to the model's balances from
recorded signals with the ``numpy`` functions at the end ("named terms"), which call the
same helpers element-wise (``np.vectorize`` over the njit functions).

Where each effect acts (signs of seed eq. 13: + extending, a tensile rod force + ):

* ``winding_temperature``: ``R(T) = R0 (1 + 0.00393 (T - 20))`` (seed 001 eq. 11) packed
  into ``P_R``: the winding equations and the copper-loss account use it.
* ``magnet_temperature``: ``ke(T) = ke0 (1 - 0.0012 (T - 20))`` (NdFeB remanence
  -0.12 %/K) packed into ``P_KE``: torque and back-EMF constant together.
* ``friction``: extra Coulomb and viscous torque added to ``P_TC``, ``P_B``; a Stribeck
  breakaway ``T_brk exp(-(w/w_st)^2)`` with ``w_st`` = :data:`W_STRIBECK` (``P_BRK``);
  the whole shaft friction (nominal + extra) times :func:`friction_temperature_factor`.
* ``backdrive_efficiency``: the load torque when the load drives the motor is
  ``t eta r`` instead of ``t eta`` (``P_BDR = 1 - r``).
* ``iron_loss``: ``T = P_h/w_ref sat(w) + P_e/w_ref^2 w`` (``P_IRON_H``, ``P_IRON_E``),
  i.e. ``P_iron(w) = P_h (w/w_ref) + P_e (w/w_ref)^2`` as a torque ``P_iron/w`` (seed
  001 eq. 1), with ``sat`` the Coulomb term's linear regularisation at standstill.
* ``inverter_drop``: every conducting device drops ``U_th + R_on |i|`` against its
  current (``P_UTH``, ``P_RON``; :func:`.bridge.resolve_drop`); switching loss
  ``f_pwm E_sw (v/28 V)(|i|/10 A)`` drawn from the bus while the low side chops
  (``P_ESW``).
* ``source_resistance``: the ACU's DC link (:data:`DC_LINK_SHARE` of the bus
  capacitance) charged through ``R_s`` from the supply terminals (``P_RS``, ``P_CLINK``;
  :func:`link_exchange`).
* ``lock``: a latch between the rod and the EMA case (:func:`lock_force`), in the EMA's
  own force balance; the load cell does not see it.
* ``backlash``: free play between the nut (motor side) and the rod (``P_BL`` = half of
  it); see :mod:`.kernel` for the two-body model and the load-cell dead zone.
* ``friction_band`` (outside the workflow's library, :data:`.effects.OUTSIDE`): a
  friction force on the rod over a band of its travel (:func:`band_force`: a dry or
  damaged stretch of the rod seal or the screw), between rod and case like the latch,
  against the motion in both directions (:func:`rod_case_torque`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .layout import P_BAND_F, P_BAND_HI, P_BAND_LO, P_LOCK_F, P_LOCK_INV_X, P_STROKE

T_REF_C = 20.0  # reference temperature of the nominal parameters [degC]
ALPHA_CU = 0.00393  # temperature coefficient of copper resistance [1/K] (seed 001 eq. 11)
BETA_NDFEB = -0.0012  # temperature coefficient of NdFeB remanence, so of ke [1/K]
# Friction rises when cold, mainly through the lubricant's viscosity (seed 001 section
# 3.2.4, Fig. 7: breakaway and running torque of motor bearings and screw vs temperature).
# The seed's curves are not in the text, so the law is an assumption: exp(-(T - 20)/40 K),
# x2.7 at -20 C, x4.5 at -40 C, x0.61 at 40 C. It scales the whole shaft friction.
FRICTION_TEMP_SCALE_K = 40.0
W_STRIBECK = 20.0  # Stribeck speed [rad/s] at the motor: 190 rpm, 1.3 mm/s at the rod
W_REF_IRON = 5000.0 * 2.0 * math.pi / 60.0  # reference speed of the iron-loss figures
V_REF_SW = 28.0  # switching energy quoted at this bus voltage [V]
I_REF_SW = 10.0  # ... and this switched current [A]
# The ACU's DC-link capacitors as a share of the bus capacitance of the parameter file
# ([supply].bus_capacitance: supply output plus ACU DC link). Assumed: 2 mF of 10 mF, a
# typical electrolytic bank for a 30 A, 28 V drive. It only matters behind a source
# resistance, whose current it smooths (time constant R_s C_link, 0.3 ms at 0.15 ohm).
DC_LINK_SHARE = 0.2


# --- laws packed into parameter slots (params.pack) ------------------------------------

def winding_resistance(r0: float, t_c: float) -> float:
    """Phase resistance [ohm] at winding temperature ``t_c`` [degC] (R0 at 20 C)."""
    return r0 * (1.0 + ALPHA_CU * (t_c - T_REF_C))


def magnet_ke(ke0: float, t_c: float) -> float:
    """Torque and back-EMF constant [V s/rad] at magnet temperature ``t_c`` [degC]."""
    return ke0 * (1.0 + BETA_NDFEB * (t_c - T_REF_C))


def friction_temperature_factor(t_c: float) -> float:
    """Factor on the shaft friction at temperature ``t_c`` [degC]; 1 at 20 C. The law a
    later plan-level ambient temperature is meant to drive (``[effect_friction]
    temperature_c``)."""
    return math.exp(-(t_c - T_REF_C) / FRICTION_TEMP_SCALE_K)


# --- compiled helpers (scalars only: called in every piece of every grid step) --------

@njit(cache=True, error_model="numpy", inline="always")
def regularised_sign(w, ws):
    """sign(w) made linear below ``ws`` (the Coulomb term's standstill regularisation)."""
    s = w / ws
    if s > 1.0:
        return 1.0
    if s < -1.0:
        return -1.0
    return s


@njit(cache=True, error_model="numpy", inline="always")
def stribeck_torque(w, t_brk, ws):
    """Breakaway torque above the Coulomb level [N m], against the motion: largest at
    standstill, ``exp(-(w / W_STRIBECK)^2)`` above it."""
    r = w / W_STRIBECK
    return t_brk * math.exp(-r * r) * regularised_sign(w, ws)


@njit(cache=True, error_model="numpy", inline="always")
def iron_torque(w, t_hyst, b_eddy, ws):
    """Iron-loss torque [N m] at shaft speed ``w`` [rad/s]: hysteresis (constant torque,
    power ~ w) and eddy currents (torque ~ w, power ~ w^2)."""
    return t_hyst * regularised_sign(w, ws) + b_eddy * w


@njit(cache=True, error_model="numpy", inline="always")
def lock_force(x_rod, p):
    """Latch force [N] at rod position ``x_rod`` [m] that opposes a retraction: the unlock
    force at the extended end, falling linearly to 0 over the lock's travel."""
    f = p[P_LOCK_F]
    if f == 0.0:
        return 0.0
    a = 1.0 - (p[P_STROKE] - x_rod) * p[P_LOCK_INV_X]
    if a <= 0.0:
        return 0.0
    return f * min(a, 1.0)


# The friction band's force rises and falls over this much travel at each end [m]: a
# force with no step in position, which the integrator would otherwise have to land on.
BAND_EDGE_M = 2e-3


@njit(cache=True, error_model="numpy", inline="always")
def band_force(x_rod, p):
    """Friction force magnitude [N] of the friction band at rod position ``x_rod`` [m]:
    full between ``P_BAND_LO`` and ``P_BAND_HI``, falling linearly to 0 over
    :data:`BAND_EDGE_M` outside them."""
    f = p[P_BAND_F]
    if f == 0.0:
        return 0.0
    if x_rod < p[P_BAND_LO]:
        a = 1.0 - (p[P_BAND_LO] - x_rod) / BAND_EDGE_M
    elif x_rod > p[P_BAND_HI]:
        a = 1.0 - (x_rod - p[P_BAND_HI]) / BAND_EDGE_M
    else:
        return f
    return f * a if a > 0.0 else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def rod_case_torque(t_lock, t_band, w, ws):
    """Torque at the motor [N m] of the forces between rod and case, from their
    magnitudes ``k_x F``: the latch's (:func:`lock_torque`) and the friction band's,
    against the motion either way (regularised at standstill like the Coulomb term)."""
    tl = lock_torque(t_lock, w, ws) if t_lock != 0.0 else 0.0
    if t_band != 0.0:
        tl -= t_band * regularised_sign(w, ws)
    return tl


@njit(cache=True, error_model="numpy", inline="always")
def lock_torque(t_mag, w, ws):
    """The latch's torque at the motor [N m], + (against a retraction, w < 0), from its
    magnitude ``t_mag = k_x F_lock``; regularised at standstill like the Coulomb term,
    zero while extending (the latch's cam lets the rod in without a force)."""
    s = -w / ws
    if s <= 0.0:
        return 0.0
    return t_mag * min(s, 1.0)


@njit(cache=True, error_model="numpy", inline="always")
def link_exchange(d0, d_inf, tau, dt):
    """Exact relaxation of ``d' = (d_inf - d)/tau`` over ``dt``: ``(d(dt), int d^2 dt)``.

    ``d`` is the voltage across the source resistance (supply terminals minus ACU DC
    link), ``d_inf`` its value for the piece's (constant) currents. Exact for any
    ``tau``, so a small resistance does not make the step unstable."""
    e = math.exp(-dt / tau)
    a = d0 - d_inf
    d1 = d_inf + a * e
    sq = (d_inf * d_inf * dt + 2.0 * d_inf * a * tau * (1.0 - e)
          + 0.5 * a * a * tau * (1.0 - e * e))
    return d1, sq


@njit(cache=True, error_model="numpy", inline="always")
def load_cell_force(ycy, vcy, pos, vel, klc, clc, bl):
    """Load-cell force [N] (+ tensile on the EMA rod) between the cylinder rod (``ycy``,
    ``vcy``) and the EMA's nut (``pos = k_x theta``, ``vel``), through the backlash.

    On the bench the EMA rod (~1 kg) is clamped to the 5 kg piston by the load cell
    (200 N/um): its own mode is at ~2 kHz, far above anything the gap excites, so it is
    taken massless. The free play ``2 bl`` then is a dead zone in series with the load
    cell: no force while the nut is inside the gap, spring and damper once it bears on
    either side. ``bl = 0``: the rigid coupling of the nominal model."""
    if bl == 0.0:
        return klc * (ycy - pos) + clc * (vcy - vel)
    s = ycy - pos
    if s > bl:
        return klc * (s - bl) + clc * (vcy - vel)
    if s < -bl:
        return klc * (s + bl) + clc * (vcy - vel)
    return 0.0


@njit(cache=True, error_model="numpy", inline="always")
def rod_free_accel(wr, t_ideal, t_lock, t_band, j_rod, djdth, ws):
    """The rod side of an open backlash gap: ``(dw_r/dt, rod-case torque)`` [rad/s^2,
    N m] at the motor. It carries the external load, the latch and the friction band; its
    inertia (rod, leg) is position dependent, hence the Lagrange term as in
    :func:`.bridge.rhs`."""
    tl = 0.0
    if t_lock != 0.0 or t_band != 0.0:
        tl = rod_case_torque(t_lock, t_band, wr, ws)
    return (t_ideal + tl - 0.5 * djdth * wr * wr) / j_rod, tl


@njit(cache=True, error_model="numpy", inline="always")
def gap_opens(side, a_motor, a_rod):
    """A closed gap opens when the side in contact would pull rather than push: with the
    nut bearing on the rod in the +x direction (``side`` +1) when the rod, free, would
    accelerate faster in +x than the motor side, free (and mirrored for -1). This is
    the sign of the contact force between two bodies of those free accelerations."""
    return side * (a_motor - a_rod) < 0.0


@njit(cache=True, error_model="numpy", inline="always")
def gap_impact(w, wr, j_motor, j_rod):
    """The gap closes: an inelastic impact of the motor side (``w``, ``j_motor``) and the
    rod side (``wr``, ``j_rod``). Returns the common speed and the kinetic energy lost
    [J] (momentum is kept)."""
    jt = j_motor + j_rod
    w_new = (j_motor * w + j_rod * wr) / jt
    lost = 0.5 * j_motor * w * w + 0.5 * j_rod * wr * wr - 0.5 * jt * w_new * w_new
    return w_new, lost


# The free accelerations are compared without the screw's efficiency between them:
# eta > 0 scales the force the contact transmits but not its sign.


# --- named terms: an effect's contribution from recorded signals (numpy) ---------------
# Units as in the run log: speed [rpm], currents [A], voltages [V], forces [N], mm.

_RPM = 2.0 * math.pi / 60.0
# The Python bodies of the compiled helpers (under NUMBA_DISABLE_JIT=1, as `hil bench
# plant` runs its plain-Python probe, njit returns the function itself: no .py_func).
_v_iron = np.vectorize(getattr(iron_torque, "py_func", iron_torque), otypes=[float])
_v_stribeck = np.vectorize(getattr(stribeck_torque, "py_func", stribeck_torque),
                           otypes=[float])


def iron_loss_torque(speed_rpm, hysteresis_w: float, eddy_w: float, ws: float = 0.5):
    """Iron-loss torque [N m] at the motor shaft for the parameters of ``[effect_iron_loss]``
    (``ws``: the Coulomb regularisation speed [rad/s], [friction] stiction_speed)."""
    w = np.asarray(speed_rpm, dtype=float) * _RPM
    return _v_iron(w, hysteresis_w / W_REF_IRON, eddy_w / W_REF_IRON**2, ws)


def extra_friction_torque(speed_rpm, coulomb_nm: float, viscous_nms: float,
                          breakaway_nm: float, temperature_c: float = T_REF_C,
                          nominal_coulomb_nm: float = 0.0, nominal_viscous_nms: float = 0.0,
                          ws: float = 0.5):
    """Friction torque [N m] that ``[effect_friction]`` adds to the nominal model's: the
    extra terms and, away from 20 C, the temperature factor on the nominal ones too."""
    w = np.asarray(speed_rpm, dtype=float) * _RPM
    k = friction_temperature_factor(temperature_c)
    s = np.clip(w / ws, -1.0, 1.0)
    total = k * ((nominal_coulomb_nm + coulomb_nm) * s + (nominal_viscous_nms + viscous_nms) * w
                 + _v_stribeck(w, breakaway_nm, ws))
    return total - (nominal_coulomb_nm * s + nominal_viscous_nms * w)


def inverter_conduction_power(phase_currents_a, u_th_v: float, r_on_ohm: float,
                              devices_per_leg: float = 1.0):
    """Conduction loss [W] of the bridge: each conducting leg (one device in it) drops
    ``U_th + R_on |i|`` against its current; ``phase_currents_a`` shape (3, n)."""
    i = np.abs(np.asarray(phase_currents_a, dtype=float))
    return devices_per_leg * (u_th_v * i.sum(0) + r_on_ohm * (i * i).sum(0))


def switching_power(vdc_v, pair_current_a, e_sw_uj: float, pwm_hz: float, chopping):
    """Switching loss [W] drawn from the bus while the low side chops (``chopping``: CDM
    with 0 < duty < 1), scaled with the bus voltage and the switched current."""
    e = e_sw_uj * 1e-6 / (V_REF_SW * I_REF_SW)
    return np.where(chopping, pwm_hz * e * np.asarray(vdc_v) * np.abs(pair_current_a), 0.0)


def source_drop_v(idc_a, r_source_ohm: float):
    """Supply terminals minus ACU bus [V] for a DC current [A] (quasi-static)."""
    return r_source_ohm * np.asarray(idc_a, dtype=float)


def lock_force_n(position_mm, speed_rpm, unlock_force_n: float, travel_mm: float,
                 stroke_mm: float):
    """Latch force [N] against a retraction (+, tensile-like) at the recorded rod position
    and speed; 0 while extending or outside the lock's travel."""
    x = np.asarray(position_mm, dtype=float)
    a = np.clip(1.0 - (stroke_mm - x) / travel_mm, 0.0, 1.0)
    return np.where(np.asarray(speed_rpm) < 0.0, unlock_force_n * a, 0.0)


def backlash_offset_mm(rod_force_n, backlash_mm: float):
    """Rod position minus motor-side (ACU) position [mm] when the gap is closed: + half
    the free play under a tensile force (the rod is pulled ahead), - under compression."""
    return np.where(np.asarray(rod_force_n) > 0.0, 0.5 * backlash_mm, -0.5 * backlash_mm)
