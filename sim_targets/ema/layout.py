"""Index layout of the arrays the EMA kernels share.

Numba kernels take flat float64 arrays, not objects, so every slot has a named index here.
Module-level ints are compile-time constants for numba: using them costs nothing.

To extend the model, append slots at the end of a block and bump its ``N_*`` count;
nothing else depends on the numbering. A switchable physical effect (the discrepancy
workflow's vocabulary: R(T), ke(T), iron loss, inverter drop, lock device...) is one or
more ``P_*`` slots filled by ``params.pack`` (zero = off) and read where the physics sits:
winding and shaft terms in ``bridge.rhs``, bridge terms in ``bridge.resolve`` /
``bridge.resolve_drop``, loads at the load refresh of ``kernel.advance``, sensor terms
where the ACU reads its Hall sensors (``hall.read`` via ``kernel.advance``:
``P_HALL_OFS``); a state of an effect (backlash gap, DC link) is an ``S_*`` slot, a loss
it adds an energy account ``S_E*``. The effects' formulas live in ``effect_physics.py``.

Signs (seed eq. 13, ``theta_m = 2 pi tau_g x_a / p_s``): the rod position is
``x_a = +k_x * theta``, so the motor angle and speed are *positive while extending*; a
tensile rod force (+) turns the shaft the positive way.
"""

