"""Bridge, motor shapes and commutation at the kernel level."""

import numpy as np
import pytest

from sim_targets.ema import Plant
from sim_targets.ema import layout as L
from sim_targets.ema.bridge import PAIR_NEG, PAIR_POS, sector, shapes


def test_trapezoids_are_flat_topped_in_their_sector():
    for s in np.linspace(0, 12, 1201, endpoint=False):
        f = shapes(s)
        # 120-degree flat tops: two phases flat at +1/-1, the third on its ramp, so the sum
        # is a triangular zero-sequence EMF that a star connection cannot drive current with.
        assert abs(sum(f)) <= 1.0 + 1e-12
        q = sector(s)
        # eq. 7-9: the +1 demand phase sits on its flat top, the -1 phase on its floor
        assert f[PAIR_POS[q]] == 1.0 and f[PAIR_NEG[q]] == -1.0


def _floating_bridge(prm, w, ia=0.0, ib=0.0):
    """A plant mid-move with every switch off until the next ACU sample (10 ms away)."""
    plant = Plant(prm, "switching")
    x = plant.x
    x[L.S_ACU] = L.ACU_MOVE_DOWN
    x[L.S_DRIVE] = L.DRIVE_OFF
    x[L.S_STEP] = 1.0  # next firmware sample is 9999 steps ahead
    x[L.S_W], x[L.S_IA], x[L.S_IB] = w, ia, ib
    x[L.S_TH] = -0.1 / plant.p[L.P_KX]  # mid-stroke
    plant.set_inputs(vdc=28.0, nz=0.0)
    return plant


def test_off_bridge_freewheels_the_current_back_into_the_supply(prm):
    plant = _floating_bridge(prm, w=0.0, ia=5.0, ib=-5.0)
    e_mag0 = 0.5 * prm["motor", "phase_inductance"] * (5.0**2 * 2)
    plant.advance(1e-3)
    x = plant.x
    assert x[L.S_IA] == 0.0 and x[L.S_IB] == 0.0  # the diodes opened; no reversal
    assert x[L.S_EIN] < 0.0  # regenerated, through the upper diode of the outgoing phase
    assert -x[L.S_EIN] == pytest.approx(e_mag0 - x[L.S_ECU], rel=1e-3)


@pytest.mark.parametrize("w, conducts", [(500.0, False), (1200.0, True)])
def test_floating_phases_rectify_only_above_the_bus_voltage(prm, w, conducts):
    # Line-to-line back-EMF is 2 * ke * w: 16 V at 500 rad/s, 38 V at 1200 rad/s (bus 28 V).
    plant = _floating_bridge(prm, w=w)
    plant.advance(5e-3)
    x = plant.x
    if conducts:
        assert x[L.S_EIN] < -0.1  # the load-driven motor charges the bus through the diodes
        assert abs(x[L.S_W]) < w  # and is braked by it
    else:
        assert x[L.S_EIN] == 0.0 and x[L.S_ECU] == 0.0
