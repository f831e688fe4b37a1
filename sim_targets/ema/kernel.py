"""Compiled EMA plant kernels: BLDC motor, bridge with freewheel diodes, mechanics.

One kernel, two fidelities from one parameter set:

* **switching** (``averaged=False``): the bridge switches; each low-side PWM edge is hit
  exactly inside its grid step (the step is split at the edge), so duty is not quantised
  to the step. The grid is 5 us (``simulation.switching_step``), not the paper's 1 us:
  with every event located exactly, the grid step only sets the integration error of the
  smooth pieces between events, and 5 us matches a 0.1 us run as closely as 1 us does on
  the figures that matter (tests/test_accuracy.py), at ~4x the speed.
* **averaged** (``averaged=True``): the PWM'd leg is replaced by its duty-averaged
  voltage; a larger grid step (50 us) is allowed.

In both, the grid step is also split where the rotor crosses a 60-degree sector boundary
(the corners of the trapezoidal back-EMF), where a Hall sensor changes (commutation: the
same boundaries unless the Hall offset effect is on) and where a diode leg's current
reaches zero, so between events the right-hand side is smooth.

The ACU acts on its Hall sensors only (:mod:`.hall`): each piece starts by reading them,
so an edge is registered at the exact time the rotor crossed it (the piece before ended
just past it), in both fidelities alike; the averaged kernel therefore runs the same
Hall timing, count and speed measurement as the switching one, not a mean of them.

Integrator: explicit midpoint (RK2) on the smooth pieces between events, chosen over the
DESIGN's RK4 because the error that dominates a fixed-step switching model is event timing
(PWM edges and commutations falling between grid points), not the order of the method.
With events located exactly, the local error of RK2 on a 1 us piece is ~(h/tau_e)^3 with
tau_e = L/R = 0.8 ms, and RK4 would cost twice as much for nothing visible. Measured by
``hil bench plant`` over 2 s of nominal extension against a 0.1 us-step run: 1e-6 mm in
position and 1e-4 % in speed at 1 us; 2e-3 mm and 0.02 % on the 5 us grid. Over a whole
extension, the Grounded/CDM limit cycle makes its figures (mode switches, hollow depth)
sensitive to any perturbation: 1 us and 5 us then differ from the 0.1 us run by the same
few percent, while retractions agree to 0.2 %.

Bridge model (seed 000 Table 1, Fig. 5): each leg is either *forced* (a MOSFET on: the
terminal is tied to its rail, current may flow either way) or *off*, in which case its
freewheel diodes decide: current into the motor flows from the low rail, current out of
the motor flows to the high rail, and with zero current the leg floats while its open
voltage stays between the rails. This is what lets a chopped or floating phase commutate
and regenerate as in a real bridge.
"""

from __future__ import annotations

import math

from numba import njit

from . import layout as L
from .bench_physics import servo_rhs, source_link, supply_rhs
from .bridge import (
    PAIR_NEG,
    PAIR_POS,
    SIX_OVER_PI,
    crossing,
    drag,
    elec_angle,
    gate,
    resolve,
    resolve_drop,
    rhs,
    shapes,
    time_to_boundary,
)
from .effect_physics import (
    band_force,
    gap_impact,
    gap_opens,
    load_cell_force,
    lock_force,
    rod_free_accel,
)
from .firmware import acu_sample, move_direction
from .hall import hall_edge, hall_init, hall_sector, wrap12
from .record import close_interval, write_row

# Guard: at most this many smooth pieces per grid step (events are a few per step at most;
# past the guard the rest of the step is taken in one piece).
MAX_PIECES = 64


