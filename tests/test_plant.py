"""The plant reproduces what seed 000 observed (Fig. 7-10, section 5).

Signs: seed eq. 13, the motor speed is positive while extending. The Fig. 8 calibration
targets themselves are checked through ``hil simulate --json`` in test_fig8.py."""

import math

import numpy as np
import pytest

from sim_targets.ema import layout as L

PLATEAU_RPM = 5000.0


def _plateau(tr):
    return np.abs(np.abs(tr["speed_demand_rpm"]) - PLATEAU_RPM) < 1e-3


def _ripple_rpm(tr, window=50):
    """Speed ripple on the plateau: std of speed about its 50 ms moving mean."""
    sp = tr["speed_rpm"]
    mean = np.convolve(sp, np.ones(window) / window, mode="same")
    on = _plateau(tr)
    on[:window] = on[-window:] = False
    return float((sp - mean)[on].std())


@pytest.mark.parametrize("direction, sign", [("extend", 1.0), ("retract", -1.0)])
def test_nominal_stroke(stroke, direction, sign):
    m = stroke(1, 28, direction).metrics
    assert m["completed"]
    assert 225 <= m["stroke_mm"] <= 240
    assert 7 <= m["stroke_time_s"] <= 8
    assert m["plateau_speed_rpm"] == pytest.approx(sign * PLATEAU_RPM, rel=0.02)
    assert 1700 <= m["peak_rod_force_n"] <= 2000
    # Retracting against the load ~8 A rms (Fig. 8); extending, Grounded Mode brakes the
    # aiding load through the motor's own short circuit, which takes more.
    low, high = (7.0, 9.0) if direction == "retract" else (8.0, 16.0)
    assert low <= m["peak_phase_current_arms"] <= high


def test_signs_follow_eq_13_in_traces(stroke, prm):
    """x_a = k_x theta: position rises 0 -> ~232 mm while extending, the speed is positive
    then, and the ACU's Hall count agrees with the true rod position."""
    ext, ret = stroke(1, 28, "extend").trace, stroke(1, 28, "retract").trace
    assert ext["position_mm"][-1] > 225 and ext["position_mm"][0] < 1
    assert ret["position_mm"][0] > 225 and ret["position_mm"][-1] < 1
    assert np.median(ext["speed_rpm"][_plateau(ext)]) > 4500
    assert np.median(ret["speed_rpm"][_plateau(ret)]) < -4500
    # Speed and position agree in sign: d x_a / dt = k_x w.
    kx = prm["transmission", "screw_lead"] / (2 * math.pi * prm["transmission", "gear_ratio"])
    v = np.gradient(ext["position_mm"] * 1e-3, ext["t_s"])
    on = _plateau(ext)
    np.testing.assert_allclose(np.median(v[on]), kx * np.median(ext["speed_rpm"][on])
                               * 2 * math.pi / 60, rtol=0.01)
    edge_mm = kx * math.pi / (3 * prm["motor", "pole_pairs"]) * 1e3
    assert np.abs(ext["acu_position_mm"] - ext["position_mm"]).max() <= 0.5 * edge_mm + 1e-9


# Per case: early Grounded/CDM changes, total switches, Grounded share early on.
PULSING = {(1.0, 28.0): (30, 80, 0.08), (1.5, 22.0): (60, 150, 0.15),
           (3.5, 20.5): (80, 300, 0.4)}


