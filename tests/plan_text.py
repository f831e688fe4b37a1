"""Small test plans as TOML text: the ``[plan]`` and ``[defaults]`` every one- or two-case
test plan shares (30 A current limit, 20 s stroke timeout, the stroke must complete),
followed by the ``[[case]]`` tables it names; and one such plan run on the simulated
bench (:func:`averaged_run`)."""

from __future__ import annotations

_DEFAULTS = """\
[defaults]
current_limit_a = 30.0
stroke_timeout_s = 20.0

[defaults.criteria]
completed = { equals = 1 }

"""


def plan_toml(name: str, cases: str, *, settle_s: float = 0.1, description: str = "") -> str:
    """A plan named ``name`` with the shared defaults and ``cases`` (TOML text)."""
    desc = f'description = "{description}"\n' if description else ""
    return f'[plan]\nname = "{name}"\n{desc}settle_s = {settle_s}\n\n{_DEFAULTS}{cases}'


def averaged_run(d, name: str, plan_text: str, strokes: int = 2):
    """``plan_text`` run on the simulated bench, averaged plant, in ``d``; it must pass
    with ``strokes`` strokes. Returns the log's path."""
    from dataclasses import replace

    from hil.bench.config import load_bench
    from hil.bench.execute import execute
    from hil.plans.plan_file import load_plan

    (d / f"{name}.toml").write_text(plan_text)
    cfg = load_bench(None)
    cfg = replace(cfg, simulation=replace(cfg.simulation, fidelity="averaged"))
    outcome = execute(load_plan(d / f"{name}.toml"), cfg, out_dir=d / "logs")
    assert outcome.passed and len(outcome.results) == strokes, outcome.summary()
    return outcome.log_path
