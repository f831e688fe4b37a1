"""ACU firmware model (seed 000 section 4.2.1): mode logic, speed-demand profile, PI regulator.

Runs inside the plant kernels at the ACU's own sample rate (100 Hz). It reads only what
the real ACU measures (rod position from Hall counts, motor speed) and writes the drive
decision the power electronics act on: Grounded Mode or CDM, and the demand V_dem.

Sign conventions follow the paper: the motor turns negative while extending (Fig. 7 plots
about -5000 rpm), so the move direction ``d`` is -1 for move-down (extend), +1 for move-up.
The PI works on the speed *magnitude* in the move direction, and V_dem is an amplitude
(the integral part is held in [0, integral_limit]): CDM only ever drives in the direction
of motion, which is why it cannot brake an aiding load (the paper's "hollow").
"""

from __future__ import annotations

import math

from numba import njit

from .layout import (
    ACU_DOWN,
    ACU_HALTED,
    ACU_MOVE_DOWN,
    ACU_MOVE_UP,
    ACU_UP,
    CMD_DOWN,
    CMD_STOP,
    CMD_UP,
    DRIVE_CDM,
    DRIVE_GROUNDED,
    DRIVE_OFF,
    P_ACC,
    P_DEC,
    P_ENDTOL,
    P_ILIM,
    P_KI,
    P_KP,
    P_KX,
    P_STROKE,
    P_TS_PI,
    P_VTH,
    P_WCREEP,
    P_WPLAT,
    S_ACU,
    S_DRIVE,
    S_INTEG,
    S_NSW,
    S_T,
    S_TEND,
    S_TH,
    S_TMOVE,
    S_VDEM,
    S_W,
    S_WDEM,
    U_CMD,
    U_WLIM,
)


@njit(cache=True)
def move_direction(acu_mode):
    """-1 while extending (move-down), +1 while retracting (move-up), 0 when braked."""
    if acu_mode == ACU_MOVE_DOWN:
        return -1.0
    if acu_mode == ACU_MOVE_UP:
        return 1.0
    return 0.0


@njit(cache=True)
def acu_sample(x, p, u):
    """One 100 Hz firmware sample: accept commands, update demand, PI and drive mode."""
    t = x[S_T]
    acu = x[S_ACU]
    cmd = u[U_CMD]
    # A move command is accepted from rest or as a reversal; the same command is a no-op.
    # A stop brakes the rod where it is (the bench's abort); a move request restarts it.
    if cmd == CMD_DOWN and acu != ACU_MOVE_DOWN and acu != ACU_DOWN:
        acu = ACU_MOVE_DOWN
    elif cmd == CMD_UP and acu != ACU_MOVE_UP and acu != ACU_UP:
        acu = ACU_MOVE_UP
    elif cmd == CMD_STOP and (acu == ACU_MOVE_DOWN or acu == ACU_MOVE_UP):
        acu = ACU_HALTED
    if acu != x[S_ACU]:
        x[S_ACU] = acu
        x[S_TMOVE] = t
        x[S_INTEG] = 0.0
        x[S_DRIVE] = DRIVE_OFF
        x[S_TEND] = -1.0
    d = move_direction(acu)
    if d == 0.0:
        x[S_VDEM] = 0.0
        x[S_WDEM] = 0.0
        x[S_DRIVE] = DRIVE_OFF
        return

    pos = -p[P_KX] * x[S_TH]
    remaining = p[P_STROKE] - pos if d < 0.0 else pos
    if remaining <= p[P_ENDTOL]:
        # End of stroke: bridge off, brake on, report locked (down = extended).
        x[S_ACU] = ACU_DOWN if d < 0.0 else ACU_UP
        x[S_VDEM] = 0.0
        x[S_INTEG] = 0.0
        x[S_WDEM] = 0.0
        x[S_DRIVE] = DRIVE_OFF
        x[S_TEND] = t
        return

    ts = p[P_TS_PI]
    # Demand profile: ramp, plateau, constant-deceleration approach, creep onto the stop.
    w_ramp = p[P_ACC] * (t - x[S_TMOVE] + ts)
    w_stop = math.sqrt(2.0 * p[P_DEC] * max(remaining, 0.0) / p[P_KX])
    w_mag = min(p[P_WPLAT], w_ramp, w_stop)
    if u[U_WLIM] > 0.0:
        w_mag = min(w_mag, u[U_WLIM])
    if w_mag < p[P_WCREEP]:
        w_mag = p[P_WCREEP]
    x[S_WDEM] = d * w_mag

    # Discrete PI (seed eq. 4-6): integral part saturated at the nominal supply.
    err = w_mag - d * x[S_W]
    integ = x[S_INTEG] + p[P_KI] * err * ts
    if integ > p[P_ILIM]:
        integ = p[P_ILIM]
    elif integ < 0.0:
        integ = 0.0
    x[S_INTEG] = integ
    v_dem = p[P_KP] * err + integ
    x[S_VDEM] = v_dem

    drive = DRIVE_CDM if v_dem > p[P_VTH] else DRIVE_GROUNDED
    if x[S_DRIVE] != DRIVE_OFF and drive != x[S_DRIVE]:
        x[S_NSW] += 1.0
    x[S_DRIVE] = drive
