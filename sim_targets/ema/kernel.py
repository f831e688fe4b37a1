"""Compiled EMA plant kernels: BLDC motor, bridge with freewheel diodes, mechanics.

One kernel, two fidelities from one parameter set:

* **switching** (``averaged=False``): the bridge switches; each low-side PWM edge is hit
  exactly inside its 1 us grid step (the step is split at the edge), so duty is not
  quantised to the step.
* **averaged** (``averaged=True``): the PWM'd leg is replaced by its duty-averaged
  voltage; a larger grid step (50 us) is allowed.

In both, the grid step is also split where the rotor crosses a 60-degree sector boundary
(commutation and the corners of the trapezoidal back-EMF are hit exactly) and where a
diode leg's current reaches zero, so between events the right-hand side is smooth.

Integrator: explicit midpoint (RK2) on the smooth pieces between events, chosen over the
DESIGN's RK4 because the error that dominates a fixed-step switching model is event timing
(PWM edges and commutations falling between grid points), not the order of the method.
With events located exactly, the local error of RK2 on a 1 us piece is ~(h/tau_e)^3 with
tau_e = L/R = 0.8 ms, and RK4 would cost twice as much for nothing visible. Measured by
``hil bench plant`` over 2 s of nominal extension against a 0.1 us-step run: 1e-6 mm in
position and 1e-4 % in speed at 1 us; still 1e-4 mm and 0.002 % on a 5 us grid.

Bridge model (seed 000 Table 1, Fig. 5): each leg is either *forced* (a MOSFET on: the
terminal is tied to its rail, current may flow either way) or *off*, in which case its
freewheel diodes decide: current into the motor flows from the low rail, current out of
the motor flows to the high rail, and with zero current the leg floats while its open
voltage stays between the rails. This is what lets a chopped or floating phase commutate
and regenerate as in a real bridge.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .firmware import acu_sample, move_direction
from .layout import (
    ACU_DOWN,
    ACU_HALTED,
    ACU_UP,
    DRIVE_CDM,
    DRIVE_GROUNDED,
    LOAD_BENCH_EXTERNAL,
    LOAD_IDEAL,
    LOAD_SERVO,
    P_AC,
    P_B,
    P_BCY,
    P_BETA,
    P_CBUS,
    P_CBYP,
    P_CLC,
    P_CLEAK,
    P_DPLAM,
    P_ETA0,
    P_ETAINF,
    P_GCV,
    P_H,
    P_INV_L,
    P_INV_SIGF,
    P_INV_TCV,
    P_IRATED,
    P_ISINK,
    P_JBENCH,
    P_KE,
    P_KLC,
    P_KV,
    P_KX,
    P_MCY,
    P_ND,
    P_PI_STEPS,
    P_PMAX,
    P_PS,
    P_PT,
    P_PWM_STEPS,
    P_R,
    P_STROKE,
    P_TAB_INV_DX,
    P_TAB_N,
    P_TAU_RMS,
    P_TC,
    P_V0,
    P_WS,
    P_WV,
    P_YMAX,
    P_YMIN,
    P_ZV,
    R_ACU,
    R_DRIVE,
    R_FAVG,
    R_FEXT,
    R_IA,
    R_IB,
    R_IC,
    R_IDC,
    R_IRMS,
    R_ISUP,
    R_P1,
    R_P2,
    R_REG,
    R_SPEED_RPM,
    R_T,
    R_VALVE,
    R_VDC,
    R_VDEM,
    R_WDEM_RPM,
    R_X_MM,
    R_XV,
    R_YCY_MM,
    REG_CC,
    REG_CV,
    REG_OFF,
    REG_PL,
    REG_UNREG,
    S_ACU,
    S_DRIVE,
    S_ECU,
    S_EETA,
    S_EFR,
    S_EIN,
    S_EROD,
    S_ESTOP,
    S_ESUP,
    S_FEXT,
    S_FINT,
    S_FINT_MARK,
    S_IA,
    S_IB,
    S_IDC,
    S_IMS,
    S_ISUP,
    S_ISUPI,
    S_LC_DJ,
    S_LC_ETA,
    S_LC_J,
    S_LC_KEY,
    S_LC_POS,
    S_P1,
    S_P2,
    S_QBR,
    S_QBR_MARK,
    S_QSUP,
    S_QSUP_MARK,
    S_REG,
    S_STEP,
    S_T,
    S_TCDM,
    S_TGND,
    S_TH,
    S_VBUS,
    S_VCY,
    S_VDEM,
    S_VV,
    S_W,
    S_WDEM,
    S_XV,
    S_YCY,
    SUPPLY_MODEL,
    T_DJDX,
    T_F1G,
    T_JTOT,
    U_BYPASS,
    U_FEXT,
    U_ISET,
    U_LOAD_MODE,
    U_NZ,
    U_SUPPLY_MODE,
    U_SUPPLY_ON,
    U_VALVE,
    U_VDC,
    U_VSET,
)

SIX_OVER_PI = 6.0 / math.pi
RPM = 60.0 / (2.0 * math.pi)

# Conducting pair per 60-degree sector of eq. 7-9 for positive torque: the phase whose
# demand shape is +1 and the one at -1 (sector q spans s = 2q+1 .. 2q+3 in 30-degree units).
PAIR_POS = np.array([0, 0, 1, 1, 2, 2], dtype=np.int64)
PAIR_NEG = np.array([1, 2, 2, 0, 0, 1], dtype=np.int64)

# Guard: at most this many smooth pieces per grid step (events are a few per step at most;
# past the guard the rest of the step is taken in one piece).
MAX_PIECES = 64

# All kernels use numba's "numpy" error model: a division by zero would give inf rather
# than raise, which removes a branch per division. Every divisor here (L, J_tot, eta, the
# conducting-leg count, a nonzero speed) is nonzero by construction or by parameter checks.
# Helpers take and return scalars only: a numba call that passes arrays pays reference
# counting on each of them (~70 ns per call measured here), which would dominate a 1 us step.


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
    """Hall sector 0..5 of eq. 7-9 (sector q covers s in [2q+1, 2q+3))."""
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
def rhs(w, ia, ib, fa, fb, fc, p, ca, cb, cc, va, vb, vc, t_ideal, eta, jtot, djdth, locked):
    """Right-hand side on a smooth piece, given the back-EMF shapes ``f*`` at the shaft
    angle: d/dt of (ia, ib, w, th), then the powers (P_in, P_cu, P_fric, P_eta, P_rod) [W]."""
    ke, r = p[P_KE], p[P_R]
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
        vn = (ca * (va - ea - r * ia) + cb * (vb - eb - r * ib) + cc * (vc - ec - r * ic)) / n
        inv_l = p[P_INV_L]
        dia = ca * (va - vn - r * ia - ea) * inv_l
        dib = cb * (vb - vn - r * ib - eb) * inv_l
        p_in = ca * va * ia + cb * vb * ib + cc * vc * ic
    p_cu = r * (ia * ia + ib * ib + ic * ic)
    if locked:
        return dia, dib, 0.0, 0.0, p_in, p_cu, 0.0, 0.0, 0.0
    t_m = ke * (fa * ia + fb * ib + fc * ic)
    # Transmission: the load's torque is reduced by eta when it drives the motor and
    # amplified by 1/eta when the motor drives it (seed eq. 15, power-flow direction).
    p_rod = t_ideal * w
    t_load = t_ideal * eta if p_rod > 0.0 else t_ideal / eta
    sat = w / p[P_WS]
    if sat > 1.0:
        sat = 1.0
    elif sat < -1.0:
        sat = -1.0
    t_fr = p[P_TC] * sat + p[P_B] * w
    # Lagrange term of the position-dependent inertia (eq. 16 via h_a): eq. 14 omits it;
    # it is tiny but keeps kinetic energy exact, so the energy balance closes.
    dw = (t_m + t_load - t_fr - 0.5 * djdth * w * w) / jtot
    return dia, dib, dw, w, p_in, p_cu, t_fr * w, p_rod - t_load * w, p_rod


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


@njit(cache=True, error_model="numpy", inline="always")
def orifice(dp, dp_lam):
    """sign(dp) * sqrt(|dp|) of turbulent orifice flow, made linear below ``dp_lam`` so
    that the flow stays differentiable (and the integration non-stiff) at dp = 0."""
    a = abs(dp)
    if a < dp_lam:
        return dp / math.sqrt(dp_lam)
    return math.copysign(math.sqrt(a), dp)


@njit(cache=True, error_model="numpy", inline="always")
def servo_rhs(xv, vv, p1, p2, y, vy, f_lc, u_valve, c_ab, p):
    """Hydraulic load servo (DESIGN.md 5): d/dt of (x_v, v_v, p_A, p_B, y, v_y).

    Spool: second order, ``x_v'' = w_v^2 (u - x_v) - 2 z w_v x_v'``. Four-way critically
    centred valve, ``Q = K_v x_v sqrt(dp)`` per metering land. Double-rod cylinder, chamber
    A pushes the rod in the extension direction; each chamber ``p' = beta/V (Q -+ A v_y)``
    with a laminar path A -> B of conductance ``c_ab`` (internal leakage, plus the bypass
    valve when it is open). The piston carries ``-f_lc``, the load cell's reaction."""
    wv = p[P_WV]
    dvv = wv * wv * (u_valve - xv) - 2.0 * p[P_ZV] * wv * vv
    kv = p[P_KV] * xv
    dpl = p[P_DPLAM]
    if xv >= 0.0:  # P -> A, B -> T
        q1 = kv * orifice(p[P_PS] - p1, dpl)
        q2 = -kv * orifice(p2 - p[P_PT], dpl)
    else:  # A -> T, P -> B
        q1 = kv * orifice(p1 - p[P_PT], dpl)
        q2 = -kv * orifice(p[P_PS] - p2, dpl)
    a = p[P_AC]
    ql = c_ab * (p1 - p2)
    v1 = p[P_V0] + a * (y - p[P_YMIN])
    v2 = p[P_V0] + a * (p[P_YMAX] - y)
    dp1 = p[P_BETA] * (q1 - a * vy - ql) / v1
    dp2 = p[P_BETA] * (q2 + a * vy + ql) / v2
    dvy = (a * (p1 - p2) - f_lc - p[P_BCY] * vy) / p[P_MCY]
    return vv, dvv, dp1, dp2, vy, dvy


