"""Landing-gear kinematics (seed eq. 11-12) and the inertia of eq. 16."""

import math

import numpy as np

from sim_targets.ema import layout as L
from sim_targets.ema.params import pack


def test_stroke_and_1g_force_match_the_paper(prm):
    s = prm.kinematics.sample()
    assert 225e-3 < s["x"][-1] < 240e-3  # ~230 mm (Fig. 7)
    assert np.all(np.diff(s["x"]) > 0)  # rod extends monotonically as the leg goes down
    assert 1.6e3 < s["f1g"].max() < 2.0e3  # ~1.8 kN at Nz = 1 (Fig. 7)
    assert s["f1g"][0] == s["f1g"].max()  # heaviest with the leg stowed
    assert s["f1g"][-1] < 0 < s["f1g"][len(s["f1g"]) // 2]  # slightly over centre at the end


def test_horn_radius_is_the_derivative_of_the_stroke(prm):
    kin = prm.kinematics
    a = np.linspace(0.1, 1.5, 50)
    da = 1e-6
    numeric = (kin.pin_length(a + da) - kin.pin_length(a - da)) / (2 * da)
    assert np.allclose(kin.horn_radius(a), numeric, rtol=1e-6)


def test_inertia_table_follows_eq16(prm):
    p, tab = pack(prm, "averaged")
    v = prm.values
    kx = v["transmission", "screw_lead"] / (2 * math.pi * v["transmission", "gear_ratio"])
    s = prm.kinematics.sample()
    i = len(s["x"]) // 3
    row = int(round(s["x"][i] * p[L.P_TAB_INV_DX]))
    expected = (v["motor", "rotor_inertia"] + v["transmission", "gearbox_inertia"]
                + v["transmission", "screw_inertia"] / v["transmission", "gear_ratio"] ** 2
                + kx**2 * (v["transmission", "nut_mass"]
                           + v["kinematics", "leg_inertia"] / s["h"][i] ** 2))
    assert abs(tab[row, L.T_JTOT] - expected) / expected < 2e-3
