"""Issue 13's proof, where it holds today: hide an effect in synthetic six-case data
(``hil synth``: default noise, +-3 % errors on the actuator's parameters, averaged
fidelity), run the whole workflow, and score it against the truth with the recovery
harness (``python -m hil.cli.recovery``).

Held, and tested here on seed 0 (one full six-case synthesis each, ~2 min of CPU):

* nothing hidden: the verdict is ``none`` (no phantom effect named);
* a 90 C winding: ``effect winding_temperature``, the rise within 25 % of the truth, the
  held-out DC-current RMSE at least halved;
* a 30-degree Hall offset: ``effect hall_offset``, the offset within 25 % (the grid has
  it: 30), the held-out rms-current RMSE at least halved (its terms are the model's own
  replay with the offset, there is no closed form);
* the control: the lock hidden and a library without it: ``unexplained``, localised at
  the retraction's start (by a region of the balances or by the signal-level finding
  that rules out ``none``: every retraction needs more current at its start);
* (slow) seed 1 of the source resistance, the inverter drop, the lock (through the
  torque balance) and the backdrive efficiency (named on a fifth of the disagreement,
  its magnitude refined on its own model, its gap judged on the extensions' position):
  recovered.

The sweep over every effect and five seeds is ``tests/test_recovery_sweep.py`` (slow): it
does not reach the issue's >= 90 % yet, and holds the line where it stands; its table,
and what stands in the way, are in docs/discrepancy.md.
"""

import pytest

from hil.cli import recovery

PLAN = "plans/six_case.toml"


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return str(tmp_path_factory.mktemp("recovery"))


def test_nothing_hidden_gives_none(out):
    r = recovery.one("none", 0, PLAN, out)
    assert r.verdict == "none", r.row()
    assert r.named is None and r.recovered


@pytest.mark.parametrize("effect", ["winding_temperature", "hall_offset"])
def test_a_hidden_effect_is_recovered(out, effect):
    r = recovery.one(effect, 0, PLAN, out)
    assert r.verdict == "effect" and r.named == effect, r.row()
    assert abs(r.param_error) <= recovery.PARAM_TOLERANCE, r.row()
    assert r.shrink >= recovery.SHRINK_MIN, r.row()
    assert r.recovered


@pytest.mark.slow
@pytest.mark.parametrize("effect", ["source_resistance", "inverter_drop", "lock",
                                    "backdrive_efficiency"])
def test_more_hidden_effects_are_recovered(out, effect):
    """Seed 1 of four more effects (measured this way in docs/discrepancy.md's table);
    ~2-3 min of CPU each."""
    r = recovery.one(effect, 1, PLAN, out)
    assert r.verdict == "effect" and r.named == effect, r.row()
    assert abs(r.param_error) <= recovery.PARAM_TOLERANCE, r.row()
    assert r.shrink >= recovery.SHRINK_MIN, r.row()


def test_an_effect_outside_the_library_is_unexplained_where_it_acts(out):
    from pathlib import Path

    from hil.analysis.discrepancy.candidates import CANDIDATES
    from hil.analysis.discrepancy.workflow import identify
    from hil.analysis.records import recorded_strokes
    from sim_targets.ema import load

    log = recovery.synth_log("lock", 0, PLAN, Path(out) / "lock-0")  # the record only
    strokes = recorded_strokes(log)[0]
    ident = identify(strokes, load(), candidates=tuple(c for c in CANDIDATES if c != "lock"))
    v = ident.verdict
    assert v.verdict == "unexplained", v.reason
    # where: a region of the balances, or the signal-level finding that ruled out "none"
    top = [r.name for r in v.remaining[:3]] + [f.where for f in v.findings]
    assert any(n.startswith("retraction") and ("start" in n or "ramp" in n) for n in top), top