@njit(cache=True, error_model="numpy", inline="always")
def supply_rhs(v, integ, i_bridge, vset, iset, on, p):
    """HP 6032A output stage on the DC bus: ``(dV/dt, d(integral)/dt, i_out, regulation)``.

    A PI voltage regulator asks for a current; it is clipped to the current limit
    ``min(ISET, rating, P_max / V)`` (CC, or the 1 kW autoranging envelope) and to the
    down-programmer's small sink current (the unit cannot absorb regenerated power).
    The bus capacitance integrates the difference with the bridge's current. Output off
    (OUT 0, or after an OV or foldback trip) programs 0 V and 0 A: the down-programmer
    then discharges the bus at its sink current."""
    c = p[P_CBUS]
    if not on:
        vset = 0.0
        iset = 0.0
    e = vset - v
    i_pl = min(p[P_IRATED], p[P_PMAX] / max(v, 0.5))
    i_hi = min(iset, i_pl)
    i_lo = -p[P_ISINK]
    i_cmd = p[P_GCV] * e + integ
    dint = p[P_GCV] * e * p[P_INV_TCV]
    reg = REG_CV
    i = i_cmd
    if i_cmd > i_hi:
        i = i_hi
        reg = REG_CC if iset <= i_pl else REG_PL
        if dint > 0.0:
            dint = 0.0  # anti-windup: a limited regulator stops integrating
    elif i_cmd < i_lo:
        i = i_lo
        reg = REG_UNREG
        if dint < 0.0:
            dint = 0.0
    if not on:
        reg = REG_OFF
    return (i - i_bridge) / c, dint, i, reg


