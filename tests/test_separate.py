"""The separating plan (hil/analysis/discrepancy/separate.py): the runs it picks, and that
what it writes is a plan the bench and ``hil synth`` can run; and the verdict rule that
asks for it when the evidence is split (verdict.py)."""

import math
from types import SimpleNamespace

from hil.analysis.discrepancy.fit import Fit
from hil.analysis.discrepancy.localise import Region
from hil.analysis.discrepancy.separate import VDC_GRID, Run, choose, separating_plan
from hil.analysis.discrepancy.verdict import judge
from hil.plans.plan_file import load_plan
from sim_targets.ema import load


def _runs(sep):
    return sorted((Run(nz, v, sep(nz, v), "f") for nz in (0.5, 1.0, 2.0) for v in VDC_GRID),
                  key=lambda r: -r.separation)


def test_choose_spans_two_load_factors_at_two_voltages_not_already_run():
    # the most separating run (Nz 1, 14 V) is already in the record: skipped
    runs = _runs(lambda nz, v: 100.0 if (nz, v) == (1.0, 14.0) else 10.0 / nz + 1.0 / v)
    got = choose(runs, {(1.0, 13.98, 20.0)})
    assert [(r.nz, r.vdc) for r in got] == [(0.5, 14.0), (1.0, 20.5), (1.0, 14.0), (0.5, 20.5)]
    # the workflow fits on cases 0 and 2 (both load factors at one voltage) and judges
    # on 1 and 3 (both at the other)
    assert {got[0].nz, got[2].nz} == {0.5, 1.0} and got[0].vdc == got[2].vdc
    assert {got[1].nz, got[3].nz} == {0.5, 1.0} and got[1].vdc == got[3].vdc != got[0].vdc


def test_a_run_at_another_ambient_is_fitted_there_and_judged_at_the_labs():
    # the cold runs separate most: A's voltage soaked (fitted: cases 0 and 2), the other
    # voltage at the lab's (judged: cases 1 and 3)
    def runs_with(cold_gain):
        return sorted([Run(nz, v, (cold_gain if amb < 0 else 1.0) * (10.0 / nz + 1.0 / v),
                           "f", amb)
                       for nz in (0.5, 1.0) for v in VDC_GRID for amb in (20.0, -20.0)],
                      key=lambda r: -r.separation)

    got = choose(runs_with(10.0), set())
    assert [(r.nz, r.vdc, r.ambient_c) for r in got] == [
        (0.5, 14.0, -20.0), (1.0, 20.5, 20.0), (1.0, 14.0, -20.0), (0.5, 20.5, 20.0)]
    # an ambient already run is not run again; another ambient at the same Nz and V is new
    assert choose(runs_with(10.0), {(0.5, 14.0, -20.0)})[0].where == \
        "Nz 0.5, 20.5 V, ambient -20 C"
    # a soak that separates less than twice as well as the lab is not the temperature's:
    # the lab's plan, two load factors at two voltages
    got = choose(runs_with(1.5), set())
    assert {r.ambient_c for r in got} == {20.0} and len({r.vdc for r in got}) == 2


def test_friction_and_an_iron_loss_are_separated_by_a_cold_soak(tmp_path):
    """verdict.LOOK_ALIKE: one torque form at the shaft, so at the lab's ambient the
    two fitted models agree (docs/effects.md: a hidden iron loss at its default and the
    friction fitted to it). Only friction follows the temperature (x2.7 at -20 C): the
    plan soaks its fitting cases there and judges at 20 C."""
    nominal = load()
    iron = nominal.with_values({("effect_iron_loss", "hysteresis_w"): 6.0,
                                ("effect_iron_loss", "eddy_w"): 6.0})
    friction = nominal.with_values({("effect_friction", "coulomb_nm"): 0.0104,
                                    ("effect_friction", "viscous_nms"): 2.21e-5})
    seen = [SimpleNamespace(nz=1.0, vdc_case_v=27.98, ambient_c=20.0)]
    path, runs = separating_plan(["iron_loss", "friction"], {"iron_loss": iron,
                                                             "friction": friction}, seen, tmp_path)
    lab = max(r.separation for r in runs if r.ambient_c == 20.0)
    cold = max(r.separation for r in runs if r.ambient_c == -20.0)
    assert lab < 10.0 < 5 * lab < cold, (lab, cold)
    plan = load_plan(path)
    assert [c.ambient_c for c in plan.cases] == [-20.0, 20.0, -20.0, 20.0]
    a, b, b_at_a, a_at_b = plan.cases
    assert a.vdc == b_at_a.vdc != b.vdc == a_at_b.vdc and a.nz == a_at_b.nz != b.nz
    assert "ambient -20 C" in path.read_text()