@njit(cache=True, error_model="numpy")
def advance(x, p, tab, u_ticks, n_steps, rec, rec_every, rec_row, averaged):
    """For each row of ``u_ticks`` (one tick's inputs, layout.U_*), integrate ``n_steps``
    grid steps of ``p[L.P_H]``; write a record row every ``rec_every`` steps into ``rec``
    from row ``rec_row`` on. Returns the next free record row.

    One row is the bench's tick; many rows are an open-loop run over recorded inputs (the
    replay) without a Python call per tick, which cost as much as the kernel's ~11 us.
    The loop is over the whole body (state read from ``x`` and written back each tick),
    so n rows give the same arithmetic as n calls of one row; it lives in this one
    function because a second compiled entry calling this one would double the ~40 s
    cold compile."""
    for tick in range(u_ticks.shape[0]):
        u = u_ticks[tick]  # this tick's inputs (never written)
        h = p[L.P_H]
        nd = p[L.P_ND]
        kx = p[L.P_KX]
        ke = p[L.P_KE]
        ws = p[L.P_WS]
        stroke = p[L.P_STROKE]
        pi_steps = int(p[L.P_PI_STEPS])
        pwm_steps = int(p[L.P_PWM_STEPS])
        tab_n = int(p[L.P_TAB_N])
        inv_dx = p[L.P_TAB_INV_DX]
        rms_a = h / p[L.P_TAU_RMS]
        step = int(x[L.S_STEP])
        # Countdown counters instead of an integer modulo per step.
        pi_left = (pi_steps - step % pi_steps) % pi_steps  # steps until the next ACU sample
        pwm_j = step % pwm_steps
        rec_left = rec_every - step % rec_every
        th = x[L.S_TH]
        w = x[L.S_W]
        ia = x[L.S_IA]
        ib = x[L.S_IB]
        pos_load = x[L.S_LC_POS]
        last_key = x[L.S_LC_KEY]
        f_ext = x[L.S_FEXT]
        jtot = x[L.S_LC_J]
        djdth = x[L.S_LC_DJ]
        eta = x[L.S_LC_ETA]
        t_ideal = kx * f_ext
        hofs = p[L.P_HALL_OFS]
        if x[L.S_HSEC] < 0.0:
            hall_init(x, th, nd, hofs)
        hsec = int(x[L.S_HSEC])
        # Hydraulic load servo and modelled supply: integrated on the same pieces as the EMA.
        servo = u[L.U_LOAD_MODE] == L.LOAD_SERVO
        sup = u[L.U_SUPPLY_MODE] == L.SUPPLY_MODEL
        klc = p[L.P_KLC]
        clc = p[L.P_CLC]
        u_valve = min(max(u[L.U_VALVE], -1.0), 1.0)
        c_ab = p[L.P_CLEAK] + (p[L.P_CBYP] if u[L.U_BYPASS] > 0.5 else 0.0)
        xv = x[L.S_XV]
        vv = x[L.S_VV]
        p1 = x[L.S_P1]
        p2 = x[L.S_P2]
        ycy = x[L.S_YCY]
        vcy = x[L.S_VCY]
        vbus = x[L.S_VBUS]
        sup_i = x[L.S_ISUPI]
        vset = u[L.U_VSET]
        iset = u[L.U_ISET]
        sup_on = u[L.U_SUPPLY_ON] > 0.5
        reg = x[L.S_REG]
        if servo:
            jtot = p[L.P_JBENCH]  # the leg is not on the bench: the cylinder is the load
            djdth = 0.0
        # Effects (effect_physics.py; every slot zero = off, and then none of their branches
        # is taken: the nominal model's arithmetic is unchanged).
        bd = 1.0 - p[L.P_BDR]  # backdrive efficiency ratio
        eta_b = eta * bd
        lock_on = p[L.P_LOCK_F] != 0.0
        t_lock = 0.0
        band_on = p[L.P_BAND_F] != 0.0  # friction_band (outside the workflow's library)
        t_band = 0.0
        uth = p[L.P_UTH]
        drop = uth != 0.0  # devices with a threshold: legs block at zero current
        esw = p[L.P_ESW] * p[L.P_FPWM]  # switching loss per (V A) [W/(V A)]
        rs = p[L.P_RS]
        c_link = p[L.P_CLINK]
        c_sup = p[L.P_CBUS] - c_link
        vacu = x[L.S_VACU]
        if rs > 0.0 and vacu < 0.0:
            vacu = vbus if sup else u[L.U_VDC]  # the DC link starts charged
        bl = p[L.P_BL]
        jms = p[L.P_JMS]
        bl_d = x[L.S_BL_D]
        wr = x[L.S_BL_W]
        side = x[L.S_BL_SIDE]
        j_rod = jtot - jms
        # Stage values of the servo and supply (typed here; only read when their flag is set).
        h1 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        s1 = (0.0, 0.0, 0.0, 0.0)
        f2 = 0.0
        ar1 = 0.0
        for _ in range(n_steps):
            if pi_left == 0:
                x[L.S_TH] = th
                x[L.S_W] = w
                # The sensors as they stand at the sample (an edge at the very end of the
                # last step would otherwise only be read by the next piece).
                qh = hall_sector(wrap12(elec_angle(th, nd) + hofs))
                if qh != hsec:
                    hall_edge(x, qh, step * h)
                    hsec = qh
                acu_sample(x, p, u)
                pi_left = pi_steps
            pi_left -= 1
            if rs > 0.0:
                vdc = vacu  # the ACU's DC link, behind the source resistance
            else:
                vdc = vbus if sup else u[L.U_VDC]
            inv_vdc = 1.0 / vdc if vdc > 0.0 else 0.0  # a dead bus carries no bridge current
            x[L.S_VINT] += vdc * h
            acu = x[L.S_ACU]
            drive = x[L.S_DRIVE]
            # The electromagnetic brake is engaged at rest and after a stop; it brings a
            # turning shaft to rest with its torque (no step in speed), then holds it.
            braked = acu == L.ACU_UP or acu == L.ACU_DOWN or acu == L.ACU_HALTED
            held = braked and w == 0.0
            t_brake = p[L.P_TBRAKE] if braked else 0.0
            w_step = w
            d = move_direction(acu)
            duty = 0.0
            if drive == L.DRIVE_CDM and vdc > 0.0:
                duty = min(max(x[L.S_VDEM] / vdc, 0.0), 1.0)

            # Load, inertia and efficiency: refreshed when the rod has moved 1 um or the load
            # input changed. F_1g changes by < 0.01 N per um, so this is exact to the table's
            # own accuracy and saves an exp() and three interpolations on most steps.
            pos = kx * th
            pos_r = pos - bl_d  # the rod, beyond the backlash (the leg's position)
            if servo:
                # Load-cell force, + tensile on the EMA rod (x_a = kx th, v_a = kx w).
                f_ext = load_cell_force(ycy, vcy, pos, kx * w, klc, clc, bl)
                eta = p[L.P_ETAINF] + (p[L.P_ETA0] - p[L.P_ETAINF]) * math.exp(
                    -abs(f_ext) * p[L.P_INV_SIGF])
                eta_b = eta * bd
                t_ideal = kx * f_ext
            elif u[L.U_LOAD_MODE] == L.LOAD_IDEAL:
                load_key = u[L.U_NZ]
            else:
                load_key = u[L.U_FEXT] + 1e9
            if not servo and (abs(pos_r - pos_load) > 1e-6 or load_key != last_key):
                pos_load = pos_r
                last_key = load_key
                fi = pos_r * inv_dx
                if fi < 0.0:
                    fi = 0.0
                elif fi > tab_n - 1.000001:
                    fi = tab_n - 1.000001
                i0 = int(fi)
                a = fi - i0
                if u[L.U_LOAD_MODE] == L.LOAD_IDEAL:
                    f_ext = u[L.U_NZ] * ((1.0 - a) * tab[i0, L.T_F1G] + a * tab[i0 + 1, L.T_F1G])
                else:
                    f_ext = u[L.U_FEXT]
                jtot = (1.0 - a) * tab[i0, L.T_JTOT] + a * tab[i0 + 1, L.T_JTOT]
                djdth = kx * ((1.0 - a) * tab[i0, L.T_DJDX] + a * tab[i0 + 1, L.T_DJDX])
                if u[L.U_LOAD_MODE] == L.LOAD_BENCH_EXTERNAL:  # no leg on the bench
                    jtot = p[L.P_JBENCH]
                    djdth = 0.0
                eta = p[L.P_ETAINF] + (p[L.P_ETA0] - p[L.P_ETAINF]) * math.exp(
                    -abs(f_ext) * p[L.P_INV_SIGF])
                eta_b = eta * bd
                t_ideal = kx * f_ext  # x_a = kx * theta: a tensile force turns theta positive
                j_rod = jtot - jms  # rod side of the backlash: the leg, or the rod alone
            if lock_on:
                t_lock = kx * lock_force(pos_r, p)
            if band_on:
                t_band = kx * band_force(pos_r, p)
            # Backlash outside the bench servo (where it is the load cell's dead zone): the
            # rod side is a body of its own while the gap is open (side 0).
            if bl > 0.0 and not servo:
                if side == 2.0:  # settle on the side the load pushes the rod to
                    side = -1.0 if f_ext > 0.0 else 1.0
                    bl_d = side * bl
                elif side != 0.0:
                    a_m = 0.0
                    if not held:
                        fa0, fb0, fc0 = shapes(elec_angle(th, nd))
                        t_fr0, t_ir0 = drag(w, p)
                        t_br0 = t_brake if w > 0.0 else -t_brake
                        a_m = (ke * (fa0 * ia + fb0 * ib - fc0 * (ia + ib)) - t_fr0 - t_ir0
                               - t_br0) / jms
                    a_r, _ = rod_free_accel(w, t_ideal, t_lock, t_band, j_rod, djdth, ws)
                    if gap_opens(side, a_m, a_r):
                        side = 0.0
                        wr = w
            free = side == 0.0 and bl > 0.0
            j_c = jms if free else jtot
            dj_c = 0.0 if free else djdth
            t_lk = 0.0 if free else t_lock
            t_bd = 0.0 if free else t_band

            # PWM of the low-side switch: on for the first duty*T of each carrier period.
            on_left = 0.0
            if not averaged and drive == L.DRIVE_CDM:
                n_on = duty * pwm_steps
                k_off = int(n_on)
                if pwm_j < k_off:
                    on_left = h
                elif pwm_j == k_off:
                    on_left = (n_on - k_off) * h
            pwm_j += 1
            if pwm_j == pwm_steps:
                pwm_j = 0

            grounded = (not braked) and drive == L.DRIVE_GROUNDED
            cdm = (not braked) and drive == L.DRIVE_CDM
            chopping = cdm and esw != 0.0 and 0.0 < duty < 1.0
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
                sh = s if hofs == 0.0 else wrap12(s + hofs)
                qh = hall_sector(sh)
                if qh != hsec:  # a Hall edge, crossed where the last piece ended
                    hall_edge(x, qh, step * h + (h - t_left))
                    hsec = qh
                if not held and pieces < MAX_PIECES:
                    # Land just past the next sector edge: EMF corners and Hall edges are hit
                    # exactly. The 1e-8 overshoot (in 30-degree units) is far above the float
                    # resolution of s at any shaft angle, so the edge is always crossed.
                    ds_dt = nd * w * SIX_OVER_PI
                    tb = time_to_boundary(s, ds_dt)
                    if hofs != 0.0:
                        tb = min(tb, time_to_boundary(sh, ds_dt))
                    if tb < dt:
                        dt = min(tb + 1e-8 / abs(ds_dt), t_left)
                # Gate pattern (seed Table 1) on the Hall sector: one high side on, one low
                # side chopped, third off.
                p_sw = 0.0
                if cdm:
                    q = qh
                    kp_ = PAIR_POS[q] if d > 0.0 else PAIR_NEG[q]
                    kn_ = PAIR_NEG[q] if d > 0.0 else PAIR_POS[q]
                    hn = (1.0 - duty) * vdc if averaged else vdc
                    fn = pwm_on and not averaged
                    fa, vfa, ha = gate(0, kp_, kn_, fn, hn, vdc)
                    fb, vfb, hb = gate(1, kp_, kn_, fn, hn, vdc)
                    fc, vfc, hc = gate(2, kp_, kn_, fn, hn, vdc)
                    if chopping:  # switching loss, spread over the carrier period
                        i_ch = ia if kn_ == 0 else (ib if kn_ == 1 else -ia - ib)
                        p_sw = esw * vdc * abs(i_ch)
                else:  # Grounded Mode: every low side on; otherwise every switch off
                    fa = fb = fc = grounded
                    vfa = vfb = vfc = 0.0
                    ha = hb = hc = vdc
                ic = -ia - ib
                sa, sb, sc = shapes(s)
                if drop:
                    ca, cb, cc, va, vb, vc, da, db, dc = resolve_drop(
                        fa, fb, fc, vfa, vfb, vfc, ha, hb, hc, ia, ib, ic,
                        ke * w * sa, ke * w * sb, ke * w * sc, uth)
                else:
                    ca, cb, cc, va, vb, vc = resolve(fa, fb, fc, vfa, vfb, vfc, ha, hb, hc, ia,
                                                     ib, ic, ke * w * sa, ke * w * sb, ke * w * sc)
                    da = db = dc = 0.0

                # Explicit midpoint on this smooth piece.
                if servo:
                    f1 = load_cell_force(ycy, vcy, kx * th, kx * w, klc, clc, bl)
                    t_ideal = kx * f1
                    h1 = servo_rhs(xv, vv, p1, p2, ycy, vcy, f1, u_valve, c_ab, p)
                k1 = rhs(w, ia, ib, sa, sb, sc, p, ca, cb, cc, va, vb, vc, da, db, dc,
                         0.0 if free else t_ideal, t_lk, t_bd, eta, eta_b, j_c, dj_c, held,
                         t_brake)
                if sup and rs == 0.0:
                    ib1 = k1[4] * inv_vdc
                    if chopping:
                        ib1 += p_sw * inv_vdc
                    s1 = supply_rhs(vbus, sup_i, ib1, vset, iset, sup_on, p)
                if free:
                    ar1, _ = rod_free_accel(wr, t_ideal, t_lock, t_band, j_rod, djdth, ws)
                for attempt in range(2):
                    hh = 0.5 * dt
                    ma, mb, mc = shapes(elec_angle(th + hh * k1[3], nd))
                    if servo:
                        # The load-cell force at the midpoint, from both rods' midpoint states:
                        # this is what couples EMA and cylinder inside the step.
                        f2 = load_cell_force(ycy + hh * h1[4], vcy + hh * h1[5],
                                             kx * (th + hh * k1[3]), kx * (w + hh * k1[2]),
                                             klc, clc, bl)
                        t_ideal = kx * f2
                    k2 = rhs(w + hh * k1[2], ia + hh * k1[0], ib + hh * k1[1], ma, mb, mc, p,
                             ca, cb, cc, va, vb, vc, da, db, dc, 0.0 if free else t_ideal, t_lk,
                             t_bd, eta, eta_b, j_c, dj_c, held, t_brake)
                    ia_n = ia + dt * k2[0]
                    ib_n = ib + dt * k2[1]
                    # A diode leg cannot reverse: shorten the piece (once) to its first zero
                    # crossing and open the leg there. With threshold devices a switch that
                    # is on blocks at zero current too.
                    la = crossing(fa and not drop, ca, ia, ia_n)
                    lb = crossing(fb and not drop, cb, ib, ib_n)
                    lc = crossing(fc and not drop, cc, ic, -ia_n - ib_n)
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
                x[L.S_FINT] += dt * (f2 if servo else f_ext)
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
                if rs > 0.0:
                    vbus, vacu, sup_i, reg, dq, de, e_rs = source_link(
                        vbus, vacu, sup_i, reg, k2[4] + p_sw, inv_vdc, dt, sup, vset, iset,
                        sup_on, rs, c_sup, c_link, u[L.U_VDC], p)
                    x[L.S_QSUP] += dq
                    x[L.S_ESUP] += de
                    x[L.S_ERS] += e_rs
                elif sup:
                    ib2 = k2[4] * inv_vdc
                    if chopping:
                        ib2 += p_sw * inv_vdc
                    s2 = supply_rhs(vbus + hh * s1[0], sup_i + hh * s1[1], ib2, vset,
                                    iset, sup_on, p)
                    x[L.S_QSUP] += dt * s2[2]
                    x[L.S_ESUP] += dt * (vbus + hh * s1[0]) * s2[2]
                    vbus += dt * s2[0]
                    sup_i += dt * s2[1]
                    reg = s2[3]
                if free:  # the rod side across the open gap (midpoint, as the motor side)
                    wr_m = wr + hh * ar1
                    ar2, tl_r = rod_free_accel(wr_m, t_ideal, t_lock, t_band, j_rod, djdth, ws)
                    bl_d += dt * kx * (w + hh * k1[2] - wr_m)
                    wr += dt * ar2
                    x[L.S_EROD] += dt * t_ideal * wr_m
                    x[L.S_ELOCK] -= dt * tl_r * wr_m
                ia = ia_n
                ib = ib_n
                w += dt * k2[2]
                th += dt * k2[3]
                e_in += dt * (k2[4] + p_sw)
                x[L.S_ECU] += dt * k2[5]
                x[L.S_EFR] += dt * k2[6]
                x[L.S_EETA] += dt * k2[7]
                x[L.S_EROD] += dt * k2[8]
                x[L.S_EBRK] += dt * k2[9]
                x[L.S_EIRON] += dt * k2[10]
                x[L.S_ELOCK] += dt * k2[11]
                x[L.S_ECOND] += dt * k2[12]
                x[L.S_ESW] += dt * p_sw
                t_left -= dt
                if pwm_on:
                    on_left -= dt
                    if on_left < 1e-15:
                        on_left = 0.0
                if t_left < 1e-15:
                    t_left = 0.0
            x[L.S_EIN] += e_in
            if vdc > 0.0:
                x[L.S_QBR] += e_in / vdc  # the rail is constant over the step

            # End stops at 0 and full stroke (the nut's): inelastic, the kinetic energy is
            # booked.
            pos = kx * th
            if pos > stroke or pos < 0.0:
                th = (stroke if pos > stroke else 0.0) / kx
                if (pos > stroke and w > 0.0) or (pos < 0.0 and w < 0.0):
                    x[L.S_ESTOP] += 0.5 * j_c * w * w
                    w = 0.0
            if free and abs(bl_d) >= bl:
                # The gap closes: an inelastic impact of the two sides, booked with the stops.
                side = 1.0 if bl_d > 0.0 else -1.0
                bl_d = side * bl
                w, e_imp = gap_impact(w, wr, jms, j_rod)
                x[L.S_ESTOP] += e_imp
                free = False
                j_c = jtot
            if braked and w != 0.0 and w * w_step <= 0.0:
                # The brake stopped the shaft inside this step: it holds from here (the
                # residual speed of the overshoot is booked as brake work).
                x[L.S_EBRK] += 0.5 * j_c * w * w
                w = 0.0

            if servo:
                # Hard limits: spool travel, cavitation (no pressure below 0 Pa absolute),
                # cylinder end stops far outside the EMA's stroke.
                if xv > 1.0 or xv < -1.0:
                    xv = 1.0 if xv > 0.0 else -1.0
                    vv = 0.0
                p1 = max(p1, 0.0)
                p2 = max(p2, 0.0)
                if ycy < p[L.P_YMIN] or ycy > p[L.P_YMAX]:
                    ycy = min(max(ycy, p[L.P_YMIN]), p[L.P_YMAX])
                    vcy = 0.0
            if sup:
                if not sup_on:
                    sup_i = 0.0
                vbus = max(vbus, 0.0)

            ms = (ia * ia + ib * ib + (ia + ib) * (ia + ib)) / 3.0
            x[L.S_IMS] += (ms - x[L.S_IMS]) * rms_a
            if not braked and d != 0.0:
                if drive == L.DRIVE_GROUNDED:
                    x[L.S_TGND] += h
                elif drive == L.DRIVE_CDM:
                    x[L.S_TCDM] += h
            if servo:  # the load-cell force at the end of the step, for the record
                f_ext = load_cell_force(ycy, vcy, kx * th, kx * w, klc, clc, bl)
            x[L.S_FEXT] = f_ext
            step += 1
            x[L.S_STEP] = step
            x[L.S_T] = step * h
            rec_left -= 1
            if rec_left == 0:
                rec_left = rec_every
                f_avg, v_avg = close_interval(x, rec_every * h, sup)
                if rec_row < rec.shape[0]:
                    x_rod = kx * th - bl_d
                    if servo and bl > 0.0:  # the massless rod bears on the nut or floats
                        x_rod = kx * th + min(max(ycy - kx * th, -bl), bl)
                    write_row(rec[rec_row], x, p, th, w, ia, ib, braked, f_ext,
                              vacu if rs > 0.0 else (vbus if sup else vdc),
                              vbus if sup else u[L.U_VDC], sup, reg, xv, p1, p2, ycy, u_valve,
                              f_avg, v_avg, hofs, x_rod)
                    rec_row += 1
        x[L.S_TH] = th
        x[L.S_W] = w
        x[L.S_IA] = ia
        x[L.S_IB] = ib
        x[L.S_LC_POS] = pos_load
        x[L.S_LC_KEY] = last_key
        x[L.S_LC_J] = jtot
        x[L.S_LC_DJ] = djdth
        x[L.S_LC_ETA] = eta
        x[L.S_XV] = xv
        x[L.S_VV] = vv
        x[L.S_P1] = p1
        x[L.S_P2] = p2
        x[L.S_YCY] = ycy
        x[L.S_VCY] = vcy
        x[L.S_VBUS] = vbus
        x[L.S_ISUPI] = sup_i
        x[L.S_REG] = reg
        x[L.S_VACU] = vacu
        x[L.S_BL_D] = bl_d
        x[L.S_BL_W] = wr
        x[L.S_BL_SIDE] = side
    return rec_row
