"""The effect library in the model (issue 12, item 1; sim_targets/ema/effect_physics.py).

Per effect, at its default magnitude: the signal its documentation says it moves moves by
at least the documented amount in both kernels, and the averaged kernel agrees with the
switching one on that shift within 20 %; the energy balance closes with it on; and a
physical check of the effect itself (the latch's work, R(T) in the voltage balance, the
backdriven efficiency in the shaft energy, the backlash offset flipping with the force
sign...). With every effect off the model is bit-identical to the one before the library
(tests/data/nominal_golden.json).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from sim_targets import ports
from sim_targets.ema import Plant, effects, load, simulate_stroke
from sim_targets.ema import effect_physics as fx
from sim_targets.ema import effect_shifts as ES
from sim_targets.ema import layout as L
from sim_targets.world import SimWorld

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
import nominal_golden  # noqa: E402  (a helper beside the tests, not a package)

RPM = 2 * math.pi / 60
# Tests that need a whole stroke: the switching kernel's (7-8 s of strokes, a few s of CPU
# each) runs with -m slow; its shifts are checked by the per-effect test above on the
# first seconds of each stroke in the default run.
WHOLE_STROKE = ["averaged", pytest.param("switching", marks=pytest.mark.slow)]
run, window, v_drop, x_gap = ES.run, ES.window, ES.v_drop, ES.x_gap
SHIFTS, FIDELITIES, AGREEMENT = ES.SHIFTS, ES.FIDELITIES, ES.AGREEMENT


def test_every_effect_of_the_library_has_a_documented_shift():
    assert set(SHIFTS) == set(effects.EFFECTS)


@pytest.mark.parametrize("name", list(SHIFTS))
def test_effect_moves_its_signal_in_both_kernels_alike(name):
    """The documented signal moves the documented way by at least the documented amount
    in the switching and in the averaged kernel, and the two agree within 20 %; the
    energy balance closes in each run (effect_shifts.SHIFTS: the runs are the first
    0.4-3 s of one stroke, shared with the other tests of this module)."""
    s = SHIFTS[name]
    shift = {}
    for fid in FIDELITIES:
        _, energy = run(name, fid, s.direction, s.nz, s.vdc, s.seconds)
        assert energy["balance_error"] < 0.01, (fid, energy)
        shift[fid] = s.measured(name, fid)
        assert math.copysign(1.0, shift[fid]) == math.copysign(1.0, s.minimum), (fid, shift)
        assert abs(shift[fid]) >= abs(s.minimum), f"{name} {fid}: {shift[fid]:+.3f} {s.unit}"
    assert shift["averaged"] == pytest.approx(shift["switching"], rel=AGREEMENT), shift


def test_docs_shift_table_is_the_commands_output():
    """docs/effects.md's "Measured shifts" is what `python -m sim_targets.ema.effect_shifts`
    writes now (the runs are the ones above, cached)."""
    text = (HERE.parent / "docs" / "effects.md").read_text()
    table = text[text.index(ES.BEGIN) + len(ES.BEGIN) + 1:text.index(ES.END)]
    assert table == ES.markdown(ES.measure_all())


# --- the effects off: the nominal model, bit for bit -----------------------------------------

def test_effects_off_is_bit_identical(stroke):
    gold = json.loads((HERE / "data" / "nominal_golden.json").read_text())
    for name, (fn, args) in nominal_golden.scenarios().items():
        if fn is nominal_golden.stroke_scenario and args[3] == "averaged":
            got = fn(*args, res=stroke(*args))  # the session's run (same parameters)
        else:
            got = fn(*args)  # the switching runs at the golden file's 1 us step
        assert got["sha256"] == gold[name]["sha256"], (name, got["energy"],
                                                      gold[name]["energy"])


def test_nominal_parameters_have_every_effect_off(prm):
    assert prm.effects == []
    for name in effects.EFFECTS:
        assert prm.with_values(effects.switched_on(name)).effects == [name]


# --- each effect's physics -------------------------------------------------------------------

@pytest.mark.parametrize("fidelity", ["switching", "averaged"])
def test_lock_work_is_the_latch_force_over_its_travel(fidelity):
    """A retraction from the extended end does F_u * travel / 2 of work against the latch
    (linear fall over the travel): 600 N x 4 mm / 2 = 1.2 J, booked in its own account."""
    _, e = run("lock", fidelity, "retract", 1.0, 28.0, 0.4)
    assert e["lock_work_j"] == pytest.approx(600.0 * 4e-3 / 2, rel=0.02)
    _, e0 = run(None, fidelity, "retract", 1.0, 28.0, 0.4)
    assert e0["lock_work_j"] == 0.0


def test_lock_acts_on_the_bench_and_the_load_cell_does_not_see_it():
    """The latch holds the rod to the EMA case: on the bench (servo bypassed: the cylinder
    follows freely) it costs the same work, and the load cell between rod and cylinder
    reads what it reads without it."""
    def retract(prm):
        w = SimWorld(prm, fidelity="averaged", start="extended", keep_history=True)
        w.set_bypass(True)
        w.program(28.0, 30.0, True)
        w.run_for(0.2)
        w.command(ports.ACU_CMD_MOVE_UP)
        w.run_for(0.5)
        return w.history(), w.energy()
    h0, _ = retract(load())
    h1, e1 = retract(load().with_values(effects.switched_on("lock")))
    assert e1["lock_work_j"] == pytest.approx(1.2, rel=0.02)
    moving = h1["acu_mode"] == L.ACU_MOVE_UP
    assert np.abs(h1["rod_force_avg_n"][moving]).max() < 300.0  # the bypassed cylinder
    assert np.abs(h1["rod_force_avg_n"] - h0["rod_force_avg_n"]).max() < 0.05 * 600.0
    assert window(h1, "dc_current_a", 0.2, 0.5) > window(h0, "dc_current_a", 0.2, 0.5) + 0.2


def _pair_current(tr, t0, t1):
    """Current in the conducting pair (the largest phase current) [A], mean over a window."""
    m = (tr["t_s"] > t0) & (tr["t_s"] <= t1)
    return float(np.abs(np.stack([tr["ia_a"], tr["ib_a"], tr["ic_a"]]))[:, m].max(0).mean())


@pytest.mark.parametrize("fidelity", ["switching", "averaged"])
def test_voltage_balance_of_the_resistive_effects(fidelity, prm):
    """Continuous CDM: V_dem = 2 ke w + 2 R I (+ the inverter's 2 U_th + 2 R_on I). The
    plateau's V_dem rises by 2 dR I for R(T) and by 2 (U_th + R_on I) for the inverter,
    and falls by ~2 dke w for the hot magnets (whose current rises by ke0/ke)."""
    base, _ = run(None, fidelity, "retract", 1.0, 28.0, 2.0)
    i_pair = _pair_current(base, 1.0, 2.0)
    w = abs(window(base, "speed_rpm", 1.0, 2.0)) * RPM
    r0, ke0 = prm["motor", "phase_resistance"], prm["motor", "ke"]

    def dv(name):
        tr, _ = run(name, fidelity, "retract", 1.0, 28.0, 2.0)
        return window(tr, "v_dem_v", 1.0, 2.0) - window(base, "v_dem_v", 1.0, 2.0), tr
    d_r = fx.winding_resistance(r0, 90.0) - r0
    assert dv("winding_temperature")[0] == pytest.approx(2 * d_r * i_pair, rel=0.25)
    inv = {p.key: p.default for p in effects.EFFECTS["inverter_drop"].params}
    assert dv("inverter_drop")[0] == pytest.approx(
        2 * (inv["u_th_v"] + inv["r_on_ohm"] * i_pair), rel=0.25)
    d_ke = fx.magnet_ke(ke0, 100.0) - ke0
    dvm, trm = dv("magnet_temperature")
    di = _pair_current(trm, 1.0, 2.0) - i_pair
    assert dvm == pytest.approx(2 * d_ke * w + 2 * r0 * di, rel=0.25)
    assert _pair_current(trm, 1.0, 2.0) / i_pair == pytest.approx(ke0 / fx.magnet_ke(ke0, 100.0),
                                                                  rel=0.05)


@pytest.mark.parametrize("fidelity", ["switching", "averaged"])
def test_loss_accounts_match_their_named_terms(fidelity):
    """The kernel's iron, friction and inverter accounts against the named-term formulas
    of effect_physics evaluated on the recorded (1 ms) trace."""
    base, e0 = run(None, fidelity, "retract", 1.0, 28.0, 2.0)
    tr, e = run("iron_loss", fidelity, "retract", 1.0, 28.0, 2.0)
    dt = 1e-3
    p_iron = fx.iron_loss_torque(tr["speed_rpm"], 6.0, 6.0) * tr["speed_rpm"] * RPM
    assert e["iron_loss_j"] == pytest.approx(float(p_iron.sum()) * dt, rel=0.02)
    tr, e = run("friction", fidelity, "retract", 1.0, 28.0, 2.0)
    extra = fx.extra_friction_torque(tr["speed_rpm"], 0.015, 1.5e-5, 0.02)
    assert e["friction_loss_j"] - e0["friction_loss_j"] == pytest.approx(
        float((extra * tr["speed_rpm"] * RPM).sum()) * dt, rel=0.03)
    tr, e = run("inverter_drop", fidelity, "retract", 1.0, 28.0, 2.0)
    if fidelity == "switching":
        # The 1 ms samples of the switching kernel all fall at the same phase of the PWM
        # period (the current ripple's low point): the phase currents' named term needs
        # the averaged kernel's smooth currents; here the accounts agree with its.
        _, ea = run("inverter_drop", "averaged", "retract", 1.0, 28.0, 2.0)
        for k in ("inverter_conduction_j", "inverter_switching_j"):
            assert e[k] == pytest.approx(ea[k], rel=0.05), k
        return
    p_cond = fx.inverter_conduction_power(np.stack([tr["ia_a"], tr["ib_a"], tr["ic_a"]]),
                                          0.3, 0.025)
    assert e["inverter_conduction_j"] == pytest.approx(float(p_cond.sum()) * dt, rel=0.03)
    chopping = (tr["drive_mode"] == L.DRIVE_CDM) & (tr["v_dem_v"] < tr["vdc_v"])
    p_sw = fx.switching_power(tr["vdc_v"], np.abs(np.stack([tr["ia_a"], tr["ib_a"],
                                                           tr["ic_a"]])).max(0),
                              30.0, 20e3, chopping)
    assert e["inverter_switching_j"] == pytest.approx(float(p_sw.sum()) * dt, rel=0.1)


@pytest.mark.parametrize("fidelity", WHOLE_STROKE)
def test_backdriven_screw_passes_ratio_times_the_direct_share(fidelity):
    """Extending, the tensile load drives the motor: what reaches the shaft (rod work less
    transmission loss) is eta * ratio of the rod's power instead of eta of it, and the
    Grounded/CDM pulsing gives way to continuous CDM earlier (the paper's transition)."""
    s0 = simulate_stroke(load(), nz=1.5, vdc=22, direction="extend", fidelity=fidelity)
    s1 = simulate_stroke(load().with_values(effects.switched_on("backdrive_efficiency")),
                         nz=1.5, vdc=22, direction="extend", fidelity=fidelity)
    def shaft(e):
        return -e["energy_out_j"] - e["transmission_loss_j"]
    assert shaft(s1.energy) / shaft(s0.energy) == pytest.approx(0.8, abs=0.01)
    assert s1.metrics["grounded_fraction"] < s0.metrics["grounded_fraction"] - 0.03
    assert s1.energy["balance_error"] < 0.01


@pytest.mark.parametrize("fidelity", ["switching", "averaged"])
def test_source_resistance_drops_the_acu_bus_by_r_times_i(fidelity):
    tr, _ = run("source_resistance", fidelity, "retract", 1.0, 28.0, 2.0)
    assert np.all(tr["supply_voltage_v"] == 28.0)  # the ideal supply's own terminals
    r_s = effects.EFFECTS["source_resistance"].param("r_source_ohm").default
    assert v_drop(tr, 1.0, 2.0) == pytest.approx(r_s * window(tr, "dc_current_a", 1.0, 2.0),
                                                 rel=0.02)


def test_supply_regulates_its_terminals_the_acu_sees_the_harness_drop():
    """The modelled 6032A holds its own terminals at VSET; the ACU's bus, behind the
    harness, sags by R_s I_dc; the supply's energy balance closes with the harness loss."""
    prm = load().with_values(effects.switched_on("source_resistance"))
    w = SimWorld(prm, fidelity="averaged", start="extended", keep_history=True)
    w.set_bypass(True)
    w.program(28.0, 30.0, True)
    w.run_for(0.3)
    w.command(ports.ACU_CMD_MOVE_UP)
    w.run_for(1.5)
    h = w.history()
    late = h["t_s"] > 1.0
    sup = np.array(h["supply_voltage_v"])[late]
    acu = h["vdc_avg_v"][late]
    assert np.abs(sup - 28.0).max() < 0.1
    assert np.mean(sup - acu) == pytest.approx(0.1 * h["dc_current_a"][late].mean(), rel=0.03)
    assert w.readback().v_out == pytest.approx(28.0, abs=0.1)
    assert w.feedback().vdc_v < w.readback().v_out - 0.1
    e = w.energy()
    assert e["source_resistance_j"] > 0.0
    assert e["supply_balance_error"] < 0.005


@pytest.mark.parametrize("fidelity", WHOLE_STROKE)
def test_backlash_offset_flips_with_the_transmitted_force(fidelity):
    """Retracting from the extended end: the nut first pushes the heavy leg in (the rod
    trails the motor side by the gap, rod - nut = +b/2 once the motor has crossed it,
    unloaded, and hit the far side: an impact, the speed jumps ahead then drops);
    extending under the tensile load the rod leads (+b/2); near the extended end, where
    the leg's moment reverses, the nut pushes it out against compression (-b/2)."""
    b = effects.EFFECTS["backlash"].param("backlash_mm").default
    full = simulate_stroke(load().with_values(effects.switched_on("backlash")), nz=1, vdc=28,
                           direction="extend", fidelity=fidelity)
    tr = full.trace
    gap = tr["rod_position_mm"] - tr["position_mm"]  # rod minus nut (true positions)
    moving = tr["acu_mode"] == L.ACU_MOVE_DOWN
    pull = moving & (tr["rod_force_n"] > 20.0)
    push = moving & (tr["rod_force_n"] < -20.0)
    assert pull.sum() > 1000 and push.sum() > 50
    assert np.median(gap[pull]) == pytest.approx(b / 2, abs=1e-6)
    # Pushing, the nut ends on the far side. The crossing, under the few tens of N left
    # where the leg's moment reverses, is slow: in the switching kernel it takes about
    # half of the push phase (median -0.0725 mm of -0.075 measured; the averaged kernel
    # is at -b/2 by then), so the median is only asked to be on the far half of the gap.
    last = gap[push][-len(gap[push]) // 4:]
    assert np.all(np.abs(last + b / 2) < 1e-6)
    assert np.median(gap[push]) < -b / 4
    assert full.energy["balance_error"] < 0.01
    ret, e = run("backlash", fidelity, "retract", 1.0, 28.0, 0.4)
    base, _ = run(None, fidelity, "retract", 1.0, 28.0, 0.4)
    assert e["end_stop_loss_j"] > 0.005  # the impact at the far side of the gap
    ahead = ret["speed_rpm"][:300] - base["speed_rpm"][:300]
    assert ahead.min() < -60.0  # retracting (negative): the unloaded motor runs ahead


def test_backlash_is_a_dead_zone_in_series_with_the_load_cell():
    """Braked EMA, the servo pulls then pushes: LVDT - ACU position is +b/2 + F/k_lc under
    tension and -b/2 + F/k_lc under compression."""
    prm = load().with_values(effects.switched_on("backlash"))
    b = 0.15e-3
    w = SimWorld(prm, fidelity="averaged", keep_history=True)
    w.plant.x[L.S_TH] = 0.1 / w.plant.p[L.P_KX]  # mid-stroke, braked
    w.plant.x[L.S_YCY] = 0.1
    w.plant.x[L.S_HSEC] = -1.0
    w.run_for(0.01)
    klc = float(w.plant.p[L.P_KLC])
    for valve, sign in ((0.05, 1.0), (-0.05, -1.0)):
        w.set_valve(valve)
        w.run_for(0.08)
        f = w.load_cell()
        assert sign * f > 1000.0
        offset = w.lvdt() - w.feedback().position_m
        edge = float(w.plant.p[L.P_KX]) * math.pi / 12  # the ACU count's resolution
        assert offset == pytest.approx(sign * b / 2 + f / klc, abs=edge / 2 + 1e-6)


@pytest.mark.parametrize("fidelity", ["switching", "averaged"])
@pytest.mark.parametrize("direction", ["extend", "retract"])
def test_friction_band_works_against_the_motion_inside_its_band_only(fidelity, direction):
    """The effect outside the library: 400 N over 85-115 mm (and the 2 mm edges, half
    each) is 400 N x 32 mm = 12.8 J per stroke, either way; in a 28 V retraction the DC
    current rises across the band (+1.06 A measured) and nowhere else; energy balanced."""
    prm = load()
    on = prm.with_values(effects.switched_on("friction_band"))
    assert on.effects == ["friction_band"] and "friction_band" not in effects.EFFECTS
    a = simulate_stroke(prm, nz=1.0, vdc=28.0, direction=direction, fidelity=fidelity)
    b = simulate_stroke(on, nz=1.0, vdc=28.0, direction=direction, fidelity=fidelity)
    assert a.energy["lock_work_j"] == 0.0
    assert b.energy["lock_work_j"] == pytest.approx(400.0 * 32e-3, rel=0.01)
    assert b.energy["balance_error"] < 0.01
    if direction == "retract":
        def idc(r, lo, hi):  # mean DC current [A] while the rod is between lo and hi [mm]
            x = r.trace["rod_position_mm"]
            return float(r.trace["dc_current_a"][(x > lo) & (x < hi)].mean())

        assert 0.8 < idc(b, 90, 110) - idc(a, 90, 110) < 1.4  # ~ F v / (V eta)
        for lo, hi in ((20, 70), (130, 200)):  # either side of the band and its edges
            assert abs(idc(b, lo, hi) - idc(a, lo, hi)) < 0.05, (lo, hi)


def test_a_friction_band_that_ends_before_it_starts_is_refused():
    with pytest.raises(ValueError, match=r"\[effect_friction_band\].to_mm must exceed from_mm"):
        load().with_values({("effect_friction_band", "force_n"): 400.0,
                            ("effect_friction_band", "from_mm"): 120.0,
                            ("effect_friction_band", "to_mm"): 100.0})


# --- all of them at once ---------------------------------------------------------------------

ALL_ON = {k: v for n in effects.ALL for k, v in effects.switched_on(n).items()}  # + the band


@pytest.mark.parametrize("fidelity, direction", [pytest.param("switching", "retract",
                                                              marks=pytest.mark.slow),
                                                 ("averaged", "retract"),
                                                 ("averaged", "extend")])
def test_energy_balance_closes_with_every_effect_on(fidelity, direction):
    prm = load().with_values(ALL_ON)
    assert set(prm.effects) == set(effects.ALL)
    r = simulate_stroke(prm, nz=1.5, vdc=22, direction=direction, fidelity=fidelity)
    assert r.metrics["completed"]
    e = r.energy
    assert e["balance_error"] < 0.01, e
    for k in ("iron_loss_j", "lock_work_j", "inverter_conduction_j", "inverter_switching_j"):
        assert e[k] > 0.0, k  # lock_work_j while extending: the friction band's


def test_switching_energy_balance_closes_with_every_effect_on_through_the_start():
    """The switching kernel with every effect on (the library's ten and the friction
    band), the default run's share of the whole stroke above: the first 1.5 s of a
    retraction from the latch (lock, breakaway, backlash impact, the ramp to the
    plateau), every added loss account filled. The band (85-115 mm) is not reached in
    1.5 s from the extended end: the latch's work is all there is in lock_work_j."""
    plant = Plant(load().with_values(ALL_ON), "switching", start="extended")
    plant.set_inputs(vdc=22.0, nz=1.5, cmd=L.CMD_UP)
    plant.advance(1.5)
    e = plant.energy()
    assert e["balance_error"] < 0.01, e
    for k in ("iron_loss_j", "lock_work_j", "inverter_conduction_j", "inverter_switching_j"):
        assert e[k] > 0.0, k
    assert e["lock_work_j"] == pytest.approx(600.0 * 4e-3 / 2, rel=0.05)


@pytest.mark.parametrize("name", list(effects.EFFECTS))
def test_energy_balance_closes_with_each_effect_on_averaged(name):
    prm = load().with_values(effects.switched_on(name))
    for nz, vdc in ((1.0, 28.0), (3.5, 20.5)):
        for d in ("extend", "retract"):
            r = simulate_stroke(prm, nz=nz, vdc=vdc, direction=d, fidelity="averaged")
            assert r.metrics["completed"], (name, nz, vdc, d)
            assert r.energy["balance_error"] < 0.01, (name, nz, vdc, d, r.energy)


def test_world_supply_balance_closes_with_every_effect_on():
    w = SimWorld(load().with_values(ALL_ON), fidelity="averaged", start="extended")
    w.set_bypass(True)
    w.program(28.0, 30.0, True)
    w.run_for(0.2)
    w.command(ports.ACU_CMD_MOVE_UP)
    w.run_for(1.0)
    e = w.energy()
    assert e["supply_balance_error"] < 0.005
    assert e["balance_error"] < 0.01


# --- the temperature law a plan's ambient drives ---------------------------------------------

def test_friction_temperature_law():
    assert fx.friction_temperature_factor(20.0) == 1.0
    assert fx.friction_temperature_factor(-20.0) == pytest.approx(math.e)
    assert fx.friction_temperature_factor(60.0) == pytest.approx(1 / math.e)
    cold = load().replace(effect_friction__temperature_c=-20.0)
    assert cold.effects == ["friction"]
    from sim_targets.ema.params import pack
    p0, _ = pack(load(), "averaged")
    p1, _ = pack(cold, "averaged")
    assert p1[L.P_TC] == pytest.approx(math.e * p0[L.P_TC])
    assert p1[L.P_B] == pytest.approx(math.e * p0[L.P_B])


def test_a_cold_soak_moves_copper_magnets_and_bearings_and_costs_current():
    """effects.at_ambient: each part's temperature moves with the ambient (R -15.7 %, ke
    +4.8 %, friction x e at -20 C); Plant.set_ambient soaks a running plant the same way,
    and back. Physically: a retraction at Nz 1 draws more current on its plateau cold
    (the friction's rise outweighs the copper's fall) and reaches the same speed."""
    from sim_targets.ema import Plant, simulate_stroke
    from sim_targets.ema.params import pack

    lab = load()
    cold = effects.at_ambient(lab, -20.0)
    assert effects.at_ambient(lab, 20.0) is lab
    p0, _ = pack(lab, "averaged")
    p1, _ = pack(cold, "averaged")
    assert p1[L.P_R] == pytest.approx(p0[L.P_R] * (1 - 40 * fx.ALPHA_CU))
    assert p1[L.P_KE] == pytest.approx(p0[L.P_KE] * (1 - 40 * fx.BETA_NDFEB))
    assert p1[L.P_TC] == pytest.approx(math.e * p0[L.P_TC])
    # an effect's temperature is its lab value moved by as much: a hot winding stays hot
    hot = lab.replace(effect_winding_temperature__t_winding_c=90.0)
    assert effects.at_ambient(hot, -20.0)["effect_winding_temperature", "t_winding_c"] == 50.0
    plant = Plant(lab, "averaged")
    plant.set_ambient(-20.0)
    assert (plant.p == p1).all()
    plant.set_ambient(20.0)
    assert (plant.p == p0).all()
    warm, chilled = (simulate_stroke(prm, nz=1.0, vdc=28.0, direction="retract",
                                     fidelity="averaged") for prm in (lab, cold))
    def plateau(res, key):
        dem = np.abs(res.trace["speed_demand_rpm"])
        return float(np.mean(res.trace[key][dem >= 0.995 * dem.max()]))

    i_lab, i_cold = (plateau(r, "phase_current_arms") for r in (warm, chilled))
    assert i_cold > i_lab + 1.0, (i_lab, i_cold)  # measured: 5.8 -> 7.8 A
    assert chilled.metrics["plateau_speed_rpm"] == pytest.approx(
        warm.metrics["plateau_speed_rpm"], rel=0.01)


# --- the registry, the parameter file and the signature table --------------------------------

def test_params_toml_holds_the_registry_at_its_off_values():
    text = (HERE.parent / "sim_targets" / "ema" / "params.toml").read_text()
    assert text[text.index("[effect_"):] == effects.toml_sections()


def test_signature_cases_are_the_six_case_plan():
    from hil.plans.plan_file import load_plan
    from sim_targets.ema import signatures

    plan = load_plan(HERE.parent / "plans" / "six_case.toml")
    assert tuple((c.nz, c.vdc) for c in plan.cases) == signatures.SIX_CASES
    assert all(tuple(s.direction for s in c.strokes) == signatures.DIRECTIONS
               for c in plan.cases)


def test_signature_cells_of_a_stroke(stroke):
    """The phases and cells the signature table is made of, on the nominal retraction."""
    from sim_targets.ema import signatures as S

    tr = stroke(1, 28, "retract", "averaged").trace
    ph = S.phases_of(tr)
    for p in ("start", "ramp", "plateau", "approach", "creep"):
        assert (ph == p).sum() > 10, p
    t_move = tr["t_s"][ph != ""]
    assert t_move[0] < tr["t_s"][ph == "ramp"][0] <= t_move[0] + S.START_S + 1e-3
    run_ = S.reduce(tr, "retract", tr["acu_position_mm"])
    assert run_.cells[("plateau", "speed")] == pytest.approx(5000, rel=0.01)
    assert run_.cells[("plateau", "x_lag")] == 0.0
    # No source resistance, no backlash: the drop is the rounding of the interval mean of
    # the bus voltage (S_VINT, a running integral); the rod is the nut, and the gap to the
    # ACU's position is its Hall count's quantisation, within one edge.
    assert run_.cells[("plateau", "v_drop")] == pytest.approx(0.0, abs=1e-9)
    assert np.all(tr["rod_position_mm"] == tr["position_mm"])
    edge = float(np.diff(np.unique(tr["acu_position_mm"])).min())
    assert abs(run_.cells[("plateau", "x_gap")]) < edge
    assert run_.cells[("stroke", "time")] == pytest.approx(stroke(1, 28, "retract", "averaged")
                                                           .metrics["stroke_time_s"], abs=0.02)


@pytest.mark.slow
def test_docs_signature_table_is_the_commands_output():
    """docs/effects.md holds what `python -m sim_targets.ema.signatures` writes now."""
    from sim_targets.ema import signatures as S

    text = (HERE.parent / "docs" / "effects.md").read_text()
    table = text[text.index(S.BEGIN) + len(S.BEGIN) + 1:text.index(S.END)]
    assert table == S.markdown(S.compute(jobs=2))
