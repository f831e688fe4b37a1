"""A case's ambient temperature (``ambient_c``) from the plan to the log and back: the
simulated bench soaks the EMA at it, every /case message of the case records it, and
the analysis replays each stroke at its own ambient (sim_targets.ema.effects.at_ambient).

One case at -20 C (extension + retraction, averaged plant, ~5 s), beside the shared
nominal log at the lab's 20 C."""

from dataclasses import replace

import numpy as np
import pytest

from hil.analysis.records import recorded_strokes
from hil.analysis.replay import replay_commanded, replay_stroke
from hil.logs.reader import iter_messages
from sim_targets.ema import load
from tests.plan_text import averaged_run, plan_toml

COLD_PLAN = plan_toml("cold-soak", """\
[[case]]
name = "cold"
nz = 1.0
vdc = 28.0
ambient_c = -20.0
""", settle_s=0.2)


@pytest.fixture(scope="module")
def cold_log(tmp_path_factory):
    return averaged_run(tmp_path_factory.mktemp("cold"), "cold", COLD_PLAN)


def _plateau_current(s) -> float:
    dem = np.abs(s.rec["speed_demand_rpm"])
    return float(np.mean(s.rec["phase_current_arms"][dem >= 0.995 * dem.max()]))


def test_the_cold_case_is_recorded_soaked_and_replayed_at_its_ambient(cold_log, nominal_log):
    cases = [m for _, _, m in iter_messages(cold_log, ("/case",))]
    assert cases and all(m["ambient_c"] == -20.0 for m in cases)
    # a plan that states no ambient writes none (its logs are as before)
    assert all("ambient_c" not in m for _, _, m in iter_messages(nominal_log, ("/case",)))
    events = " ".join(m["message"] for _, _, m in iter_messages(cold_log, ("/events",)))
    assert "ambient -20 C" in events
    cold, _, _ = recorded_strokes(cold_log)
    lab, _, _ = recorded_strokes(nominal_log)
    assert [s.ambient_c for s in cold] == [-20.0, -20.0]
    assert {s.ambient_c for s in lab} == {20.0}
    # the soak is physical: the retraction's plateau needs ~2 A more (friction x2.7)
    ret_cold, ret_lab = (next(s for s in ss if s.direction == "retract") for ss in (cold, lab))
    assert _plateau_current(ret_cold) > _plateau_current(ret_lab) + 1.0
    # the analysis replays the stroke at its own ambient: the record's current, where a
    # replay of the same stroke at the lab's would miss it by the friction's share
    prm = load()
    own = replay_stroke(prm, "averaged", ret_cold)
    at_lab = replay_stroke(prm, "averaged", replace(ret_cold, ambient_c=20.0))
    dem = np.abs(ret_cold.rec["speed_demand_rpm"])
    plateau = dem >= 0.995 * dem.max()
    err_own, err_lab = (np.abs(np.mean(r["phase_current_arms"][plateau]
                                       - ret_cold.rec["phase_current_arms"][plateau]))
                        for r in (own, at_lab))
    assert err_own < 0.1 < 1.0 < err_lab, (err_own, err_lab)


def test_a_cold_run_re_run_from_its_commands_reproduces_every_tick(cold_log):
    res = replay_commanded(cold_log)
    for name, err in res["max_error_lsb"].items():
        assert err <= 0.5 + 1e-6, (name, err)