@njit(cache=True, error_model="numpy")
def advance(x, p, tab, u, n_steps, rec, rec_every, rec_row, averaged):
    """Integrate ``n_steps`` grid steps of ``p[P_H]``; write a record row every ``rec_every``
    steps into ``rec`` from row ``rec_row`` on. Returns the next free record row."""
    h = p[P_H]
    nd = p[P_ND]
    kx = p[P_KX]
    ke = p[P_KE]
    stroke = p[P_STROKE]
    pi_steps = int(p[P_PI_STEPS])
    pwm_steps = int(p[P_PWM_STEPS])
    tab_n = int(p[P_TAB_N])
    inv_dx = p[P_TAB_INV_DX]
    rms_a = h / p[P_TAU_RMS]
    step = int(x[S_STEP])
    # Countdown counters instead of an integer modulo per step.
    pi_left = (pi_steps - step % pi_steps) % pi_steps  # steps until the next ACU sample
    pwm_j = step % pwm_steps
    rec_left = rec_every - step % rec_every
    th = x[S_TH]
    w = x[S_W]
    ia = x[S_IA]
    ib = x[S_IB]
    pos_load = x[S_LC_POS]
    last_key = x[S_LC_KEY]
    f_ext = x[S_FEXT]
    jtot = x[S_LC_J]
    djdth = x[S_LC_DJ]
    eta = x[S_LC_ETA]
    t_ideal = -kx * f_ext
    # Hydraulic load servo and modelled supply: integrated on the same pieces as the EMA.
    servo = u[U_LOAD_MODE] == LOAD_SERVO
    sup = u[U_SUPPLY_MODE] == SUPPLY_MODEL
    klc = p[P_KLC]
    clc = p[P_CLC]
    u_valve = min(max(u[U_VALVE], -1.0), 1.0)
    c_ab = p[P_CLEAK] + (p[P_CBYP] if u[U_BYPASS] > 0.5 else 0.0)
    xv = x[S_XV]
    vv = x[S_VV]
    p1 = x[S_P1]
    p2 = x[S_P2]
    ycy = x[S_YCY]
    vcy = x[S_VCY]
    vbus = x[S_VBUS]
    sup_i = x[S_ISUPI]
    vset = u[U_VSET]
    iset = u[U_ISET]
    sup_on = u[U_SUPPLY_ON] > 0.5
    reg = x[S_REG]
    if servo:
        jtot = p[P_JBENCH]  # the leg is not on the bench: the cylinder is the load
        djdth = 0.0
    # Stage values of the servo and supply (typed here; only read when their flag is set).
    h1 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    s1 = (0.0, 0.0, 0.0, 0.0)
    f2 = 0.0
    for _ in range(n_steps):
        if pi_left == 0:
            x[S_TH] = th
            x[S_W] = w
            acu_sample(x, p, u)
            pi_left = pi_steps
        pi_left -= 1
        vdc = vbus if sup else u[U_VDC]
        inv_vdc = 1.0 / vdc if vdc > 0.0 else 0.0  # a dead bus carries no bridge current
        acu = x[S_ACU]
        drive = x[S_DRIVE]
        # electromagnetic brake holds the shaft
        locked = acu == ACU_UP or acu == ACU_DOWN or acu == ACU_HALTED
        d = move_direction(acu)
        duty = 0.0
        if drive == DRIVE_CDM and vdc > 0.0:
            duty = min(max(x[S_VDEM] / vdc, 0.0), 1.0)

        # Load, inertia and efficiency: refreshed when the rod has moved 1 um or the load
        # input changed. F_1g changes by < 0.01 N per um, so this is exact to the table's
        # own accuracy and saves an exp() and three interpolations on most steps.
        pos = -kx * th
        if servo:
            # Load-cell force, + tensile on the EMA rod (x_a = -kx th, v_a = -kx w).
            f_ext = klc * (ycy - pos) + clc * (vcy + kx * w)
            eta = p[P_ETAINF] + (p[P_ETA0] - p[P_ETAINF]) * math.exp(
                -abs(f_ext) * p[P_INV_SIGF])
            t_ideal = -kx * f_ext
        elif u[U_LOAD_MODE] == LOAD_IDEAL:
            load_key = u[U_NZ]
        else:
            load_key = u[U_FEXT] + 1e9
        if not servo and (abs(pos - pos_load) > 1e-6 or load_key != last_key):
            pos_load = pos
            last_key = load_key
            fi = pos * inv_dx
            if fi < 0.0:
                fi = 0.0
            elif fi > tab_n - 1.000001:
                fi = tab_n - 1.000001
            i0 = int(fi)
            a = fi - i0
            if u[U_LOAD_MODE] == LOAD_IDEAL:
                f_ext = u[U_NZ] * ((1.0 - a) * tab[i0, T_F1G] + a * tab[i0 + 1, T_F1G])
            else:
                f_ext = u[U_FEXT]
            jtot = (1.0 - a) * tab[i0, T_JTOT] + a * tab[i0 + 1, T_JTOT]
            djdth = -kx * ((1.0 - a) * tab[i0, T_DJDX] + a * tab[i0 + 1, T_DJDX])
            if u[U_LOAD_MODE] == LOAD_BENCH_EXTERNAL:  # no leg on the bench
                jtot = p[P_JBENCH]
                djdth = 0.0
            eta = p[P_ETAINF] + (p[P_ETA0] - p[P_ETAINF]) * math.exp(
                -abs(f_ext) * p[P_INV_SIGF])
            t_ideal = -kx * f_ext  # x_a = -kx * theta: a tensile force turns theta negative

        # PWM of the low-side switch: on for the first duty*T of each carrier period.
        on_left = 0.0
        if not averaged and drive == DRIVE_CDM:
            n_on = duty * pwm_steps
            k_off = int(n_on)
            if pwm_j < k_off:
                on_left = h
            elif pwm_j == k_off:
                on_left = (n_on - k_off) * h
        pwm_j += 1
        if pwm_j == pwm_steps:
            pwm_j = 0

        grounded = (not locked) and drive == DRIVE_GROUNDED
        cdm = (not locked) and drive == DRIVE_CDM
        e_in = 0.0
        t_left = h
        pieces = 0
        while t_left > 0.0:
            pieces += 1
            dt = t_left
            pwm_on = False
            if on_left > 0.0:
                pwm_on = True
                if on_left < dt:
                    dt = on_left
            s = elec_angle(th, nd)
            if not locked and pieces < MAX_PIECES:
                # Land just past the next sector edge: commutation and EMF corners are hit
                # exactly. The 1e-8 overshoot (in 30-degree units) is far above the float
                # resolution of s at any shaft angle, so the edge is always crossed.
                ds_dt = nd * w * SIX_OVER_PI
                tb = time_to_boundary(s, ds_dt)
                if tb < dt:
                    dt = min(tb + 1e-8 / abs(ds_dt), t_left)
            # Gate pattern (seed Table 1): one high side on, one low side chopped, third off.
            if cdm:
                q = sector(s)
                kp_ = PAIR_POS[q] if d > 0.0 else PAIR_NEG[q]
                kn_ = PAIR_NEG[q] if d > 0.0 else PAIR_POS[q]
                hn = (1.0 - duty) * vdc if averaged else vdc
                fn = pwm_on and not averaged
                fa, vfa, ha = gate(0, kp_, kn_, fn, hn, vdc)
                fb, vfb, hb = gate(1, kp_, kn_, fn, hn, vdc)
                fc, vfc, hc = gate(2, kp_, kn_, fn, hn, vdc)
            else:  # Grounded Mode: every low side on; otherwise every switch off
                fa = fb = fc = grounded
                vfa = vfb = vfc = 0.0
                ha = hb = hc = vdc
            ic = -ia - ib
            sa, sb, sc = shapes(s)
            ca, cb, cc, va, vb, vc = resolve(fa, fb, fc, vfa, vfb, vfc, ha, hb, hc, ia, ib, ic,
                                             ke * w * sa, ke * w * sb, ke * w * sc)

            # Explicit midpoint on this smooth piece.
            if servo:
                f1 = klc * (ycy + kx * th) + clc * (vcy + kx * w)
                t_ideal = -kx * f1
                h1 = servo_rhs(xv, vv, p1, p2, ycy, vcy, f1, u_valve, c_ab, p)
            k1 = rhs(w, ia, ib, sa, sb, sc, p, ca, cb, cc, va, vb, vc, t_ideal, eta, jtot,
                     djdth, locked)
            if sup:
                s1 = supply_rhs(vbus, sup_i, k1[4] * inv_vdc, vset, iset, sup_on, p)
            for attempt in range(2):
                hh = 0.5 * dt
                ma, mb, mc = shapes(elec_angle(th + hh * k1[3], nd))
                if servo:
                    # The load-cell force at the midpoint, from both rods' midpoint states:
                    # this is what couples EMA and cylinder inside the step.
                    f2 = (klc * (ycy + hh * h1[4] + kx * (th + hh * k1[3]))
                          + clc * (vcy + hh * h1[5] + kx * (w + hh * k1[2])))
                    t_ideal = -kx * f2
                k2 = rhs(w + hh * k1[2], ia + hh * k1[0], ib + hh * k1[1], ma, mb, mc, p,
                         ca, cb, cc, va, vb, vc, t_ideal, eta, jtot, djdth, locked)
                ia_n = ia + dt * k2[0]
                ib_n = ib + dt * k2[1]
                # A diode leg cannot reverse: shorten the piece (once) to its first zero
                # crossing and open the leg there.
                la = crossing(fa, ca, ia, ia_n)
                lb = crossing(fb, cb, ib, ib_n)
                lc = crossing(fc, cc, ic, -ia_n - ib_n)
                lam = min(la, lb, lc)
                if lam < 0.999 and attempt == 0 and pieces < MAX_PIECES:
                    dt = max(dt * lam, 1e-12)
                    continue
                break
            if cc == 0:
                ib_n = -ia_n  # i_c is derived: keep a floating phase c at exactly zero
            if lam < 1.0:
                if ca + cb + cc == 2:
                    ia_n = 0.0  # the pair's current ends: all three are zero (star)
                    ib_n = 0.0
                elif la == lam:
                    ia_n = 0.0
                elif lb == lam:
                    ib_n = 0.0
                else:
                    ia_n = 0.5 * (ia_n - ib_n)
                    ib_n = -ia_n
            # Rod force over this piece (the midpoint's, as the integration used it).
            x[S_FINT] += dt * (f2 if servo else f_ext)
            if servo:
                h2 = servo_rhs(xv + hh * h1[0], vv + hh * h1[1], p1 + hh * h1[2],
                               p2 + hh * h1[3], ycy + hh * h1[4], vcy + hh * h1[5], f2,
                               u_valve, c_ab, p)
                xv += dt * h2[0]
                vv += dt * h2[1]
                p1 += dt * h2[2]
                p2 += dt * h2[3]
                ycy += dt * h2[4]
                vcy += dt * h2[5]
            if sup:
                s2 = supply_rhs(vbus + hh * s1[0], sup_i + hh * s1[1], k2[4] * inv_vdc, vset,
                                iset, sup_on, p)
                x[S_QSUP] += dt * s2[2]
                x[S_ESUP] += dt * (vbus + hh * s1[0]) * s2[2]
                vbus += dt * s2[0]
                sup_i += dt * s2[1]
                reg = s2[3]
            ia = ia_n
            ib = ib_n
            w += dt * k2[2]
            th += dt * k2[3]
            e_in += dt * k2[4]
            x[S_ECU] += dt * k2[5]
            x[S_EFR] += dt * k2[6]
            x[S_EETA] += dt * k2[7]
            x[S_EROD] += dt * k2[8]
            t_left -= dt
            if pwm_on:
                on_left -= dt
                if on_left < 1e-15:
                    on_left = 0.0
            if t_left < 1e-15:
                t_left = 0.0
        x[S_EIN] += e_in
        if vdc > 0.0:
            x[S_QBR] += e_in / vdc  # the rail is constant over the step

        # End stops at 0 and full stroke: inelastic, the kinetic energy is booked.
        pos = -kx * th
        if pos > stroke or pos < 0.0:
            th = -(stroke if pos > stroke else 0.0) / kx
            if (pos > stroke and w < 0.0) or (pos < 0.0 and w > 0.0):
                x[S_ESTOP] += 0.5 * jtot * w * w
                w = 0.0
        if locked and w != 0.0:
            x[S_ESTOP] += 0.5 * jtot * w * w
            w = 0.0

        if servo:
            # Hard limits: spool travel, cavitation (no pressure below 0 Pa absolute),
            # cylinder end stops far outside the EMA's stroke.
            if xv > 1.0 or xv < -1.0:
                xv = 1.0 if xv > 0.0 else -1.0
                vv = 0.0
            p1 = max(p1, 0.0)
            p2 = max(p2, 0.0)
            if ycy < p[P_YMIN] or ycy > p[P_YMAX]:
                ycy = min(max(ycy, p[P_YMIN]), p[P_YMAX])
                vcy = 0.0
        if sup:
            if not sup_on:
                sup_i = 0.0
            vbus = max(vbus, 0.0)

        ms = (ia * ia + ib * ib + (ia + ib) * (ia + ib)) / 3.0
        x[S_IMS] += (ms - x[S_IMS]) * rms_a
        if not locked and d != 0.0:
            if drive == DRIVE_GROUNDED:
                x[S_TGND] += h
            elif drive == DRIVE_CDM:
                x[S_TCDM] += h
        if servo:  # the load-cell force at the end of the step, for the record
            f_ext = klc * (ycy + kx * th) + clc * (vcy + kx * w)
        x[S_FEXT] = f_ext
        step += 1
        x[S_STEP] = step
        x[S_T] = step * h
        rec_left -= 1
        if rec_left == 0:
            rec_left = rec_every
            # DC bus current averaged over the record interval, as a supply's IOUT reads it
            # (the instantaneous bus current is chopped at the PWM frequency).
            x[S_IDC] = (x[S_QBR] - x[S_QBR_MARK]) / (rec_every * h)
            x[S_QBR_MARK] = x[S_QBR]
            f_avg = (x[S_FINT] - x[S_FINT_MARK]) / (rec_every * h)
            x[S_FINT_MARK] = x[S_FINT]
            if sup:
                x[S_ISUP] = (x[S_QSUP] - x[S_QSUP_MARK]) / (rec_every * h)
                x[S_QSUP_MARK] = x[S_QSUP]
            if rec_row < rec.shape[0]:
                r = rec[rec_row]
                r[R_T] = x[S_T]
                r[R_X_MM] = -kx * th * 1e3
                r[R_SPEED_RPM] = w * RPM
                r[R_IA] = ia
                r[R_IB] = ib
                r[R_IC] = -ia - ib
                r[R_IRMS] = math.sqrt(x[S_IMS])
                r[R_VDEM] = x[S_VDEM]
                r[R_DRIVE] = x[S_DRIVE] if not locked else 0.0
                r[R_ACU] = x[S_ACU]
                r[R_FEXT] = f_ext
                r[R_IDC] = x[S_IDC]
                r[R_VDC] = vbus if sup else vdc
                r[R_WDEM_RPM] = x[S_WDEM] * RPM
                r[R_ISUP] = x[S_ISUP] if sup else x[S_IDC]
                r[R_REG] = reg if sup else REG_CV
                r[R_XV] = xv
                r[R_P1] = p1
                r[R_P2] = p2
                r[R_YCY_MM] = ycy * 1e3
                r[R_VALVE] = u_valve
                r[R_FAVG] = f_avg
                rec_row += 1
    x[S_TH] = th
    x[S_W] = w
    x[S_IA] = ia
    x[S_IB] = ib
    x[S_LC_POS] = pos_load
    x[S_LC_KEY] = last_key
    x[S_LC_J] = jtot
    x[S_LC_DJ] = djdth
    x[S_LC_ETA] = eta
    x[S_XV] = xv
    x[S_VV] = vv
    x[S_P1] = p1
    x[S_P2] = p2
    x[S_YCY] = ycy
    x[S_VCY] = vcy
    x[S_VBUS] = vbus
    x[S_ISUPI] = sup_i
    x[S_REG] = reg
    return rec_row