# --- state vector `x` (one run of the plant) -------------------------------------------
S_T = 0  # simulated time [s]
S_IA = 1  # phase currents into the motor terminals [A]; i_c = -i_a - i_b (star)
S_IB = 2
S_W = 3  # true motor shaft speed [rad/s], seed eq. 13's sign: positive while extending
S_TH = 4  # true motor shaft angle [rad]; rod position x_a = +k_x * theta (seed eq. 13)
# energy accumulators [J] (integrated with the same scheme as the state)
S_EIN = 5  # electrical energy drawn from the DC bus
S_ECU = 6  # copper loss R*sum(i^2)
S_EFR = 7  # friction loss at the motor shaft
S_EETA = 8  # transmission loss (1 - eta) of seed eq. 15
S_EROD = 9  # work done *by* the external load on the rod (F * dx/dt)
S_ESTOP = 10  # kinetic energy removed by the end stops (inelastic)
# meters and firmware state
S_IMS = 11  # filtered mean square of the phase currents [A^2] (true-rms meter)
S_VDEM = 12  # ACU electrical demand V_dem [V] (output of the PI, seed eq. 4)
S_INTEG = 13  # integral part of the PI [V]
S_DRIVE = 14  # DRIVE_GROUNDED / DRIVE_CDM / DRIVE_OFF
S_ACU = 15  # ACU_UP / ACU_DOWN / ACU_MOVE_UP / ACU_MOVE_DOWN
S_WDEM = 16  # speed demand, signed like S_W (+ extending) [rad/s]
S_TMOVE = 17  # time the current move started [s]
S_NSW = 18  # number of Grounded <-> CDM changes during moves
S_TGND = 19  # time spent in Grounded Mode during moves [s]
S_TCDM = 20  # time spent in CDM during moves [s]
S_STEP = 21  # integer step counter of the switching kernel (stored as float)
S_FEXT = 22  # external rod force at the last step [N], + pulls the rod out (tensile)
S_IDC = 23  # DC bus current into the bridge averaged over the last record interval [A]
S_TEND = 24  # time the last move ended (brake engaged) [s], -1 while none
S_QBR_MARK = 25  # S_QBR at the last record (for the interval-averaged DC current)
# load cache of the kernel (kept in the state so that chunked calls stay bit-identical)
S_LC_POS = 26  # rod position at the last load refresh [m]
S_LC_KEY = 27  # load input at the last refresh (NaN forces a refresh)
S_LC_J = 28  # J_tot [kg m^2]
S_LC_DJ = 29  # dJ_tot/dtheta [kg m^2/rad]
S_LC_ETA = 30  # transmission efficiency
# hydraulic load servo (LOAD_SERVO only; seed 000 Fig. 2, DESIGN.md 5)
S_XV = 31  # servo-valve spool position, normalised to rated travel [-1, 1]
S_VV = 32  # spool velocity [1/s]
S_P1 = 33  # pressure of chamber A, which pushes the rod in the extension direction [Pa]
S_P2 = 34  # pressure of chamber B [Pa]
S_YCY = 35  # cylinder rod position on the EMA axis [m] (load cell relaxed at y = x_a)
S_VCY = 36  # cylinder rod velocity [m/s]
# modelled DC supply (SUPPLY_MODEL only): output stage of the HP 6032A into the bus
S_VBUS = 37  # DC bus voltage = supply output voltage [V]
S_ISUPI = 38  # integral part of the supply's CV regulator [A]
S_QSUP = 39  # charge delivered by the supply [C]
S_QSUP_MARK = 40  # S_QSUP at the last record (for the interval-averaged output current)
S_ESUP = 41  # energy delivered by the supply [J]
S_ISUP = 42  # supply output current averaged over the last record interval [A]
S_REG = 43  # regulation state of the supply (REG_*) at the last step
S_QBR = 44  # charge drawn by the bridge from the DC bus [C]
S_FINT = 45  # integral of the rod force [N s] (for the interval-averaged load-cell force)
S_FINT_MARK = 46  # S_FINT at the last record
# Hall sensors as the ACU sees them (firmware.hall_*): what it commutates on, counts for
# its rod position and times for its speed measurement. The plant integrates S_TH, S_W.
S_HSEC = 47  # Hall sector 0..5 last decoded; < 0: not read yet (set from S_TH on the
# next kernel call, with the count, without an edge)
S_HCNT = 48  # Hall edge count, + one per edge in the extension direction (the ACU's
# position: x_a = k_x * count * pi / (3 n_d), homed with the rotor at rest)
S_HDIR = 49  # direction of the last edge: +1 extending, -1 retracting
S_HN = 50  # edges in the timing ring (0..HALL_RING), reset on a reversal
S_HIDX = 51  # ring slot the next edge time goes to
S_HT0 = 52  # ring of the last HALL_RING edge times [s]: S_HT0 .. S_HT0 + HALL_RING - 1
HALL_RING = 7  # seven edge times span six edges: one electrical revolution
S_EBRK = S_HT0 + HALL_RING  # energy dissipated by the brake [J] (stopping the shaft)
# effect library (effect_physics.py): energy accounts [J] of the losses effects add
S_EIRON = S_EBRK + 1  # iron loss (iron_loss)
S_ELOCK = S_EBRK + 2  # work done against the latch (lock) and the friction band
S_ECOND = S_EBRK + 3  # inverter conduction loss, U_th |i| + R_on i^2 per device
S_ESW = S_EBRK + 4  # inverter switching loss, drawn from the bus
S_ERS = S_EBRK + 5  # loss in the source resistance between supply and ACU
S_VACU = S_EBRK + 6  # ACU DC-link voltage behind the source resistance [V]; < 0: not set
# yet (the kernel charges it to the supply's voltage on its first call)
S_BL_D = S_EBRK + 7  # backlash: motor-side minus rod-side position [m], within +-P_BL
S_BL_W = S_EBRK + 8  # backlash: rod-side speed [rad/s at the motor] while the gap is open
S_BL_SIDE = S_EBRK + 9  # backlash: +1 the nut pushes the rod out, -1 in, 0 gap open,
# 2 not settled yet (the kernel closes it on the side the load pushes, on its first step)
S_VINT = S_EBRK + 10  # integral of the ACU's bus voltage [V s] (interval-averaged vdc)
S_VINT_MARK = S_EBRK + 11  # S_VINT at the last record
N_STATE = S_EBRK + 12

DRIVE_OFF = 0.0
DRIVE_GROUNDED = 1.0
DRIVE_CDM = 2.0

ACU_UP = 0.0  # retracted and braked
ACU_DOWN = 1.0  # extended and braked
ACU_MOVE_UP = 2.0  # retracting
ACU_MOVE_DOWN = 3.0  # extending
ACU_HALTED = 4.0  # braked mid-stroke after a stop command

REG_OFF = 0.0  # supply output off
REG_CV = 1.0  # constant voltage
REG_CC = 2.0  # constant current: the load wants more than ISET
REG_PL = 3.0  # power limited: at the 1 kW autoranging envelope (or the 50 A rating)
REG_UNREG = 4.0  # unregulated: the load pushes the output up faster than it can sink

