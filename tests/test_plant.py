"""The plant reproduces what seed 000 observed (Fig. 7-10, section 5)."""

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


@pytest.mark.parametrize("direction", ["extend", "retract"])
def test_nominal_stroke(stroke, direction):
    m = stroke(1, 28, direction).metrics
    assert m["completed"]
    assert 200 <= m["stroke_mm"] <= 260
    assert 5 <= m["stroke_time_s"] <= 10
    assert 4500 <= m["plateau_speed_rpm"] <= 5500
    assert 4 <= m["peak_phase_current_arms"] <= 12
    assert 1500 <= m["peak_rod_force_n"] <= 2100


def test_paper_signs_in_traces(stroke):
    tr = stroke(1, 28, "extend").trace
    assert tr["position_mm"][-1] > 200 and tr["position_mm"][0] < 5  # rises 0 -> ~230 mm
    assert np.median(tr["speed_rpm"][_plateau(tr)]) < -4500  # extension speed is negative
    assert np.median(stroke(1, 28, "retract").trace["speed_rpm"]) > 0


@pytest.mark.parametrize("nz, vdc", [(3.5, 20.5), (1.5, 22.0)])
def test_extension_under_tensile_load_pulses_then_drives_continuously(stroke, nz, vdc):
    ext = stroke(nz, vdc, "extend")
    tr = ext.trace
    plat = _plateau(tr)
    early = plat & (np.cumsum(plat) < 0.3 * plat.sum())
    changes_early = np.count_nonzero(np.diff(tr["drive_mode"][early]) != 0)
    assert changes_early >= 40, "Grounded/CDM alternation early in the stroke"
    assert ext.metrics["mode_switches"] >= 100
    grounded = tr["drive_mode"] == L.DRIVE_GROUNDED
    assert grounded[early].mean() > 0.1
    # As the load falls (< 15 % of its peak), the drive is continuous CDM.
    force = np.abs(tr["rod_force_n"])
    light = plat & (force < 0.15 * force.max())
    assert light.sum() > 100
    assert not grounded[light].any()
    # The speed limit cycle ("hollow") is far rougher than retraction's tracking.
    ret = stroke(nz, vdc, "retract")
    assert _ripple_rpm(tr) > 10 * max(_ripple_rpm(ret.trace), 1.0)


def test_retraction_is_continuous_cdm_on_the_plateau(stroke):
    tr = stroke(1, 28, "retract").trace
    plat = _plateau(tr)
    assert plat.sum() > 4000  # > 4 s of plateau
    assert np.all(tr["drive_mode"][plat] == L.DRIVE_CDM)


def test_low_voltage_saturates_speed_at_the_back_emf_limit(stroke, prm):
    lo, hi = stroke(1, 14, "retract"), stroke(1, 28, "retract")
    assert lo.metrics["completed"]
    assert lo.metrics["plateau_speed_rpm"] < 0.9 * hi.metrics["plateau_speed_rpm"]
    # Back-EMF limit: two phases in series, V = 2 ke w + 2 R I. The saturated plateau
    # speed sits just under (V - 2 R I_dc) / (2 ke) and well above half of it.
    tr = lo.trace
    plat = _plateau(tr)
    ke, r = prm["motor", "ke"], prm["motor", "phase_resistance"]
    i_pair = np.median(np.abs(np.stack([tr["ia_a"], tr["ib_a"], tr["ic_a"]]))[:, plat].max(0))
    w_limit = (14.0 - 2 * r * i_pair) / (2 * ke) * 60 / (2 * math.pi)
    assert 0.85 * w_limit < lo.metrics["plateau_speed_rpm"] <= 1.02 * w_limit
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
