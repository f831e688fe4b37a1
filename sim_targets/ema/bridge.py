"""The EMA's motor and bridge on one smooth piece: back-EMF shapes, the sectors of eq. 7-9,
the gate pattern of seed 000 Table 1, the legs' freewheel diodes, and the right-hand side of
the winding and shaft equations. Inlined helpers of ``kernel.advance``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .effect_physics import iron_torque, rod_case_torque, stribeck_torque
from .layout import (
    P_B,
    P_BRK,
    P_INV_L,
    P_IRON_E,
    P_IRON_H,
    P_KE,
    P_R,
    P_RON,
    P_TC,
    P_WS,
)

SIX_OVER_PI = 6.0 / math.pi

# Conducting pair per 60-degree sector of eq. 7-9 for positive torque: the phase whose
# demand shape is +1 and the one at -1 (sector q spans s = 2q+1 .. 2q+3 in 30-degree units).
PAIR_POS = np.array([0, 0, 1, 1, 2, 2], dtype=np.int64)
PAIR_NEG = np.array([1, 2, 2, 0, 0, 1], dtype=np.int64)


# All kernels use numba's "numpy" error model: a division by zero would give inf rather
# than raise, which removes a branch per division. Every divisor here (L, J_tot, eta, the
# conducting-leg count, a nonzero speed) is nonzero by construction or by parameter checks.
# Helpers take and return scalars only: a numba call that passes arrays pays reference
# counting on each of them (~70 ns per call measured here), which would dominate a grid step.


@njit(cache=True, error_model="numpy")
def trapezoid(s):
    """Back-EMF shape of phase a at electrical angle ``s`` in 30-degree units, 0 <= s < 12.

    Flat +1 over 30-150 deg, -1 over 210-330 deg, linear between: the derivative of the
    triangular flux shape function (seed eq. 1-3).
    """
    if s < 1.0:
        return s
    if s < 5.0:
        return 1.0
    if s < 7.0:
        return 6.0 - s
    if s < 11.0:
        return -1.0
    return s - 12.0


@njit(cache=True, error_model="numpy")
def elec_angle(theta, nd):
    """Electrical angle of shaft angle ``theta`` in 30-degree units, reduced to [0, 12)."""
    s = nd * theta * SIX_OVER_PI
    s -= 12.0 * np.floor(s / 12.0)
    if s >= 12.0:  # guard the rounding of floor for s just below a multiple of 12
        s -= 12.0
    return s


@njit(cache=True, error_model="numpy")
def shapes(s):
    """The three trapezoid shapes at ``s`` (phase b lags a by 120 deg, c leads it)."""
    sb = s - 4.0
    if sb < 0.0:
        sb += 12.0
    sc = s + 4.0
    if sc >= 12.0:
        sc -= 12.0
    return trapezoid(s), trapezoid(sb), trapezoid(sc)


@njit(cache=True, error_model="numpy")
def sector(s):
    """Sector 0..5 of eq. 7-9 at the true electrical angle (sector q covers s in
    [2q+1, 2q+3)). The ACU only knows the one its Hall sensors give (``hall.hall_sector``),
    which is this one when the sensors are aligned."""
    s1 = s - 1.0
    if s1 < 0.0:
        s1 += 12.0
    q = int(s1 * 0.5)
    return 5 if q > 5 else q


@njit(cache=True, error_model="numpy")
def time_to_boundary(s, ds_dt):
    """Time until the electrical angle reaches the next odd 30-degree line (sector edge)."""
    if ds_dt > 0.0:
        return (2.0 * np.floor((s - 1.0) * 0.5) + 3.0 - s) / ds_dt
    if ds_dt < 0.0:
        prv = 2.0 * np.ceil((s - 1.0) * 0.5) - 1.0
        if prv >= s:
            prv -= 2.0
        return (prv - s) / ds_dt
    return 1e30


@njit(cache=True, error_model="numpy")
def leg_start(forced, vf, hi, i):
    """(conducting, terminal voltage) of a leg from its gate state and current.

    A forced leg (switch on) is tied to ``vf``. An off leg conducts through its diodes:
    current into the motor comes from the low rail (0 V), current out of it goes to the
    upper rail ``hi``; with zero current it floats (then :func:`leg_open` decides)."""
    if forced:
        return 1, vf
    if i > 0.0:
        return 1, 0.0
    if i < 0.0:
        return 1, hi
    return 0, 0.0


@njit(cache=True, error_model="numpy")
def leg_open(c, v, hi, voc):
    """A floating leg starts conducting when its open voltage ``voc`` leaves the rails."""
    if c == 1:
        return 1, v, 0
    if voc > hi:
        return 1, hi, 1
    if voc < 0.0:
        return 1, 0.0, 1
    return 0, 0.0, 0


@njit(cache=True, error_model="numpy")
def resolve(fa, fb, fc, vfa, vfb, vfc, ha, hb, hc, ia, ib, ic, ea, eb, ec):
    """Which legs conduct and at what terminal voltage.

    Gates: ``f*`` forced (switch on) with voltage ``vf*``, else off with diode upper rail
    ``h*``. Returns ``(ca, cb, cc, va, vb, vc)``."""
    ca, va = leg_start(fa, vfa, ha, ia)
    cb, vb = leg_start(fb, vfb, hb, ib)
    cc, vc = leg_start(fc, vfc, hc, ic)
    n = ca + cb + cc
    if n == 0:
        # All legs floating: the diodes rectify once a line EMF exceeds the upper rail;
        # the highest-EMF phase feeds the upper rail, the lowest draws from the low rail.
        kmax = 0 if (ea >= eb and ea >= ec) else (1 if eb >= ec else 2)
        kmin = 0 if (ea < eb and ea < ec) else (1 if eb < ec else 2)
        emax = ea if kmax == 0 else (eb if kmax == 1 else ec)
        emin = ea if kmin == 0 else (eb if kmin == 1 else ec)
        hmax = ha if kmax == 0 else (hb if kmax == 1 else hc)
        if kmax == kmin or emax - emin <= hmax:
            return 0, 0, 0, 0.0, 0.0, 0.0
        ca, va = (1, ha) if kmax == 0 else ((1, 0.0) if kmin == 0 else (0, 0.0))
        cb, vb = (1, hb) if kmax == 1 else ((1, 0.0) if kmin == 1 else (0, 0.0))
        cc, vc = (1, hc) if kmax == 2 else ((1, 0.0) if kmin == 2 else (0, 0.0))
    for _ in range(2):
        n = ca + cb + cc
        if n == 3:
            break
        if n == 1:
            vn = ca * (va - ea) + cb * (vb - eb) + cc * (vc - ec)
        else:
            vn = (ca * (va - ea) + cb * (vb - eb) + cc * (vc - ec)) / n
        ca, va, cha = leg_open(ca, va, ha, vn + ea)
        cb, vb, chb = leg_open(cb, vb, hb, vn + eb)
        cc, vc, chc = leg_open(cc, vc, hc, vn + ec)
        if cha + chb + chc == 0:
            break
    if ca + cb + cc == 1:  # one leg alone carries no current
        return 0, 0, 0, 0.0, 0.0, 0.0
    return ca, cb, cc, va, vb, vc


@njit(cache=True, error_model="numpy")
def leg_rails(forced, vf, hi):
    """(rail for current into the motor, rail for current out of it) of a leg: a switch
    that is on conducts both ways to ``vf``; an off leg through its diodes, from the low
    rail (0 V) or to the upper rail ``hi``."""
    if forced:
        return vf, vf
    return 0.0, hi


@njit(cache=True, error_model="numpy")
def drop_start(lo, up, i, uth):
    """(conducting, rail, drop) of a leg carrying ``i`` with devices of threshold ``uth``:
    its terminal sits at ``rail - drop`` (less ``R_on i``, in :func:`rhs`)."""
    if i > 0.0:
        return 1, lo, uth
    if i < 0.0:
        return 1, up, -uth
    return 0, 0.0, 0.0


@njit(cache=True, error_model="numpy")
def drop_open(c, v, d, lo, up, voc, uth):
    """A non-conducting leg starts conducting when its open voltage ``voc`` leaves the
    band its devices block: below ``lo - uth`` or above ``up + uth``."""
    if c == 1:
        return 1, v, d, 0
    if voc > up + uth:
        return 1, up, -uth, 1
    if voc < lo - uth:
        return 1, lo, uth, 1
    return 0, 0.0, 0.0, 0


@njit(cache=True, error_model="numpy")
def resolve_drop(fa, fb, fc, vfa, vfb, vfc, ha, hb, hc, ia, ib, ic, ea, eb, ec, uth):
    """:func:`resolve` with conducting devices that drop ``uth`` (inverter_drop effect).

    Every device, switch or diode, drops ``U_th`` against its current (seed 001 eq. 8;
    ``R_on`` is in :func:`rhs`), so a leg whose current reaches zero blocks until its open
    voltage leaves ``[lo - U_th, up + U_th]``, a switch that is on included (a bridge of
    switches with antiparallel diodes: the current reverses through the other device,
    after the same threshold). Returns ``(ca, cb, cc, va, vb, vc, da, db, dc)``: rails and
    drops of the conducting legs."""
    loa, upa = leg_rails(fa, vfa, ha)
    lob, upb = leg_rails(fb, vfb, hb)
    loc, upc = leg_rails(fc, vfc, hc)
    ca, va, da = drop_start(loa, upa, ia, uth)
    cb, vb, db = drop_start(lob, upb, ib, uth)
    cc, vc, dc = drop_start(loc, upc, ic, uth)
    if ca + cb + cc == 0:
        # Nothing conducts: a pair starts once some line EMF overcomes the two devices,
        # current out of the motor where e - up is highest, into it where e - lo is lowest.
        xa, xb, xc = ea - upa, eb - upb, ec - upc
        ya, yb, yc = ea - loa, eb - lob, ec - loc
        kmax = 0 if (xa >= xb and xa >= xc) else (1 if xb >= xc else 2)
        kmin = 0 if (ya < yb and ya < yc) else (1 if yb < yc else 2)
        xm = xa if kmax == 0 else (xb if kmax == 1 else xc)
        ym = ya if kmin == 0 else (yb if kmin == 1 else yc)
        if kmax == kmin or xm - ym <= 2.0 * uth:
            return 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        if kmax == 0:
            ca, va, da = 1, upa, -uth
        elif kmin == 0:
            ca, va, da = 1, loa, uth
        if kmax == 1:
            cb, vb, db = 1, upb, -uth
        elif kmin == 1:
            cb, vb, db = 1, lob, uth
        if kmax == 2:
            cc, vc, dc = 1, upc, -uth
        elif kmin == 2:
            cc, vc, dc = 1, loc, uth
    for _ in range(2):
        n = ca + cb + cc
        if n == 3:
            break
        vn = (ca * (va - da - ea) + cb * (vb - db - eb) + cc * (vc - dc - ec)) / n
        ca, va, da, cha = drop_open(ca, va, da, loa, upa, vn + ea, uth)
        cb, vb, db, chb = drop_open(cb, vb, db, lob, upb, vn + eb, uth)
        cc, vc, dc, chc = drop_open(cc, vc, dc, loc, upc, vn + ec, uth)
        if cha + chb + chc == 0:
            break
    if ca + cb + cc == 1:  # one leg alone carries no current
        return 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return ca, cb, cc, va, vb, vc, da, db, dc


@njit(cache=True, error_model="numpy", inline="always")
def drag(w, p):
    """Torques against the shaft's motion [N m]: ``(friction, iron loss)``. Friction is
    Coulomb (linear below the stiction speed) + viscous (+ the friction effect's Stribeck
    breakaway); the iron loss is the iron_loss effect's (0 when it is off)."""
    sat = w / p[P_WS]
    if sat > 1.0:
        sat = 1.0
    elif sat < -1.0:
        sat = -1.0
    t_fr = p[P_TC] * sat + p[P_B] * w
    if p[P_BRK] != 0.0:
        t_fr += stribeck_torque(w, p[P_BRK], p[P_WS])
    t_ir = 0.0
    if p[P_IRON_H] != 0.0 or p[P_IRON_E] != 0.0:
        t_ir = iron_torque(w, p[P_IRON_H], p[P_IRON_E], p[P_WS])
    return t_fr, t_ir