# --- inputs `u` (set by the caller between kernel calls) -------------------------------
U_VDC = 0  # DC bus voltage at the ACU [V]
U_NZ = 1  # load factor for the ideal load
U_FEXT = 2  # external rod force [N] when U_LOAD_MODE is LOAD_EXTERNAL / _BENCH_EXTERNAL
U_LOAD_MODE = 3
U_CMD = 4  # CMD_HOLD / CMD_DOWN / CMD_UP / CMD_STOP
U_WLIM = 5  # speed limit of the move request [rad/s], 0 = none
U_VALVE = 6  # servo-valve command, normalised [-1, 1] (LOAD_SERVO)
U_SUPPLY_MODE = 7  # SUPPLY_IDEAL (bus at U_VDC) / SUPPLY_MODEL
U_VSET = 8  # programmed supply voltage [V] (SUPPLY_MODEL)
U_ISET = 9  # programmed supply current limit [A]
U_SUPPLY_ON = 10  # output relay: 1 on, 0 off
U_BYPASS = 11  # load-servo bypass (cross-port) valve: 1 open = unloaded, 0 closed
N_INPUT = 12

LOAD_IDEAL = 0.0  # F_ext = Nz * F_1g(x_a)
LOAD_EXTERNAL = 1.0  # F_ext = u[U_FEXT]
LOAD_SERVO = 2.0  # F_ext = load-cell force of the hydraulic servo, integrated with the EMA
LOAD_BENCH_EXTERNAL = 3.0  # F_ext = u[U_FEXT] on the bench (no leg: inertia P_JBENCH);
# what a replay of a bench log drives the plant with: the load cell as measured

SUPPLY_IDEAL = 0.0
SUPPLY_MODEL = 1.0

CMD_HOLD = 0.0
CMD_DOWN = 1.0  # extend (landing gear down)
CMD_UP = 2.0  # retract
CMD_STOP = 3.0  # bridge off and brake on where the rod is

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
P_JBENCH = 30  # inertia at the motor shaft without the leg (on the bench) [kg m^2]
# hydraulic load servo
P_WV = 31  # spool natural frequency [rad/s]
P_ZV = 32  # spool damping ratio
P_KV = 33  # valve flow gain at full spool travel [m^3/s/sqrt(Pa)] (Q = K_v x_v sqrt(dp))
P_PS = 34  # supply pressure [Pa]
P_PT = 35  # tank pressure [Pa]
P_DPLAM = 36  # pressure drop below which orifice flow is taken laminar (linear) [Pa]
P_AC = 37  # piston area, both sides (double-rod cylinder) [m^2]
P_BETA = 38  # effective bulk modulus of oil and lines [Pa]
P_V0 = 39  # dead volume of each chamber with its line [m^3]
P_YMIN = 40  # cylinder rod position with chamber A empty [m]
P_YMAX = 41  # cylinder rod position with chamber B empty [m]
P_CLEAK = 42  # internal leakage A -> B [m^3/s/Pa]
P_MCY = 43  # piston and rod mass [kg]
P_BCY = 44  # piston viscous (seal) friction [N s/m]
P_KLC = 45  # load-cell stiffness [N/m]
P_CLC = 46  # load-cell (joint) damping [N s/m]
# supply output stage
P_CBUS = 47  # bus capacitance: supply output plus ACU DC link [F]
P_GCV = 48  # CV regulator transconductance [A/V]
P_INV_TCV = 49  # 1 / integral time of the CV regulator [1/s]
P_PMAX = 50  # autoranging power envelope [W]
P_IRATED = 51  # current rating [A]
P_ISINK = 52  # down-programmer sink current [A]
P_CBYP = 53  # conductance of the open bypass valve A <-> B [m^3/s/Pa]
# Hall sensors and the ACU's use of them
P_HALL_OFS = 54  # effect: Hall-sensor misalignment [30-degree electrical units], 0 = off;
# the sensors read theta_e + offset (all three shifted alike)
P_HALL_TOUT = 55  # no edge for this long [s]: the ACU's speed measurement reads zero
P_XCREEP = 56  # rod travel at creep speed before the end of stroke [m]
P_STALL_X = 57  # end zone [m]: a stall (speed time-out while moving) inside it is the
# end stop (end of stroke); outside it the ACU keeps driving
P_TBRAKE = 58  # torque of the electromagnetic brake on the motor shaft [N m]
# effect library (effects.py, effect_physics.py; zero = off). R(T), ke(T) and the extra
# Coulomb/viscous friction are packed into P_R, P_KE, P_TC and P_B themselves.
P_LOCK_F = 59  # lock: latch force at the extended end [N]
P_LOCK_INV_X = 60  # lock: 1 / travel over which it falls to 0 [1/m]
P_BRK = 61  # friction: Stribeck breakaway torque above Coulomb at standstill [N m]
P_BDR = 62  # backdrive_efficiency: 1 - eta_back / eta_direct
P_IRON_H = 63  # iron_loss: hysteresis torque P_h / w_ref [N m]
P_IRON_E = 64  # iron_loss: eddy torque per speed P_e / w_ref^2 [N m s/rad]
P_UTH = 65  # inverter_drop: threshold drop per conducting device [V]
P_RON = 66  # inverter_drop: on-resistance per conducting device [ohm]
P_ESW = 67  # inverter_drop: switching energy per PWM period per (V A) [J/(V A)]
P_FPWM = 68  # PWM carrier frequency [Hz] (1 / P_TPWM)
P_RS = 69  # source_resistance: supply terminals to ACU [ohm]
P_CLINK = 70  # source_resistance: ACU DC-link capacitance behind it [F]
P_BL = 71  # backlash: half the free play at the rod [m]
P_JMS = 72  # backlash: inertia on the motor side of the gap (motor, gearbox, screw)
# outside the workflow's library (effects.OUTSIDE: the plant renders it, hil discrepancy
# has no term for it; the control of its 'unexplained' verdict). Zero = off.
P_BAND_F = 73  # friction_band: friction force on the rod inside the band [N]
P_BAND_LO = 74  # friction_band: rod position where the band starts [m]
P_BAND_HI = 75  # friction_band: ... and where it ends [m]
N_PARAM = 76