@pytest.mark.parametrize("nz, vdc", list(PULSING))
def test_extension_under_tensile_load_pulses_then_drives_continuously(stroke, nz, vdc):
    """Section 5: extending under a tensile load the drive pulses Grounded/CDM (Fig. 7 at
    Nz 1 / 28 V, clearly at Nz 1.5 / 22 V, Fig. 9); as the load lowers it gives way to
    continuous CDM, with the speed hollow at the transition."""
    min_changes, min_switches, min_grounded = PULSING[(nz, vdc)]
    ext = stroke(nz, vdc, "extend")
    tr = ext.trace
    plat = _plateau(tr)
    early = plat & (np.cumsum(plat) < 0.3 * plat.sum())
    changes_early = np.count_nonzero(np.diff(tr["drive_mode"][early]) != 0)
    assert changes_early >= min_changes, "Grounded/CDM alternation early in the stroke"
    assert ext.metrics["mode_switches"] >= min_switches
    grounded = tr["drive_mode"] == L.DRIVE_GROUNDED
    assert grounded[early].mean() > min_grounded
    # The pulsing thins out as the load lowers and gives way to CDM: over the last 0.3 s
    # of the plateau the Grounded share is under a third of the early one, the last half
    # second holds a CDM stretch of 0.1 s or more, and the last pulse comes below 3/4 of
    # the peak force. Where exactly the last pulse falls is a phase of the limit cycle
    # (Nz 3.5 / 20.5 V: 6.39, 6.44 and 6.49 s on 1, 2 and 5 us grids, the plateau ending
    # at 6.55 s), so it is not asserted.
    t, force = tr["t_s"], np.abs(tr["rod_force_n"])
    t_end = t[np.flatnonzero(plat)[-1]]
    assert grounded[plat & (t > t_end - 0.3)].mean() < grounded[early].mean() / 3
    tail = np.flatnonzero(plat & (t > t_end - 0.5))
    cdm_tail = np.r_[0, (~grounded[tail]).astype(np.int8), 0]
    edges = np.flatnonzero(np.diff(cdm_tail))
    assert np.max(edges[1::2] - edges[::2]) * np.median(np.diff(t)) >= 0.1
    last = int(np.flatnonzero(plat & grounded)[-1])
    assert force[last] < 0.75 * force.max()
    # The hollow: the speed lags the demand after the pulsing ends (the PI's integral
    # was held near 0 while braking; CDM has no grip until V_dem exceeds the back-EMF).
    m = ext.metrics
    assert m["hollow_depth_rpm"] > 150
    assert 0.0 <= m["hollow_t_s"] - t[last] <= 1.0
    # The speed limit cycle is far rougher than retraction's tracking.
    ret = stroke(nz, vdc, "retract")
    assert _ripple_rpm(tr) > 10 * max(_ripple_rpm(ret.trace), 1.0)
    if abs(ret.metrics["plateau_speed_rpm"]) > 0.95 * PLATEAU_RPM:  # not bus-saturated
        assert ret.metrics["hollow_depth_rpm"] < 0.3 * m["hollow_depth_rpm"]


def test_retraction_is_continuous_cdm_on_the_plateau(stroke):
    tr = stroke(1, 28, "retract").trace
    plat = _plateau(tr)
    assert plat.sum() > 4000  # > 4 s of plateau
    assert np.all(tr["drive_mode"][plat] == L.DRIVE_CDM)


def test_low_voltage_saturates_speed_at_the_back_emf_limit(stroke, prm):
    lo, hi = stroke(1, 14, "retract"), stroke(1, 28, "retract")
    assert lo.metrics["completed"]
    assert abs(lo.metrics["plateau_speed_rpm"]) < 0.9 * abs(hi.metrics["plateau_speed_rpm"])
    # Back-EMF limit: two phases in series, V = 2 ke w + 2 R I. The saturated plateau
    # speed sits just under (V - 2 R I_dc) / (2 ke) and well above half of it.
    tr = lo.trace
    plat = _plateau(tr)
    ke, r = prm["motor", "ke"], prm["motor", "phase_resistance"]
    i_pair = np.median(np.abs(np.stack([tr["ia_a"], tr["ib_a"], tr["ic_a"]]))[:, plat].max(0))
    w_limit = (14.0 - 2 * r * i_pair) / (2 * ke) * 60 / (2 * math.pi)
    assert 0.85 * w_limit < abs(lo.metrics["plateau_speed_rpm"]) <= 1.02 * w_limit
    assert lo.metrics["stroke_time_s"] > hi.metrics["stroke_time_s"]


@pytest.mark.parametrize("fidelity", ["switching", "averaged"])
@pytest.mark.parametrize("nz, vdc, direction", [(1, 28, "extend"), (1, 28, "retract"),
                                                (3.5, 20.5, "extend")])
