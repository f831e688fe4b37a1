"""Issue 13's "Ambiguous, then resolved", on the look-alike pair of the library that a
plan can separate: an inverter's conduction drop (threshold ``U_th`` + ``R_on I`` per
device) and a hotter winding (``alpha R0 dT I``). On the six-case plan both raise V_dem
and the copper-like loss together; only the threshold's share of the drop, largest at
light load, tells them apart.

Hidden: ``inverter_drop`` at its default (0.3 V, 0.025 ohm, 30 uJ), seed 1, default noise,
+-3 % errors (``hil synth``, averaged plant). What is asserted, each able to fail:

* on the six-case record the two are the best two candidates, within
  :data:`~hil.analysis.discrepancy.verdict.RIVAL_SHARE` of the gain of each other, and
  the workflow does not name the wrong one (today it says ``unexplained``: each leaves a
  region standing out, see docs/discrepancy.md; ``ambiguous`` would name both);
* the separating plan for the two fitted models (the one ``hil discrepancy`` writes when
  ambiguous) is a plan file ``load_plan`` accepts, at two load factors and two voltages
  the six-case plan has not run;
* that plan, synthesised with the same truth and seed, gives ``effect inverter_drop``,
  with the magnitude (the pair's drop at 10 A) within 25 % of the truth.

The other pair, friction against an iron loss, is one torque form at the shaft: no plan
at the lab's temperature separates them, a cold soak does (only friction follows the
temperature). Hidden: ``friction`` at its default, seed 0. Asserted: on the six-case
record the verdict is ``ambiguous`` between the two and says that a run at another
ambient is what separates them; its separating plan soaks the cases it fits on
(``ambient_c = -20``) and judges at the lab's; synthesised with the same truth it gives
``effect friction``, the magnitude within 25 % and the DC current's held-out RMSE at
least halved.

~3.5 min of CPU each (two syntheses, two workflows): ``slow``.
"""

import json

import pytest

from hil.analysis.discrepancy.candidates import with_fit
from hil.analysis.discrepancy.separate import separating_plan
from hil.analysis.discrepancy.verdict import RIVAL_SHARE
from hil.cli import recovery
from hil.plans.plan_file import load_plan
from sim_targets.ema import load

pytestmark = pytest.mark.slow

TRUTH, SEED = "inverter_drop", 1
RIVAL = "winding_temperature"


def test_inverter_drop_against_winding_temperature_resolved_by_its_separating_plan(tmp_path):
    res, truth = recovery.synth_and_run(TRUTH, SEED, "plans/six_case.toml", tmp_path / "six")
    ident = res.ident
    v = ident.verdict
    none = ident.fits["none"].score_heldout
    first, second = [f for f in v.ranked if f.candidate != "none"][:2]
    assert {first.candidate, second.candidate} == {TRUTH, RIVAL}, v.reason
    gain = none - first.score_heldout
    assert second.score_heldout - first.score_heldout < RIVAL_SHARE * gain, v.reason
    assert not (v.verdict == "effect" and v.effect != TRUTH), v.reason
    if v.verdict == "ambiguous":
        assert TRUTH in v.rivals and res.separating_plan
        plan_path = res.separating_plan
    else:
        prm = load()
        plan_path, _ = separating_plan(
            [first.candidate, second.candidate],
            {c: with_fit(prm, ident.fits[c]) for c in (first.candidate, second.candidate)},
            ident.strokes, tmp_path / "plan")
    plan = load_plan(plan_path)
    cases = {(c.nz, c.vdc) for c in plan.cases}
    assert len(cases) == 4 and len({nz for nz, _ in cases}) == 2
    six = {(c.nz, c.vdc) for c in load_plan("plans/six_case.toml").cases}
    assert not cases & six

    again, truth_again = recovery.synth_and_run(TRUTH, SEED, str(plan_path), tmp_path / "sep")
    # the same hidden truth: the same effect values and the same parameter errors
    assert truth_again["effects"] == truth["effects"]
    assert truth_again["perturbation"] == truth["perturbation"]
    w = again.ident.verdict
    assert w.verdict == "effect" and w.effect == TRUTH, json.dumps(again.as_dict()["candidates"])
    (hidden,) = truth["effects"]
    m_true = recovery.magnitude(TRUTH, {k: x["value"] for k, x in hidden["params"].items()})
    err = recovery.magnitude(TRUTH, again.params) / m_true - 1.0
    assert abs(err) <= recovery.PARAM_TOLERANCE, (again.params, err)


def test_friction_against_an_iron_loss_resolved_by_a_cold_soak(tmp_path):
    from hil.analysis.discrepancy.run import EFFECT_SIGNAL
    from hil.analysis.discrepancy.verdict import look_alike

    res, truth = recovery.synth_and_run("friction", 0, "plans/six_case.toml", tmp_path / "six")
    v = res.ident.verdict
    assert v.verdict == "ambiguous" and look_alike(v.rivals), v.reason
    assert "another ambient temperature" in v.reason
    plan = load_plan(res.separating_plan)
    fit_cases, judged = plan.cases[0::2], plan.cases[1::2]  # workflow.split's halves
    assert {c.ambient_c for c in fit_cases} == {-20.0}
    assert {c.ambient_c for c in judged} == {20.0}

    again = recovery.resolve("friction", 0, res, tmp_path / "six")
    w = again.ident.verdict
    assert w.verdict == "effect" and w.effect == "friction", w.reason
    (hidden,) = truth["effects"]
    m_true = recovery.magnitude("friction", {k: x["value"] for k, x in hidden["params"].items()})
    err = recovery.magnitude("friction", again.params) / m_true - 1.0
    assert abs(err) <= recovery.PARAM_TOLERANCE, (again.params, err)
    assert again.gap.shrink(EFFECT_SIGNAL["friction"]) >= recovery.SHRINK_MIN