# --- kinematics table `tab` (uniform in rod position, row i at x = i / P_TAB_INV_DX) ----
T_F1G = 0  # rod force at Nz = 1 [N], + tensile
T_JTOT = 1  # seed eq. 16 at this position [kg m^2]
T_DJDX = 2  # dJ_tot/dx_a [kg m]
N_TAB = 3

# --- record rows written by the kernels ------------------------------------------------
R_T = 0
R_X_MM = 1  # true position of the nut, k_x theta [mm]: the rod's unless backlash is on
R_SPEED_RPM = 2  # true shaft speed [rpm], + extending
R_IA = 3
R_IB = 4
R_IC = 5
R_IRMS = 6
R_VDEM = 7
R_DRIVE = 8
R_ACU = 9
R_FEXT = 10  # external rod force [N] (ideal load, or the load cell's): not the latch's
R_IDC = 11  # DC current into the bridge averaged over the record interval [A]
R_VDC = 12  # the ACU's bus voltage at the record instant [V] (its DC link)
R_WDEM_RPM = 13
R_ISUP = 14
R_REG = 15
R_XV = 16
R_P1 = 17
R_P2 = 18
R_YCY_MM = 19
R_VALVE = 20
R_FAVG = 21  # rod force averaged over the record interval [N] (an integrating ADC)
R_WMEAS_RPM = 22  # the ACU's speed measurement from Hall edge timing [rpm], + extending
R_HALL = 23  # Hall code H_a + 2 H_b + 4 H_c (1..6) at the record instant
R_XACU_MM = 24  # the ACU's rod position from its Hall edge count [mm]
R_VSUP = 25  # supply output voltage at its terminals [V] (= R_VDC without a source
# resistance)
R_VDC_AVG = 26  # the ACU's bus voltage averaged over the record interval [V]
R_XROD_MM = 27  # rod position beyond the backlash [mm] (= R_X_MM without it)
N_REC = 28
REC_NAMES = (
    "t_s", "position_mm", "speed_rpm", "ia_a", "ib_a", "ic_a", "phase_current_arms",
    "v_dem_v", "drive_mode", "acu_mode", "rod_force_n", "dc_current_a", "vdc_v",
    "speed_demand_rpm", "supply_current_a", "supply_regulation", "spool_position",
    "p_a_pa", "p_b_pa", "cylinder_position_mm", "valve_cmd", "rod_force_avg_n",
    "speed_measured_rpm", "hall_code", "acu_position_mm", "supply_voltage_v", "vdc_avg_v",
    "rod_position_mm",
)