def test_separating_plan_is_a_plan_where_the_two_models_differ(tmp_path):
    nominal = load()
    inverter = nominal.with_values({("effect_inverter_drop", "u_th_v"): 0.3,
                                    ("effect_inverter_drop", "r_on_ohm"): 0.025})
    winding = nominal.with_values({("effect_winding_temperature", "t_winding_c"): 90.0})
    seen = [SimpleNamespace(nz=1.0, vdc_case_v=27.98, ambient_c=20.0)]
    path, runs = separating_plan(["inverter_drop", "winding_temperature"],
                                 {"inverter_drop": inverter, "winding_temperature": winding},
                                 seen, tmp_path)
    plan = load_plan(path)
    cases = [(c.nz, c.vdc) for c in plan.cases]
    assert len(cases) == 4 and (1.0, 28.0) not in cases
    # neither effect's size follows the ambient (effects.FOLLOWS_AMBIENT): no soak
    assert {c.ambient_c for c in plan.cases} == {None} and min(r.ambient_c for r in runs) == 20
    assert len({nz for nz, _ in cases}) == 2 and len({v for _, v in cases}) == 2
    assert all(len(c.strokes) == 2 for c in plan.cases)
    # the plan starts with the most separating run, and the two models differ there by
    # many times what a record resolves
    assert (runs[0].nz, runs[0].vdc) == cases[0] and runs[0].separation > 20.0, runs[:3]
    # a threshold drop and a resistance differ at light load (the threshold's share of
    # the drop is largest there): V_dem of the Nz 0.5 retraction's plateau at 14 V
    light = next(r for r in runs if (r.nz, r.vdc) == (0.5, 14.0))
    assert light.separation > 10.0 and "v_dem" in light.feature, light
    # the same model twice: nothing separates them
    _, same = separating_plan(["a", "b"], {"a": winding, "b": winding}, seen, tmp_path / "s")
    assert max(r.separation for r in same) == 0.0


def _fit(name, score):
    return Fit(name, {}, {}, {}, 1, score, score_heldout=score,
               mse_heldout={"power": math.exp(score / 1000.0)}, n_eff_heldout={"power": 1000})


LEFT = [Region("voltage", "current 0-5 A", 452, 0.37, 44.0, 1.0)]


def test_split_evidence_is_ambiguous_only_for_a_close_clean_rival():
    # "none" at 0; winding scores best (-16 600) but leaves structure
    fits = {"none": _fit("none", 0.0), "winding_temperature": _fit("winding_temperature", -16600.0),
            "inverter_drop": _fit("inverter_drop", -15300.0)}
    v = judge(fits, {"none": LEFT, "winding_temperature": LEFT, "inverter_drop": []})
    assert v.verdict == "ambiguous" and v.rivals == ["winding_temperature", "inverter_drop"]
    # the rival leaves structure too: unexplained
    v = judge(fits, {"none": LEFT, "winding_temperature": LEFT, "inverter_drop": LEFT})
    assert v.verdict == "unexplained"
    # a clean rival 20 % behind is not close: unexplained
    fits["inverter_drop"] = _fit("inverter_drop", -13000.0)
    v = judge(fits, {"none": LEFT, "winding_temperature": LEFT, "inverter_drop": []})
    assert v.verdict == "unexplained"
    # the best clean and the rival 20 % behind: the best is named
    v = judge(fits, {"none": LEFT, "winding_temperature": [], "inverter_drop": []})
    assert v.verdict == "effect" and v.effect == "winding_temperature"