# Inlined at numba's level: with the effect terms rhs outgrew LLVM's inlining threshold
# and became a call (twice per piece, 24 arguments, a 13-tuple back), which made the
# nominal switching kernel ~1.6x slower than before the library; inlined, it is ~1.1-1.2x.
@njit(cache=True, error_model="numpy", inline="always")
def rhs(w, ia, ib, fa, fb, fc, p, ca, cb, cc, va, vb, vc, da, db, dc, t_ideal, t_lock, t_band,
        eta, eta_b, jtot, djdth, held, t_brake):
    """Right-hand side on a smooth piece, given the back-EMF shapes ``f*`` at the shaft
    angle.

    Legs: ``c*`` conducting, ``v*`` the rail each connects its phase to [V], ``d*`` the
    threshold drop of its device against the current (``U_th sign(i)``, inverter_drop;
    0 otherwise); every conducting device also has ``P_RON`` in series. Shaft:
    ``t_ideal`` the external load's torque k_x F [N m]; ``t_lock`` the latch's torque
    magnitude k_x F_lock and ``t_band`` the friction band's k_x F_band
    (effect_physics.rod_case_torque gives their signs); ``eta`` the
    efficiency when the motor drives the load and ``eta_b`` when the load drives the
    motor. ``held``: the brake holds the shaft at rest; ``t_brake`` [N m]: the brake's
    torque while it is engaged and the shaft still turns (0 when released).

    Returns d/dt of (ia, ib, w, th), then the powers [W]: (P_in drawn from the bus,
    P_cu, P_fric, P_eta, P_rod, P_brake, P_iron, P_lock, P_cond)."""
    ke, r = p[P_KE], p[P_R]
    ron = p[P_RON]
    rr = r + ron
    ea = ke * w * fa
    eb = ke * w * fb
    ec = ke * w * fc
    ic = -ia - ib
    n = ca + cb + cc
    dia = 0.0
    dib = 0.0
    p_in = 0.0
    if n >= 2:
        # Star point voltage from the conducting legs (their currents sum to zero).
        vn = (ca * (va - da - ea - rr * ia) + cb * (vb - db - eb - rr * ib)
              + cc * (vc - dc - ec - rr * ic)) / n
        inv_l = p[P_INV_L]
        dia = ca * (va - da - vn - rr * ia - ea) * inv_l
        dib = cb * (vb - db - vn - rr * ib - eb) * inv_l
        # Power from the bus: each conducting leg takes its current from its rail.
        p_in = ca * va * ia + cb * vb * ib + cc * vc * ic
    p_cu = r * (ia * ia + ib * ib + ic * ic)
    # Inverter conduction loss (zero unless inverter_drop is on): only conducting legs
    # carry current, and d* is 0 in the others.
    p_cond = da * ia + db * ib + dc * ic + ron * (ia * ia + ib * ib + ic * ic)
    if held:
        return dia, dib, 0.0, 0.0, p_in, p_cu, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, p_cond
    t_m = ke * (fa * ia + fb * ib + fc * ic)
    # Transmission: the load's torque is reduced by eta when it drives the motor and
    # amplified by 1/eta when the motor drives it (seed eq. 15, power-flow direction).
    # The latch and the friction band act on the rod too (between rod and case), so they
    # go through the screw.
    tl = 0.0
    t_tot = t_ideal
    if t_lock != 0.0 or t_band != 0.0:
        tl = rod_case_torque(t_lock, t_band, w, p[P_WS])
        t_tot = t_ideal + tl
    p_tot = t_tot * w
    t_load = t_tot * eta_b if p_tot > 0.0 else t_tot / eta
    t_fr, t_ir = drag(w, p)
    # Lagrange term of the position-dependent inertia (eq. 16 via h_a): eq. 14 omits it;
    # it is tiny but keeps kinetic energy exact, so the energy balance closes.
    # The engaged brake: a dry-friction torque against the motion until the shaft stops
    # (the kernel then holds it); it exceeds any load torque of the plan at the shaft.
    t_br = t_brake if w > 0.0 else -t_brake
    dw = (t_m + t_load - t_fr - t_ir - t_br - 0.5 * djdth * w * w) / jtot
    return (dia, dib, dw, w, p_in, p_cu, t_fr * w, p_tot - t_load * w, t_ideal * w, t_br * w,
            t_ir * w, -tl * w, p_cond)


@njit(cache=True, error_model="numpy")
def gate(k, kp, kn, chopped_on, hn, vdc):
    """CDM gate state of leg ``k`` (seed Table 1): ``(forced, forced voltage, diode rail)``.

    Leg ``kp``: high side on. Leg ``kn``: low side chopped (forced to 0 V while on; in the
    averaged bridge its upper rail is the off-time share ``hn``). Other leg: all off."""
    if k == kp:
        return True, vdc, vdc
    if k == kn:
        return chopped_on, 0.0, hn
    return False, 0.0, vdc


@njit(cache=True, error_model="numpy")
def crossing(forced, c, i0, i1):
    """Fraction of a piece at which a diode leg's current reaches zero (1.0 if it doesn't)."""
    if forced or c == 0 or i0 * i1 >= 0.0:
        return 1.0
    return i0 / (i0 - i1)
