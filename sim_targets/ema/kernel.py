"""Compiled EMA plant kernels: BLDC motor, bridge with freewheel diodes, mechanics.

One kernel, two fidelities from one parameter set:

* **switching** (``averaged=False``): the bridge switches; each low-side PWM edge is hit
  exactly inside its 1 us grid step (the step is split at the edge), so duty is not
  quantised to the step.
* **averaged** (``averaged=True``): the PWM'd leg is replaced by its duty-averaged
  voltage; a larger grid step (50 us) is allowed.

In both, the grid step is also split where the rotor crosses a 60-degree sector boundary,
so commutation and the corners of the trapezoidal back-EMF are hit exactly, and between
events the right-hand side is smooth.

Integrator: explicit midpoint (RK2) on the smooth pieces between events. The error that
dominates a fixed-step switching model is event timing (PWM edges and commutations falling
between grid points), not the order of the method: with events located exactly, the local
error of RK2 on a 1 us piece is ~(h/tau_e)^3 with tau_e = L/R = 0.5 ms, far below what RK4
would buy at twice the cost. ``hil bench plant`` checks the result against a 0.1 us RK2
reference.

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
    ACU_DOWN, ACU_UP, DRIVE_CDM, DRIVE_GROUNDED, LOAD_IDEAL, N_REC, P_B, P_ETA0, P_ETAINF,
    P_H, P_INV_L, P_INV_SIGF, P_KE, P_KX, P_ND, P_PI_STEPS, P_PWM_STEPS, P_R, P_STROKE,
    P_TAB_INV_DX, P_TAB_N, P_TAU_RMS, P_TC, P_WS, R_ACU, R_DRIVE, R_FEXT, R_IA, R_IB, R_IC,
    R_IDC, R_IRMS, R_SPEED_RPM, R_T, R_VDC, R_VDEM, R_WDEM_RPM, R_X_MM, S_ACU, S_DRIVE,
    S_ECU, S_EETA, S_EFR, S_EIN, S_EIN_MARK, S_EROD, S_ESTOP, S_FEXT, S_IA, S_IB, S_IDC,
    S_IMS, S_STEP,
    S_T, S_TCDM, S_TGND, S_TH, S_VDEM, S_W, S_WDEM, T_DJDX, T_F1G, T_JTOT, U_FEXT,
    U_LOAD_MODE, U_NZ, U_VDC,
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

# Leg kinds for `resolve`.
LEG_OFF = 0
LEG_FORCED = 1


@njit(cache=True)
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


@njit(cache=True)
def elec_angle(theta, nd):
    """Electrical angle of shaft angle ``theta`` in 30-degree units, reduced to [0, 12)."""
    s = nd * theta * SIX_OVER_PI
    s -= 12.0 * math.floor(s / 12.0)
    if s >= 12.0:  # guard the rounding of floor for s just below a multiple of 12
        s -= 12.0
    return s


@njit(cache=True)
def shapes(s, f):
    """Fill ``f`` with the three trapezoid shapes (phase b lags a by 120 deg, c leads)."""
    f[0] = trapezoid(s)
    sb = s - 4.0
    if sb < 0.0:
        sb += 12.0
    f[1] = trapezoid(sb)
    sc = s + 4.0
    if sc >= 12.0:
        sc -= 12.0
    f[2] = trapezoid(sc)


@njit(cache=True)
def sector(s):
    """Hall sector 0..5 of eq. 7-9 (sector q covers s in [2q+1, 2q+3))."""
    s1 = s - 1.0
    if s1 < 0.0:
        s1 += 12.0
    q = int(s1 * 0.5)
    return 5 if q > 5 else q


@njit(cache=True)
def time_to_boundary(s, ds_dt):
    """Time until the electrical angle reaches the next odd 30-degree line (sector edge)."""
    if ds_dt > 0.0:
        nxt = 2.0 * math.floor((s - 1.0) * 0.5) + 3.0
        return (nxt - s) / ds_dt
    if ds_dt < 0.0:
        prv = 2.0 * math.ceil((s - 1.0) * 0.5) - 1.0
        if prv >= s:
            prv -= 2.0
        return (prv - s) / ds_dt
    return 1e30


@njit(cache=True)
def resolve(cur, e, kind, vf, lo, hi, cond, v):
    """Decide which legs conduct and at what terminal voltage (freewheel diodes).

    ``cur``: phase currents into the motor; ``e``: back-EMFs; ``kind``/``vf``: forced legs
    and their voltage; ``lo``/``hi``: diode rails of off legs. Writes ``cond`` (1/0) and
    ``v`` (terminal voltage of conducting legs).
    """
    n = 0
    for k in range(3):
        if kind[k] == LEG_FORCED:
            cond[k] = 1
            v[k] = vf[k]
        elif cur[k] > 0.0:
            cond[k] = 1
            v[k] = lo[k]
        elif cur[k] < 0.0:
            cond[k] = 1
            v[k] = hi[k]
        else:
            cond[k] = 0
            v[k] = 0.0
        n += cond[k]
    for _ in range(2):
        if n == 3:
            break
        if n == 0:
            # All legs floating: the diodes rectify if a line EMF exceeds the rail span.
            kmax, kmin = 0, 0
            for k in range(1, 3):
                if e[k] > e[kmax]:
                    kmax = k
                if e[k] < e[kmin]:
                    kmin = k
            if e[kmax] - e[kmin] > hi[kmax] - lo[kmin]:
                cond[kmax], v[kmax] = 1, hi[kmax]
                cond[kmin], v[kmin] = 1, lo[kmin]
                n = 2
                continue
            break
        vn = 0.0
        for k in range(3):
            if cond[k] == 1:
                vn += v[k] - e[k]
        vn /= n
        changed = False
        for k in range(3):
            if cond[k] == 0:
                voc = vn + e[k]
                if voc > hi[k]:
                    cond[k], v[k] = 1, hi[k]
                    n += 1
                    changed = True
                elif voc < lo[k]:
                    cond[k], v[k] = 1, lo[k]
                    n += 1
                    changed = True
        if not changed:
            break
    if n == 1:  # one leg alone carries no current
        for k in range(3):
            cond[k] = 0
    return n


@njit(cache=True)
def rhs(th, w, ia, ib, p, cond, v, t_ideal, eta, jtot, djdth, locked, f, e, fresh, out):
    """Right-hand side on a smooth piece: ``out`` = d/dt of (ia, ib, w, th), then the powers
    (P_in, P_cu, P_fric, P_eta, P_rod) [W]. With ``fresh`` False, ``f`` and ``e`` already
    hold the shapes and EMFs at (th, w) and are reused."""
    ke, r = p[P_KE], p[P_R]
    if fresh:
        shapes(elec_angle(th, p[P_ND]), f)
        e[0] = ke * w * f[0]
        e[1] = ke * w * f[1]
        e[2] = ke * w * f[2]
    ic = -ia - ib
    n = cond[0] + cond[1] + cond[2]
    dia = 0.0
    dib = 0.0
    p_in = 0.0
    if n >= 2:
        # Star point voltage from the conducting legs (their currents sum to zero).
        vn = 0.0
        if cond[0] == 1:
            vn += v[0] - e[0] - r * ia
        if cond[1] == 1:
            vn += v[1] - e[1] - r * ib
        if cond[2] == 1:
            vn += v[2] - e[2] - r * ic
            p_in += v[2] * ic
        vn /= n
        inv_l = p[P_INV_L]
        if cond[0] == 1:
            dia = (v[0] - vn - r * ia - e[0]) * inv_l
            p_in += v[0] * ia
        if cond[1] == 1:
            dib = (v[1] - vn - r * ib - e[1]) * inv_l
            p_in += v[1] * ib
    out[0] = dia
    out[1] = dib
    out[5] = p_in
    out[6] = r * (ia * ia + ib * ib + ic * ic)
    if locked:
        out[2] = 0.0
        out[3] = 0.0
        out[7] = 0.0
        out[8] = 0.0
        out[9] = 0.0
        return
    t_m = ke * (f[0] * ia + f[1] * ib + f[2] * ic)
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
    out[2] = (t_m + t_load - t_fr - 0.5 * djdth * w * w) / jtot
    out[3] = w
    out[7] = t_fr * w
    out[8] = p_rod - t_load * w
    out[9] = p_rod


@njit(cache=True)
def leg_current(k, ia, ib):
    if k == 0:
        return ia
    if k == 1:
        return ib
    return -ia - ib


@njit(cache=True)
def advance(x, p, tab, u, n_steps, rec, rec_every, rec_row, averaged):
    """Integrate ``n_steps`` grid steps of ``p[P_H]``; write a record row every ``rec_every``
    steps into ``rec`` from row ``rec_row`` on. Returns the next free record row."""
    h = p[P_H]
    nd = p[P_ND]
    kx = p[P_KX]
    stroke = p[P_STROKE]
    pi_steps = int(p[P_PI_STEPS])
    pwm_steps = int(p[P_PWM_STEPS])
    tab_n = int(p[P_TAB_N])
    inv_dx = p[P_TAB_INV_DX]
    rms_a = h / p[P_TAU_RMS]
    f = np.empty(3)
    e = np.empty(3)
    cur = np.empty(3)
    kind = np.empty(3, dtype=np.int64)
    vf = np.zeros(3)
    lo = np.zeros(3)
    hi = np.zeros(3)
    cond = np.zeros(3, dtype=np.int64)
    v = np.zeros(3)
    k1 = np.zeros(10)
    k2 = np.zeros(10)
    step = int(x[S_STEP])
    # Countdown counters instead of a modulo per step (an int modulo costs ~10 ns).
    pi_left = step % pi_steps
    pwm_j = step % pwm_steps
    rec_left = rec_every - step % rec_every
    for _ in range(n_steps):
        if pi_left == 0:
            acu_sample(x, p, u)
            pi_left = pi_steps
        pi_left -= 1
        vdc = u[U_VDC]
        acu = x[S_ACU]
        drive = x[S_DRIVE]
        locked = acu == ACU_UP or acu == ACU_DOWN  # electromagnetic brake holds the shaft
        d = move_direction(acu)
        duty = 0.0
        if drive == DRIVE_CDM and vdc > 0.0:
            duty = min(max(x[S_VDEM] / vdc, 0.0), 1.0)

        # Load, inertia and efficiency at the step start (they change on a ms scale).
        fi = -kx * x[S_TH] * inv_dx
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
        eta = p[P_ETAINF] + (p[P_ETA0] - p[P_ETAINF]) * math.exp(-abs(f_ext) * p[P_INV_SIGF])
        t_ideal = -kx * f_ext  # x_a = -kx * theta, so a tensile force turns theta negative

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

        t_left = h
        pieces = 0
        while t_left > 0.0:
            dt = t_left
            pwm_on = False
            if on_left > 0.0:
                pwm_on = True
                if on_left < dt:
                    dt = on_left
            th = x[S_TH]
            w = x[S_W]
            s = elec_angle(th, nd)
            pieces += 1
            if not locked and pieces < MAX_PIECES:
                # Land just past the next sector edge: commutation and EMF corners are hit
                # exactly. The 1e-8 overshoot (in 30-degree units) is far above the float
                # resolution of s at any shaft angle, so the edge is always crossed.
                ds_dt = nd * w * SIX_OVER_PI
                tb = time_to_boundary(s, ds_dt)
                if tb < dt:
                    dt = min(tb + 1e-8 / abs(ds_dt), t_left)
            # Gate pattern (seed Table 1): one high side on, one low side chopped, third off.
            for k in range(3):
                kind[k] = LEG_OFF
                lo[k] = 0.0
                hi[k] = vdc
                vf[k] = 0.0
            if not locked and drive == DRIVE_GROUNDED:
                for k in range(3):
                    kind[k] = LEG_FORCED
            elif not locked and drive == DRIVE_CDM:
                q = sector(s)
                if d > 0.0:
                    kp_, kn_ = PAIR_POS[q], PAIR_NEG[q]
                else:
                    kp_, kn_ = PAIR_NEG[q], PAIR_POS[q]
                kind[kp_] = LEG_FORCED
                vf[kp_] = vdc
                if averaged:
                    hi[kn_] = (1.0 - duty) * vdc  # off-time share of the upper diode
                elif pwm_on:
                    kind[kn_] = LEG_FORCED
            ia = x[S_IA]
            ib = x[S_IB]
            cur[0] = ia
            cur[1] = ib
            cur[2] = -ia - ib
            shapes(s, f)
            ke_w = p[P_KE] * w
            e[0] = ke_w * f[0]
            e[1] = ke_w * f[1]
            e[2] = ke_w * f[2]
            resolve(cur, e, kind, vf, lo, hi, cond, v)

            # Explicit midpoint on this smooth piece.
            rhs(th, w, ia, ib, p, cond, v, t_ideal, eta, jtot, djdth, locked, f, e, False, k1)
            for attempt in range(2):
                hh = 0.5 * dt
                rhs(th + hh * k1[3], w + hh * k1[2], ia + hh * k1[0], ib + hh * k1[1], p, cond,
                    v, t_ideal, eta, jtot, djdth, locked, f, e, True, k2)
                ia_n = ia + dt * k2[0]
                ib_n = ib + dt * k2[1]
                # A diode leg cannot reverse: find the first zero crossing in this piece,
                # shorten the piece to it (once) and open the leg there.
                lam = 1.0
                kz = -1
                for k in range(3):
                    if kind[k] == LEG_OFF and cond[k] == 1:
                        c_new = leg_current(k, ia_n, ib_n)
                        if c_new * cur[k] < 0.0:
                            lk = cur[k] / (cur[k] - c_new)
                            if lk < lam:
                                lam = lk
                                kz = k
                if kz < 0:
                    break
                if attempt == 0 and lam < 0.999 and pieces < MAX_PIECES:
                    dt = max(dt * lam, 1e-12)
                    continue
                break
            if kz >= 0:
                if cond[0] + cond[1] + cond[2] == 2:
                    ia_n = 0.0  # the pair's current ends: all three are zero (star)
                    ib_n = 0.0
                elif kz == 0:
                    ia_n = 0.0
                elif kz == 1:
                    ib_n = 0.0
                else:
                    ia_n = 0.5 * (ia_n - ib_n)
                    ib_n = -ia_n
            x[S_IA] = ia_n
            x[S_IB] = ib_n
            x[S_W] = w + dt * k2[2]
            x[S_TH] = th + dt * k2[3]
            x[S_EIN] += dt * k2[5]
            x[S_ECU] += dt * k2[6]
            x[S_EFR] += dt * k2[7]
            x[S_EETA] += dt * k2[8]
            x[S_EROD] += dt * k2[9]
            t_left -= dt
            if pwm_on:
                on_left -= dt
                if on_left < 1e-15:
                    on_left = 0.0
            if t_left < 1e-15:
                t_left = 0.0

        # End stops at 0 and full stroke: inelastic, the kinetic energy is booked.
        pos = -kx * x[S_TH]
        w = x[S_W]
        if pos > stroke or pos < 0.0:
            x[S_TH] = -(stroke if pos > stroke else 0.0) / kx
            if (pos > stroke and w < 0.0) or (pos < 0.0 and w > 0.0):
                x[S_ESTOP] += 0.5 * jtot * w * w
                x[S_W] = 0.0
        if locked and x[S_W] != 0.0:
            x[S_ESTOP] += 0.5 * jtot * x[S_W] ** 2
            x[S_W] = 0.0

        ia = x[S_IA]
        ib = x[S_IB]
        ms = (ia * ia + ib * ib + (ia + ib) * (ia + ib)) / 3.0
        x[S_IMS] += (ms - x[S_IMS]) * rms_a
        if not locked and d != 0.0:
            if drive == DRIVE_GROUNDED:
                x[S_TGND] += h
            elif drive == DRIVE_CDM:
                x[S_TCDM] += h
        x[S_FEXT] = f_ext
        step += 1
        x[S_STEP] = step
        x[S_T] = step * h
        rec_left -= 1
        if rec_left == 0:
            rec_left = rec_every
            # DC bus current averaged over the record interval, as a supply's IOUT reads it
            # (the instantaneous bus current is chopped at the PWM frequency).
            x[S_IDC] = (x[S_EIN] - x[S_EIN_MARK]) / (rec_every * h * vdc) if vdc > 0.0 else 0.0
            x[S_EIN_MARK] = x[S_EIN]
            if rec_row < rec.shape[0]:
                r = rec[rec_row]
                r[R_T] = x[S_T]
                r[R_X_MM] = -kx * x[S_TH] * 1e3
                r[R_SPEED_RPM] = x[S_W] * RPM
                r[R_IA] = ia
                r[R_IB] = ib
                r[R_IC] = -ia - ib
                r[R_IRMS] = math.sqrt(x[S_IMS])
                r[R_VDEM] = x[S_VDEM]
                r[R_DRIVE] = x[S_DRIVE] if not locked else 0.0
                r[R_ACU] = x[S_ACU]
                r[R_FEXT] = f_ext
                r[R_IDC] = x[S_IDC]
                r[R_VDC] = vdc
                r[R_WDEM_RPM] = x[S_WDEM] * RPM
                rec_row += 1
    return rec_row
