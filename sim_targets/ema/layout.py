"""Index layout of the arrays the EMA kernels share.

Numba kernels take flat float64 arrays, not objects, so every slot has a named index here.
Module-level ints are compile-time constants for numba: using them costs nothing.

To extend the model, append slots at the end of a block and bump its ``N_*`` count;
nothing else depends on the numbering. A switchable physical effect (the discrepancy
workflow's vocabulary: R(T), ke(T), iron loss, inverter drop, lock device...) is one or
more ``P_*`` slots filled by ``params.pack`` (zero = off) and read where the physics sits:
winding terms in ``kernel.rhs``, bridge terms in ``kernel.resolve``, loads at the load
refresh of ``kernel.advance``; a thermal state would be a new ``S_*`` slot.
"""

# --- state vector `x` (one run of the plant) -------------------------------------------
S_T = 0  # simulated time [s]
S_IA = 1  # phase currents into the motor terminals [A]; i_c = -i_a - i_b (star)
S_IB = 2
S_W = 3  # motor shaft speed [rad/s], paper's sign: negative while extending
S_TH = 4  # motor shaft angle [rad]; rod position x_a = -k_x * theta (seed eq. 13)
# energy accumulators [J] (integrated with the same scheme as the state)
S_EIN = 5  # electrical energy drawn from the DC bus
S_ECU = 6  # copper loss R*sum(i^2)
S_EFR = 7  # friction loss at the motor shaft
S_EETA = 8  # transmission loss (1 - eta) of seed eq. 15
S_EROD = 9  # work done *by* the external load on the rod (F * dx/dt)
S_ESTOP = 10  # kinetic energy removed by end stops and brake engagement
# meters and firmware state
S_IMS = 11  # filtered mean square of the phase currents [A^2] (true-rms meter)
S_VDEM = 12  # ACU electrical demand V_dem [V] (output of the PI, seed eq. 4)
S_INTEG = 13  # integral part of the PI [V]
S_DRIVE = 14  # DRIVE_GROUNDED / DRIVE_CDM / DRIVE_OFF
S_ACU = 15  # ACU_UP / ACU_DOWN / ACU_MOVE_UP / ACU_MOVE_DOWN
S_WDEM = 16  # speed demand, signed like S_W [rad/s]
S_TMOVE = 17  # time the current move started [s]
S_NSW = 18  # number of Grounded <-> CDM changes during moves
S_TGND = 19  # time spent in Grounded Mode during moves [s]
S_TCDM = 20  # time spent in CDM during moves [s]
S_STEP = 21  # integer step counter of the switching kernel (stored as float)
S_FEXT = 22  # external rod force at the last step [N], + pulls the rod out (tensile)
S_IDC = 23  # DC bus current averaged over the last record interval [A]
S_TEND = 24  # time the last move ended (brake engaged) [s], -1 while none
S_EIN_MARK = 25  # S_EIN at the last record (for the interval-averaged DC current)
# load cache of the kernel (kept in the state so that chunked calls stay bit-identical)
S_LC_POS = 26  # rod position at the last load refresh [m]
S_LC_KEY = 27  # load input at the last refresh (NaN forces a refresh)
S_LC_J = 28  # J_tot [kg m^2]
S_LC_DJ = 29  # dJ_tot/dtheta [kg m^2/rad]
S_LC_ETA = 30  # transmission efficiency
N_STATE = 31

DRIVE_OFF = 0.0
DRIVE_GROUNDED = 1.0
DRIVE_CDM = 2.0

ACU_UP = 0.0  # retracted and braked
ACU_DOWN = 1.0  # extended and braked
ACU_MOVE_UP = 2.0  # retracting
ACU_MOVE_DOWN = 3.0  # extending

# --- inputs `u` (set by the caller between kernel calls) -------------------------------
U_VDC = 0  # DC bus voltage at the ACU [V]
U_NZ = 1  # load factor for the ideal load
U_FEXT = 2  # external rod force [N] when U_LOAD_MODE == LOAD_EXTERNAL
U_LOAD_MODE = 3
U_CMD = 4  # CMD_HOLD / CMD_DOWN / CMD_UP
N_INPUT = 5

LOAD_IDEAL = 0.0  # F_ext = Nz * F_1g(x_a)
LOAD_EXTERNAL = 1.0  # F_ext = u[U_FEXT]

CMD_HOLD = 0.0
CMD_DOWN = 1.0  # extend (landing gear down)
CMD_UP = 2.0  # retract

# --- kernel parameters `p` (derived from params.toml by params.pack) -------------------
P_R = 0
P_L = 1
P_INV_L = 2
P_KE = 3
P_ND = 4
P_KX = 5  # rod travel per motor radian [m/rad] = p_s / (2 pi tau_g)
P_TC = 6
P_B = 7
P_WS = 8
P_ETA0 = 9
P_ETAINF = 10
P_INV_SIGF = 11
P_TPWM = 12
P_VTH = 13
P_TS_PI = 14
P_KP = 15
P_KI = 16
P_ILIM = 17
P_WPLAT = 18
P_ACC = 19
P_DEC = 20
P_WCREEP = 21
P_ENDTOL = 22
P_STROKE = 23
P_H = 24  # step of the chosen fidelity [s]
P_TAU_RMS = 25
P_TAB_INV_DX = 26
P_TAB_N = 27
P_PWM_STEPS = 28  # switching: steps per PWM period (integer, exact)
P_PI_STEPS = 29  # switching: steps per PI sample (integer, exact)
N_PARAM = 30

# --- kinematics table `tab` (uniform in rod position, row i at x = i / P_TAB_INV_DX) ----
T_F1G = 0  # rod force at Nz = 1 [N], + tensile
T_JTOT = 1  # seed eq. 16 at this position [kg m^2]
T_DJDX = 2  # dJ_tot/dx_a [kg m]
N_TAB = 3

# --- record rows written by the kernels ------------------------------------------------
R_T = 0
R_X_MM = 1
R_SPEED_RPM = 2
R_IA = 3
R_IB = 4
R_IC = 5
R_IRMS = 6
R_VDEM = 7
R_DRIVE = 8
R_ACU = 9
R_FEXT = 10
R_IDC = 11
R_VDC = 12
R_WDEM_RPM = 13
N_REC = 14
REC_NAMES = (
    "t_s", "position_mm", "speed_rpm", "ia_a", "ib_a", "ic_a", "phase_current_arms",
    "v_dem_v", "drive_mode", "acu_mode", "rod_force_n", "dc_current_a", "vdc_v",
    "speed_demand_rpm",
)
