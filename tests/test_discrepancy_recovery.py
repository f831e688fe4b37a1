"""Issue 13's proof, where it holds today: hide an effect in synthetic six-case data
(``hil synth``: default noise, +-3 % errors on the actuator's parameters, averaged
fidelity), run the whole workflow, and score it against the truth with the recovery
harness (``python -m hil.cli.recovery``).

Held, and tested here on seed 0 (one full six-case synthesis each, ~2 min of CPU):

* nothing hidden: the verdict is ``none`` (no phantom effect named);
* a 90 C winding: ``effect winding_temperature``, the rise within 25 % of the truth, the
  held-out speed's RMSE by travel at least halved (the speed the bus allows);
* a 30-degree Hall offset: ``effect hall_offset``, the offset within 25 % (the grid has
  it: 30), the held-out rms current's RMSE by travel at least halved (its terms are the
  model's own replay with the offset, there is no closed form);
* the control: a friction band on the rod that the library has no term for
  (``effects.OUTSIDE``): ``unexplained``, localised in the band's 40 mm of rod travel;
  (slow) the lock hidden and a library without it: ``unexplained``, localised at the
  retraction's start (by a region of the balances or by the signal-level finding that
  rules out ``none``: every retraction needs more current at its start);
* (slow, and run by CI after the default suite: ``-m ci_recovery``) one recovered seed of
  every other effect of the library (:data:`CI_SEEDS`): the source resistance, the
  inverter drop, the lock (through the torque balance), the backdrive efficiency (named
  on a fifth of the disagreement, its magnitude refined on its own model, its gap judged
  on the extensions' position), the backlash, the magnets, and friction and the iron
  loss (``ambiguous``, then named by their separating plan).

The sweep over every effect and five seeds is ``tests/test_recovery_sweep.py`` (slow): it
does not reach the issue's >= 90 % yet, and holds the line where it stands; its table,
and what stands in the way, are in docs/discrepancy.md.
"""

from pathlib import Path

import pytest

from hil.cli import recovery

PLAN = "plans/six_case.toml"
ROOT = Path(__file__).resolve().parents[1]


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


# One seed of every other effect of the library, each one the sweep recovers (the table of
# docs/discrepancy.md; the sweep itself holds the counts): CI runs them after the default
# suite (.ci/run: ``-m ci_recovery``, 5-7 min on 2 cores), so that CI runs one seed per
# effect. Friction and the iron loss go through their separating (soaked) plan.
# Where a seed failed before a change of stop 24 and is recovered since, that seed: the
# backlash's 0 (the rod balance's open-gap blocks), the magnets' 4 (the gap by travel),
# friction's 3 (a look-alike at one ambient is ambiguous: it was `effect iron_loss`).
CI_SEEDS = {"source_resistance": 1, "inverter_drop": 1, "lock": 1, "backdrive_efficiency": 1,
            "backlash": 0, "friction": 3, "iron_loss": 1, "magnet_temperature": 4}
IN_DEFAULT_SUITE = {"winding_temperature": 0, "hall_offset": 0}  # above


def test_ci_runs_one_seed_of_every_effect():
    from sim_targets.ema.effects import EFFECTS

    assert not set(CI_SEEDS) & set(IN_DEFAULT_SUITE)
    assert set(CI_SEEDS) | set(IN_DEFAULT_SUITE) == set(EFFECTS)
    assert "-m ci_recovery" in (ROOT / ".ci" / "run").read_text()


@pytest.mark.slow
@pytest.mark.ci_recovery
@pytest.mark.parametrize("effect, seed", sorted(CI_SEEDS.items()))
def test_more_hidden_effects_are_recovered(out, effect, seed):
    """~2-4 min of CPU each (an ambiguous verdict's separating plan doubles it)."""
    r = recovery.one(effect, seed, PLAN, out)
    assert effect in (r.named, r.resolved_named), r.row()
    assert r.resolved in (None, "effect"), r.row()
    assert abs(r.param_error) <= recovery.PARAM_TOLERANCE, r.row()
    assert r.shrink >= recovery.SHRINK_MIN, r.row()
    assert r.recovered


def test_a_friction_band_the_library_lacks_is_unexplained_and_located_on_the_rod(out):
    """The issue's outside-the-library control, in the plant itself: a friction band on
    the rod (``effects.OUTSIDE``, 400 N over 85-115 mm of travel, both directions) that
    no candidate of the library has a term for. The full library is tried; the verdict
    is ``unexplained`` and the first region it gives is the band's 40 mm bin
    (:func:`recovery.located`, the sweep's rule), where the bridge takes more power."""
    from hil.analysis.discrepancy.workflow import identify
    from hil.analysis.records import recorded_strokes
    from hil.bench.synth import read_truth, truth_path
    from sim_targets.ema import load

    log = recovery.synth_log("friction_band", 0, PLAN, Path(out) / "friction_band-0")
    truth = read_truth(truth_path(log))
    assert [(e["name"], e["in_library"]) for e in truth["effects"]] == [("friction_band", False)]
    v = identify(recorded_strokes(log)[0], load()).verdict
    assert v.verdict == "unexplained", v.reason
    assert recovery.located("friction_band", truth, v), [r.name for r in v.remaining[:3]]
    assert v.remaining[0].mean > 0  # more power into the bridge there than the model's


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_the_friction_band_is_unexplained_and_located_on_every_seed(out, seed):
    """Seeds 1-4 (measured 5 of 5 with seed 0, docs/discrepancy.md): never named as an
    effect of the library, always located in the band's bin; ~1.5 min of CPU each."""
    r = recovery.one("friction_band", seed, PLAN, out)
    assert r.verdict == "unexplained" and r.named is None, r.row()
    assert r.recovered, r.row()  # recovery.located: the first region holds the band


@pytest.mark.slow
def test_an_effect_outside_the_library_is_unexplained_where_it_acts(out):
    """The older control: a library effect (the lock) hidden, and the library without it."""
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
