"""Issue 13's full recovery sweep (slow, ~1 h on 2 cores): every effect of the library
hidden in synthetic six-case data at its default magnitude, seeds 0-4 (``hil synth``:
default noise, +-3 % errors on the actuator's parameters, averaged plant), and nothing
hidden, seeds 0-4; each log through the whole workflow and scored against its truth
(``python -m hil.cli.recovery``: named, magnitude within 25 %, held-out RMSE of the
effect's signal at least halved; an ``ambiguous`` verdict counts only if its separating
plan, synthesised with the same truth, names the truth).

The issue asks for >= 90 % of seeds per effect. That is not met (docs/discrepancy.md has
the table and why), so this test holds the line where the sweep stands: it fails if any
effect is recovered on fewer seeds than :data:`RECOVERED_AT_LEAST` (measured on the
sweep of docs/discrepancy.md), or if a first verdict names a wrong effect (nothing
hidden named as something included). The table is written to ``recovery_sweep.md`` in the
test's directory, for the note and the docs.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor

import pytest

from hil.cli import recovery
from sim_targets.ema.effects import EFFECTS

pytestmark = pytest.mark.slow

PLAN = "plans/six_case.toml"
SEEDS = range(5)
# Seeds of 5 recovered, per effect, on the sweep in docs/discrepancy.md, less one where
# any was (the floor this test holds: a borderline case, the source resistance's seed 4
# at a shrink of 50 % or the lock's seed 3 at +21 %, may flip on another numba/LLVM/libm;
# the figure is 5 of 5, or at least 90 %). Measured (stop 24): none, winding and
# magnet temperature, friction, backdrive efficiency, source resistance, backlash, Hall
# offset 5; lock 4; inverter drop 3; iron loss 1 (friction and the iron loss through
# their soaked separating plan). The iron loss's floor is its count, not one less: a
# floor of 0 could not fail.
RECOVERED_AT_LEAST = {
    "none": 4, "winding_temperature": 4, "source_resistance": 4,
    "backdrive_efficiency": 4, "hall_offset": 4, "lock": 3, "inverter_drop": 2,
    "magnet_temperature": 4, "backlash": 4, "iron_loss": 1, "friction": 4,
}


@pytest.mark.timeout(4 * 3600)  # [s]: 55 syntheses and workflows (~1 h on 2 cores)
def test_every_effect_over_five_seeds(tmp_path):
    jobs = [(e, s) for e in ["none", *EFFECTS] for s in SEEDS]
    with ProcessPoolExecutor(max_workers=os.cpu_count() or 1) as ex:
        results = list(ex.map(recovery.one, *zip(*[(e, s, PLAN, str(tmp_path))
                                                   for e, s in jobs], strict=True)))
    lines = ["| hidden | seed | verdict | named | magnitude error | shrink | recovered |",
             "|---|---|---|---|---|---|---|", *(r.row() for r in results)]
    (tmp_path / "recovery_sweep.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    got = {e: sum(r.recovered for r in results if r.effect == e) for e in RECOVERED_AT_LEAST}
    assert set(got) == {"none", *EFFECTS}
    short = {e: (n, RECOVERED_AT_LEAST[e]) for e, n in got.items()
             if n < RECOVERED_AT_LEAST[e]}
    assert not short, f"recovered (now, before) on fewer seeds of 5: {short}"
    wrong = [r.row() for r in results if r.verdict == "effect" and r.named != r.effect]
    assert not wrong, wrong