def test_a_rival_with_one_of_its_parameters_switched_off_is_no_rival():
    """An inverter drop fitted with no threshold is an on-resistance in the loop: a hotter
    winding under another name, one parameter more. Within the margin of the winding, it
    makes the verdict ambiguous only if the threshold is really there."""
    fits = {"none": _fit("none", 0.0),
            "winding_temperature": _fit("winding_temperature", -19798.0),
            "inverter_drop": _fit("inverter_drop", -19790.0)}
    fits["inverter_drop"].k = 2
    clean = {"none": LEFT, "winding_temperature": [], "inverter_drop": []}
    fits["inverter_drop"].coefficients = {"inverter_drop:u_th_v": 0.0,
                                          "inverter_drop:r_on_ohm": 0.044}
    v = judge(fits, clean)
    assert v.verdict == "effect" and v.effect == "winding_temperature", v.reason
    fits["inverter_drop"].coefficients["inverter_drop:u_th_v"] = 0.2
    v = judge(fits, clean)
    assert v.verdict == "ambiguous" and set(v.rivals) == {"winding_temperature",
                                                          "inverter_drop"}


def test_a_strong_signal_level_finding_rules_out_none():
    """No candidate gains enough and no balance region stands out, but every retraction
    needs more current at its start (the paper's first gap) by many standard errors:
    that is not "none"."""
    fits = {"none": _fit("none", 0.0), "lock": _fit("lock", -9.0)}
    quiet = {"none": [], "lock": []}

    def finding(z):
        return SimpleNamespace(holds=True, z=z, where="retraction start (first 0.3 s)",
                               text=lambda: f"retraction start, z = {z}")

    assert judge(fits, quiet).verdict == "none"
    assert judge(fits, quiet, [finding(5.0)]).verdict == "none"  # a finding, not a strong one
    v = judge(fits, quiet, [finding(25.9)])
    assert v.verdict == "unexplained" and v.findings[0].where.startswith("retraction start")
    assert "z = 25.9" in v.reason


def test_a_look_alike_pair_is_ambiguous_within_the_rival_share():
    """Friction and an iron loss are one torque form at the shaft: on a record at two
    ambients a 5 % lead (a hidden friction scored as an iron loss by that much, six-case
    seed 2) names neither, a 12 % one names the leader; at one ambient no lead does
    (verdict.judge's ``one_ambient``). Two effects of different forms 5 % apart are told
    apart."""
    clean = {"none": LEFT, "friction": [], "iron_loss": [], "winding_temperature": []}
    fits = {"none": _fit("none", 0.0), "iron_loss": _fit("iron_loss", -2043.0),
            "friction": _fit("friction", -1935.0)}
    v = judge(fits, clean, one_ambient=False)
    assert v.verdict == "ambiguous" and set(v.rivals) == {"friction", "iron_loss"}, v.reason
    fits["friction"] = _fit("friction", -1800.0)  # 12 % behind: the iron loss is named...
    assert judge(fits, clean, one_ambient=False).effect == "iron_loss"
    # ...on a record at two ambients; at one, the pair is one form at any lead
    v = judge(fits, clean, one_ambient=True)
    assert v.verdict == "ambiguous" and set(v.rivals) == {"friction", "iron_loss"}, v.reason
    assert "one form at one ambient temperature, at any lead" in v.reason
    assert "inf" not in v.reason
    fits = {"none": _fit("none", 0.0), "iron_loss": _fit("iron_loss", -2043.0),
            "winding_temperature": _fit("winding_temperature", -1935.0)}
    assert judge(fits, clean, one_ambient=True).effect == "iron_loss"


