"""The model's balances evaluated on recorded blocks, and the named terms that change them.

Five balances, each an equation of the EMA model with every state taken from the record
(an equation error: nothing is integrated, so the extension's limit cycle cannot drift
it):

``power``
    DC power into the bridge = copper loss + shaft power:
    ``vdc idc = R sum(i^2) + w (J w' + T_fric(w) - T_load(F, w))``, where the load torque
    through the screw is ``kx F eta`` when the load drives the motor and ``kx F / eta``
    when the motor drives the load (seed 000 eq. 14-15).
``voltage``
    In continuous CDM, the pair's mean voltage ``min(V_dem, vdc)`` = ``2 ke |w| + 2 R I +
    (3/pi) w_e L I``, with ``I = sqrt(sum(i^2) / 2)`` the pair current (two phases carry
    +-I) and the last term the commutation (overlap) drop of a six-step drive: while the
    outgoing phase's current decays through its diode, the pair sees less than the bus
    (measured on the nominal model: 0.99 of (3/pi), the rest of the residual 0.23 V rms).
``torque``
    In continuous CDM while motoring, the pair's torque from the measured current ``2 ke
    I`` = the shaft's need ``sign(w) (J w' + T_fric(w) - T_load(F, w))``: the power
    balance's mechanical side without the factor ``|w|``, so a torque at low speed (a
    retraction's start, where the lock holds) is seen at its full size.
``supply``
    The supply's readback minus the ACU's bus voltage (100 ms windows) = 0: the model
    has no wiring between them.
``rod``
    The LVDT minus the ACU's position = ``F / k_lc`` (the load cell's compliance) plus a
    calibration offset, where the load cell feels a force (:data:`FORCE_OPEN_N`).

A *term* is a column: the change of one balance per unit of one parameter. Nuisance
terms re-calibrate the nominal parameters within their tolerance (a real actuator
differs from its data sheet); effect terms come from the effect library. All terms are
linear in their coefficient; an effect with a parameter that is not (the lock's travel)
is tried on a grid of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil.analysis.discrepancy.blocks import RPM, StrokeBlocks
from sim_targets.ema.effect_physics import ALPHA_CU, BETA_NDFEB, W_REF_IRON, W_STRIBECK

BALANCES = {"power": "W", "power_pulsing": "W", "voltage": "V", "torque": "N m", "supply": "V",
            "rod": "m"}
# The effects' constants, from the one place the plant takes them (one source of truth):
# copper's and NdFeB's temperature coefficients [1/K], the iron-loss reference speed and
# the breakaway's Stribeck speed [rad/s].
W_REF = W_REF_IRON
# The voltage balance holds while the bridge drives the motor; a block counts as motoring
# when its DC power is clearly positive: 10 W is ~7x what a well-kept bench's DC-current
# noise and offset (0.05 A each at 28 V) put on one block. Near zero power (an extension
# whose load balances its friction) the sign of a noisy reading would pick blocks at
# random, and there V_dem is not the pair's voltage (the current circulates).
SATURATED = 0.97  # V_dem / V_bus above which the drive is at full duty
P_MOTORING_W = 10.0


@dataclass(frozen=True)
class Model:
    """The parameters the balances need, from a parameter file (SI units)."""

    r: float  # phase resistance [ohm]
    ke: float  # back-EMF / torque constant [V s/rad]
    tc: float  # Coulomb friction [N m]
    b: float  # viscous friction [N m s/rad]
    w_stiction: float  # speed below which Coulomb friction is linear [rad/s]
    eta0: float
    eta_inf: float
    sigma_f: float  # [N]
    j: float  # shaft inertia on the bench [kg m^2]
    inductance: float  # phase inductance [H]
    pole_pairs: float
    kx: float  # rod travel per motor radian [m/rad]
    k_lc: float  # load-cell stiffness [N/m]
    f_pwm: float  # [Hz]
    rms_window_s: float  # the ACU's rms meter time constant [s]
    stroke: float  # full stroke [m]
    # The shaft friction's temperature factor (effect_physics.friction_temperature_factor
    # of the bearings' temperature): it scales the friction effect's terms as the plant
    # scales them. 1 in the lab.
    k_friction: float = 1.0
    prm: object = field(default=None, compare=False, repr=False)  # the parameters' source
    _ambient: dict = field(default_factory=dict, compare=False, repr=False)  # at()'s cache

    @classmethod
    def from_params(cls, prm) -> Model:
        from sim_targets.ema import layout as L
        from sim_targets.ema.effect_physics import friction_temperature_factor
        from sim_targets.ema.params import pack

        p, _ = pack(prm, "averaged")
        return cls(r=float(p[L.P_R]), ke=float(p[L.P_KE]), tc=float(p[L.P_TC]),
                   b=float(p[L.P_B]), w_stiction=float(p[L.P_WS]), eta0=float(p[L.P_ETA0]),
                   eta_inf=float(p[L.P_ETAINF]), sigma_f=1.0 / float(p[L.P_INV_SIGF]),
                   j=float(p[L.P_JBENCH]), inductance=float(p[L.P_L]), pole_pairs=float(p[L.P_ND]),
                   kx=float(p[L.P_KX]), k_lc=float(p[L.P_KLC]),
                   f_pwm=prm["electronics", "pwm_frequency"],
                   rms_window_s=prm["simulation", "rms_window"], stroke=float(p[L.P_STROKE]),
                   k_friction=friction_temperature_factor(
                       prm["effect_friction", "temperature_c"]), prm=prm)

    def at(self, ambient_c: float) -> Model:
        """This model for a stroke at ``ambient_c`` [degC] (its copper, magnets and
        bearings soaked there: sim_targets.ema.effects.at_ambient); itself at 20 C.
        Approximate for two columns: the winding's and the magnet's per kelvin use the
        soaked R and ke (the local sensitivity), ~15 % small for the winding at -20 C;
        no separating plan soaks for those effects (effects.FOLLOWS_AMBIENT)."""
        from sim_targets.ema.effects import AMBIENT_C, at_ambient

        if ambient_c == AMBIENT_C or self.prm is None:
            return self
        if ambient_c not in self._ambient:
            self._ambient[ambient_c] = Model.from_params(at_ambient(self.prm, ambient_c))
        return self._ambient[ambient_c]

    def eta(self, f: np.ndarray) -> np.ndarray:
        return self.eta_inf + (self.eta0 - self.eta_inf) * np.exp(-np.abs(f) / self.sigma_f)


@dataclass
class Rows:
    """One balance's observations over many strokes: the nominal model's residual
    (measured - model) and everything the localisation and the split need per row."""

    balance: str
    residual: np.ndarray
    stroke: np.ndarray  # index into the stroke list
    t: np.ndarray  # from the move command [s]
    features: dict[str, np.ndarray]  # region of each row: direction, phase, speed...
    columns: dict[str, np.ndarray] = field(default_factory=dict)  # term name -> column

    @property
    def n(self) -> int:
        return int(self.residual.size)


def friction_torque(m: Model, w: np.ndarray) -> np.ndarray:
    return m.tc * np.clip(w / m.w_stiction, -1.0, 1.0) + m.b * w


def load_torque(m: Model, w: np.ndarray, f: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """The load's torque at the shaft: ``kx F`` reduced by eta when it drives the motor
    (power from the load), amplified by 1/eta when the motor drives it."""
    t_ideal = m.kx * f
    return np.where(t_ideal * w > 0.0, t_ideal * eta, t_ideal / eta)


def _features(b: StrokeBlocks, sel: np.ndarray, m: Model) -> dict[str, np.ndarray]:
    w = b.w[sel]
    t_ideal = m.kx * b.force[sel]
    return {
        "direction": np.full(int(sel.sum()), b.direction),
        "phase": b.phase[sel],
        "start": b.start[sel],
        "aiding": t_ideal * w > 0.0,  # the load drives the motor
        "speed_rpm": np.abs(w) / RPM,
        "current_a": np.sqrt(b.s2[sel] / 2.0),
        "grounded": b.grounded[sel],
        "x_mm": b.x[sel] * 1e3,
        "force_n": b.force[sel],
        "nz": np.full(int(sel.sum()), b.nz),
        "vdc_v": b.vdc[sel],
        "accel": b.dw[sel] * np.sign(b.direction),  # [rad/s^2], + speeding up
    }


def continuous_cdm(b: StrokeBlocks) -> np.ndarray:
    """Blocks in CDM throughout, after a block in CDM throughout (no mode change in or
    just before them: the voltage and torque balances hold there)."""
    return (b.cdm >= 1.0) & np.concatenate([[False], b.cdm[:-1] >= 1.0])


def power_rows(m0: Model, blocks: list[StrokeBlocks]) -> Rows:
    out = []
    for k, b in enumerate(blocks):
        m = m0.at(b.ambient_c)
        sel = b.moving & np.isfinite(b.p_dc) & np.isfinite(b.s2)
        w, dw, f, s2 = b.w[sel], b.dw[sel], b.force[sel], b.s2[sel]
        eta = m.eta(f)
        t_load = load_torque(m, w, f, eta)
        model = m.r * s2 + w * (m.j * dw + friction_torque(m, w) - t_load)
        t_ideal = m.kx * f
        aiding = t_ideal * w > 0.0
        deta_d0 = np.exp(-np.abs(f) / m.sigma_f)  # d eta / d eta0 (eta_inf fixed)
        # d(-w T_load)/d eta: aiding -w t_ideal; opposing +w t_ideal / eta^2
        dp_deta = np.where(aiding, -w * t_ideal, w * t_ideal / eta**2)
        cols = {
            "nuisance:R": m.r * s2,
            "nuisance:Tc": m.tc * np.clip(w / m.w_stiction, -1, 1) * w,
            "nuisance:B": m.b * w * w,
            "nuisance:eta0": m.eta0 * dp_deta * deta_d0,
            "nuisance:eta_inf": m.eta_inf * dp_deta * (1.0 - deta_d0),
            # sigma_f d/d sigma_f: the efficiency law's load scale (where |F| ~ sigma_f)
            "nuisance:sigma_f": dp_deta * (m.eta0 - m.eta_inf) * deta_d0 * np.abs(f)
            / m.sigma_f,
            "nuisance:J": m.j * dw * w,
            # the ACU's DC-current sensor offset [A]: a power error of V_bus times it
            # (tens of mA are usual for a shunt amplifier; 1.2 W at 28 V for 43 mA)
            "nuisance:idc_offset": b.vdc[sel],
            # effects (one unit of each coefficient)
            "winding_temperature:dT": m.r * ALPHA_CU * s2,
            "friction:coulomb_nm": m.k_friction * np.clip(w / m.w_stiction, -1, 1) * w,
            "friction:viscous_nms": m.k_friction * w * w,
            "friction:breakaway_nm": m.k_friction * np.sign(w) * np.exp(-(w / W_STRIBECK) ** 2)
            * w,
            "backdrive_efficiency:dratio": np.where(aiding, -w * t_ideal * eta, 0.0),
            "iron_loss:hysteresis_w": np.abs(w) / W_REF,
            "iron_loss:eddy_w": (w / W_REF) ** 2,
            "inverter_drop:u_th_v": b.i_abs[sel],
            "inverter_drop:r_on_ohm": s2,
            "inverter_drop:e_sw_uj": (1e-6 * m.f_pwm * (b.vdc[sel] / 28.0)
                                      * (np.sqrt(s2 / 2.0) / 10.0) * b.cdm[sel]),
        }
        # the lock: a force opposing the retraction near the extended end (see lock_columns)
        cols["lock:distance_m"] = np.where(b.direction < 0, m.stroke - b.x[sel], np.inf)
        cols["lock:drive"] = np.where(b.direction < 0, np.abs(w) * m.kx / eta, 0.0)
        out.append((k, b, sel, b.p_dc[sel] - model, cols))
    return _stack("power", out, m0)


def voltage_rows(m0: Model, blocks: list[StrokeBlocks]) -> Rows:
    out = []
    for k, b in enumerate(blocks):
        m = m0.at(b.ambient_c)
        continuous = continuous_cdm(b)
        # Not where V_dem reaches the bus (the applied voltage is then the bus voltage as
        # the ACU measures it: the balance would be about the bus sensor's offset, not
        # the motor).
        sel = (continuous & b.moving & (b.p_dc > P_MOTORING_W) & (np.abs(b.w) > 500 * RPM)
               & np.isfinite(b.vdem) & np.isfinite(b.vdc) & (b.vdem < SATURATED * b.vdc))
        w, s2 = np.abs(b.w[sel]), b.s2[sel]
        i = np.sqrt(s2 / 2.0)
        applied = np.minimum(b.vdem[sel], b.vdc[sel])
        commutation = (3.0 / math.pi) * m.pole_pairs * w * m.inductance * i
        model = 2.0 * m.ke * w + 2.0 * m.r * i + commutation
        cols = {
            "nuisance:R": 2.0 * m.r * i,
            "nuisance:ke": 2.0 * m.ke * w,
            "nuisance:L": commutation,
            "winding_temperature:dT": 2.0 * m.r * ALPHA_CU * i,
            "magnet_temperature:dT": 2.0 * m.ke * BETA_NDFEB * w,
            "inverter_drop:u_th_v": np.full(w.size, 2.0),
            "inverter_drop:r_on_ohm": 2.0 * i,
        }
        out.append((k, b, sel, applied - model, cols))
    return _stack("voltage", out, m0)


def torque_rows(m0: Model, blocks: list[StrokeBlocks]) -> Rows:
    """The torque balance's rows: continuous CDM (this block and the one before), motoring
    (as the voltage balance's), every torque signed along the motion. The mechanical
    terms are the power balance's divided by ``|w|``; the electrical ones (R, the
    inverter's drop, the winding's temperature, the DC-current offset) are not in it."""
    out = []
    for k, b in enumerate(blocks):
        m = m0.at(b.ambient_c)
        continuous = continuous_cdm(b)
        sel = (continuous & b.moving & (b.p_dc > P_MOTORING_W) & (np.abs(b.w) > 100 * RPM)
               & np.isfinite(b.s2))
        w, dw, f = b.w[sel], b.dw[sel], b.force[sel]
        sgn = np.sign(w)
        i = np.sqrt(b.s2[sel] / 2.0)
        eta = m.eta(f)
        model = sgn * (m.j * dw + friction_torque(m, w) - load_torque(m, w, f, eta))
        t_ideal = m.kx * f
        aiding = t_ideal * w > 0.0
        deta_d0 = np.exp(-np.abs(f) / m.sigma_f)
        # d(-sgn T_load)/d eta: aiding -sgn t_ideal; opposing +sgn t_ideal / eta^2
        dt_deta = np.where(aiding, -sgn * t_ideal, sgn * t_ideal / eta**2)
        cols = {
            # the gain from the rms current to the pair's torque: 2 ke in an ideal
            # six-step drive, its own coefficient here (the commutation's overlap and
            # the meter's ripple change it, not the back-EMF the voltage balance reads)
            "nuisance:kt": 2.0 * m.ke * i,
            "nuisance:Tc": m.tc * np.abs(np.clip(w / m.w_stiction, -1, 1)),
            "nuisance:B": m.b * np.abs(w),
            "nuisance:eta0": m.eta0 * dt_deta * deta_d0,
            "nuisance:eta_inf": m.eta_inf * dt_deta * (1.0 - deta_d0),
            "nuisance:sigma_f": dt_deta * (m.eta0 - m.eta_inf) * deta_d0 * np.abs(f)
            / m.sigma_f,
            "nuisance:J": m.j * dw * sgn,
            # effects (one unit of each coefficient). A hotter magnet lowers the torque
            # per ampere: the record then needs more current than the model, and ke
            # stands on the measured side here, hence the sign.
            "magnet_temperature:dT": -2.0 * m.ke * BETA_NDFEB * i,
            # the mechanical ones: the power balance's over |w|
            "friction:coulomb_nm": m.k_friction * np.abs(np.clip(w / m.w_stiction, -1, 1)),
            "friction:viscous_nms": m.k_friction * np.abs(w),
            "friction:breakaway_nm": m.k_friction * np.exp(-(w / W_STRIBECK) ** 2),
            "backdrive_efficiency:dratio": np.where(aiding, -sgn * t_ideal * eta, 0.0),
            "iron_loss:hysteresis_w": np.full(w.size, 1.0 / W_REF),
            "iron_loss:eddy_w": np.abs(w) / W_REF**2,
        }
        # The measured torque is the model's minus its need: a lock needs more current.
        cols["lock:distance_m"] = np.where(b.direction < 0, m.stroke - b.x[sel], np.inf)
        cols["lock:drive"] = np.where(b.direction < 0, m.kx / eta, 0.0)
        out.append((k, b, sel, 2.0 * m.ke * i - model, cols))
    return _stack("torque", out, m0)


def supply_rows(m: Model, blocks: list[StrokeBlocks]) -> Rows:
    res, stroke, t, cols, feats = [], [], [], [], []
    for k, b in enumerate(blocks):
        sw = b.supply
        if sw["t"].size == 0:
            continue
        res.append(sw["v_supply"] - sw["vdc"])
        stroke.append(np.full(sw["t"].size, k))
        t.append(sw["t"])
        cols.append(sw["idc"])
        feats.append({"direction": np.full(sw["t"].size, b.direction),
                      "current_a": sw["idc"], "vdc_v": sw["vdc"]})
    if not res:
        return Rows("supply", np.zeros(0), np.zeros(0, int), np.zeros(0), {})
    return Rows("supply", np.concatenate(res), np.concatenate(stroke), np.concatenate(t),
                {k: np.concatenate([f[k] for f in feats]) for k in feats[0]},
                {"nuisance:offset": np.ones(sum(r.size for r in res)),
                 "source_resistance:r_source_ohm": np.concatenate(cols)})


# Blocks whose load-cell force is within this of zero are not in the rod balance [N]:
# there the gap of a backlash may be open (the servo cannot push through its dead zone,
# the cell reads its own bias, ~0.5 N), and where in the play the rod sits is not a
# function of the force. Measured on six-case data with a 0.15 mm backlash hidden (seed
# 0): the crossing at a retraction's start takes 6-7 blocks at 0.05-0.75 N while the
# LVDT over the ACU's position sweeps the play; sign(F) put them all on its far side, a
# region 0.019 mm off at z = -41 that kept the backlash from its name. 10 N is 5 times
# the synthetic load cell's bias spread (2 N) and 30 times its noise over a block.
FORCE_OPEN_N = 10.0


def rod_rows(m0: Model, blocks: list[StrokeBlocks]) -> Rows:
    out = []
    for k, b in enumerate(blocks):
        m = m0.at(b.ambient_c)
        sel = (np.isfinite(b.rod_minus_acu) & (b.phase != "end")
               & (np.abs(b.force) >= FORCE_OPEN_N))
        f = b.force[sel]
        model = f / m.k_lc
        cols = {"nuisance:offset": np.ones(int(sel.sum())),
                "backlash:backlash_mm": 0.5e-3 * np.sign(f)}
        out.append((k, b, sel, b.rod_minus_acu[sel] - model, cols))
    return _stack("rod", out, m0)


def _stack(name: str, parts, m: Model) -> Rows:
    parts = [p for p in parts if p[2].any()]
    if not parts:
        return Rows(name, np.zeros(0), np.zeros(0, int), np.zeros(0), {})
    feats = [_features(b, sel, m) for _, b, sel, _, _ in parts]
    keys = parts[0][4].keys()
    return Rows(
        name,
        np.concatenate([r for *_, r, _ in parts]),
        np.concatenate([np.full(int(sel.sum()), k) for k, _, sel, _, _ in parts]),
        np.concatenate([b.t[sel] for _, b, sel, _, _ in parts]),
        {f: np.concatenate([x[f] for x in feats]) for f in feats[0]},
        {c: np.concatenate([cols[c] for *_, cols in parts]) for c in keys},
    )


def subset(r: Rows, sel: np.ndarray, balance: str | None = None) -> Rows:
    """The rows ``sel`` of ``r`` (as the balance ``balance``, default its own)."""
    return Rows(balance or r.balance, r.residual[sel], r.stroke[sel], r.t[sel],
                {k: v[sel] for k, v in r.features.items()},
                {k: v[sel] for k, v in r.columns.items()})


def all_rows(m: Model, blocks: list[StrokeBlocks]) -> dict[str, Rows]:
    """Every balance's rows. The power balance is two: blocks with Grounded Mode in them
    (the extension's pulsing: the block-mean equation is ~30x less exact there, the drive
    switching inside the block) and the continuous ones, each with its own noise level,
    so that the pulsing's error does not drown a watt at a retraction's start."""
    power = power_rows(m, blocks)
    pulsing = power.features["grounded"] > 0.0
    return {"power": subset(power, ~pulsing), "power_pulsing": subset(power, pulsing,
                                                                      "power_pulsing"),
            "voltage": voltage_rows(m, blocks), "torque": torque_rows(m, blocks),
            "supply": supply_rows(m, blocks),
            "rod": rod_rows(m, blocks)}


def lock_column(rows: Rows, travel_mm: float) -> np.ndarray:
    """The power the lock takes per newton of unlock force, for a travel: the latch force
    falls linearly from its full value at the extended end to 0 at ``travel_mm``."""
    d = rows.columns["lock:distance_m"]
    shape = np.clip(1.0 - d / (travel_mm * 1e-3), 0.0, 1.0)
    return rows.columns["lock:drive"] * shape