def test_energy_balance_closes(stroke, fidelity, nz, vdc, direction):
    e = stroke(nz, vdc, direction, fidelity).energy
    assert e["balance_error"] < 0.01
    assert e["copper_loss_j"] > 0 and e["friction_loss_j"] > 0 and e["transmission_loss_j"] > 0
    if direction == "retract":
        assert e["energy_out_j"] > 0 and e["energy_in_j"] > e["energy_out_j"]
    else:  # the tensile load drives the extension: work flows from the load
        assert e["energy_out_j"] < 0


@pytest.mark.parametrize("nz, vdc, direction", [(1, 28, "extend"), (1, 28, "retract"),
                                                (3.5, 20.5, "extend")])
def test_averaged_matches_switching(stroke, nz, vdc, direction):
    sw, av = stroke(nz, vdc, direction), stroke(nz, vdc, direction, "averaged")
    n = min(len(sw.trace["t_s"]), len(av.trace["t_s"]))
    assert np.allclose(sw.trace["t_s"][:n], av.trace["t_s"][:n], rtol=0, atol=1e-9)  # same instants
    stroke_mm = sw.metrics["stroke_mm"]
    dx = np.abs(sw.trace["position_mm"][:n] - av.trace["position_mm"][:n]).max()
    assert dx < 0.02 * stroke_mm
    assert av.metrics["plateau_speed_rpm"] == pytest.approx(sw.metrics["plateau_speed_rpm"],
                                                            rel=0.03)


def test_same_inputs_give_identical_results(prm):
    from sim_targets.ema import simulate_stroke

    a = simulate_stroke(prm, nz=1.5, vdc=22, direction="extend", fidelity="averaged")
    b = simulate_stroke(prm, nz=1.5, vdc=22, direction="extend", fidelity="averaged")
    for k in a.trace:
        assert np.array_equal(a.trace[k], b.trace[k]), k
    assert a.energy == b.energy


def test_chunked_advance_equals_one_call(prm):
    """The bench advances the plant one tick at a time: chunking must not change a sample."""
    from sim_targets.ema import Plant

    runs = []
    for chunk in (0.2, 1e-3, 7e-4):
        plant = Plant(prm, "averaged")
        plant.set_inputs(vdc=28.0, nz=1.0, cmd=L.CMD_DOWN)
        rows = [plant.advance(chunk) for _ in range(round(0.2 / chunk))]
        runs.append(np.concatenate(rows))
    assert np.array_equal(runs[0], runs[1]) and np.array_equal(runs[0], runs[2])


@pytest.mark.parametrize("fidelity", ["averaged", "switching"])
def test_ticks_in_one_call_equal_one_call_per_tick(prm, fidelity):
    """The replay runs a stroke's recorded inputs through ``advance_each`` (one compiled
    loop); the bench sets the inputs and advances one tick at a time. Same arithmetic:
    every sample identical, with the load force and bus voltage changing each tick."""
    from sim_targets.ema import Plant

    n = 300
    rng = np.random.default_rng(7)
    f = -4000.0 + 500.0 * rng.standard_normal(n)
    v = 28.0 + 0.5 * rng.standard_normal(n)
    one, each = Plant(prm, fidelity), Plant(prm, fidelity)
    for plant in (one, each):
        plant.set_inputs(vdc=28.0, f_ext=0.0, cmd=L.CMD_DOWN)
    rows = []
    for i in range(n):
        one.set_inputs(f_ext=f[i], vdc=v[i])
        rows.append(one.advance(1e-3))
    u = np.repeat(each.u[None, :], n, axis=0)
    u[:, L.U_FEXT], u[:, L.U_VDC] = f, v
    got = each.advance_each(1e-3, u)
    assert np.array_equal(np.concatenate(rows), got)
    assert np.array_equal(one.x, each.x) and np.array_equal(one.u, each.u)
    assert abs(got[-1, L.R_X_MM]) > 1.0  # it moved: a stroke, not a plant at rest