def test_an_effect_is_named_on_a_fifth_of_the_disagreement_not_on_a_nibble():
    """verdict.EXPLAINED_MIN: a hidden backdrive efficiency removes 20-30 % where it acts
    (what it leaves is the extension's limit cycle); on clean data the best candidate
    removes 0-1 %. A strong gain alone names nothing."""
    from dataclasses import replace

    from hil.analysis.discrepancy.verdict import EXPLAINED_MIN

    none = _fit("none", 0.0)
    for share, verdict in ((0.20, "effect"), (0.10, "none"), (EXPLAINED_MIN, "effect")):
        best = replace(_fit("backdrive_efficiency", -2000.0), explained_own=share)
        v = judge({"none": none, "backdrive_efficiency": best},
                  {"none": [], "backdrive_efficiency": []})
        assert v.verdict == verdict, (share, v.reason)
    assert 0.02 < EXPLAINED_MIN <= 0.2  # far above clean data's nibble, below the effect's


def test_a_look_alike_pair_is_ambiguous_and_says_what_separates_it():
    """verdict.LOOK_ALIKE: friction and an iron loss close in score are ambiguous (here on
    a record at one ambient, judge's default), and the reason says that a run at another
    ambient is what tells them apart (the plan, above)."""
    from hil.analysis.discrepancy.verdict import look_alike

    fits = {"none": _fit("none", 0.0), "friction": _fit("friction", -2086.0),
            "iron_loss": _fit("iron_loss", -2069.0)}
    v = judge(fits, {"none": LEFT, "friction": [], "iron_loss": []})
    assert v.verdict == "ambiguous" and look_alike(v.rivals)
    assert "only a run at another ambient temperature" in v.reason
    assert not look_alike(["inverter_drop", "winding_temperature"])


def test_the_named_effects_magnitude_is_stepped_where_its_coefficients_are_physical():
    """workflow.steppable: the lock's force (at its grid travel) and every effect without
    a grid are refined on their own model; the Hall offset's term is a replayed column
    per offset (its scale is no physical value), so it is not."""
    from hil.analysis.discrepancy.candidates import CANDIDATES
    from hil.analysis.discrepancy.workflow import steppable

    assert steppable(CANDIDATES["lock"]) and CANDIDATES["lock"].grid
    assert not steppable(CANDIDATES["hall_offset"])
    assert all(steppable(c) for n, c in CANDIDATES.items() if not c.grid)


def test_a_grid_value_no_step_can_move_is_judged_with_its_neighbours():
    """workflow.neighbours: the Hall offset chosen on first-order terms (35 degrees for a
    true 30, six-case seed 4) has its grid neighbours judged on their own models too."""
    from hil.analysis.discrepancy.candidates import CANDIDATES
    from hil.analysis.discrepancy.workflow import neighbours

    hall = CANDIDATES["hall_offset"]
    assert neighbours(hall, {"offset_deg": 35.0}) == [{"offset_deg": 30.0},
                                                       {"offset_deg": 45.0}]
    lowest = min(hall.grid["offset_deg"])
    assert neighbours(hall, {"offset_deg": lowest}) == [
        {"offset_deg": sorted(hall.grid["offset_deg"])[1]}]


def test_a_look_alike_at_one_ambient_must_gain_itself_and_the_reason_says_how_near():
    """The look-alike rule at one ambient admits the partner at any lead, but only if it
    passes the gain test itself; with a third rival of another form the reason gives the
    score band for that one and says the pair is one form (no infinite band printed)."""
    clean = {"none": LEFT, "friction": [], "iron_loss": [], "winding_temperature": []}
    fits = {"none": _fit("none", 0.0), "iron_loss": _fit("iron_loss", -2043.0),
            "friction": _fit("friction", -10.0)}  # gains 10: under EFFECT_MARGIN
    assert judge(fits, clean, one_ambient=True).effect == "iron_loss"
    fits = {"none": _fit("none", 0.0), "iron_loss": _fit("iron_loss", -2043.0),
            "winding_temperature": _fit("winding_temperature", -2040.0),
            "friction": _fit("friction", -1500.0)}
    v = judge(fits, clean, one_ambient=True)
    assert v.verdict == "ambiguous" and set(v.rivals) == {"iron_loss", "winding_temperature",
                                                          "friction"}, v.reason
    assert "within" in v.reason and "at any lead" in v.reason and "inf" not in v.reason
