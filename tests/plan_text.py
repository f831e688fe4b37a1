"""Small test plans as TOML text: the ``[plan]`` and ``[defaults]`` every one- or two-case
test plan shares (30 A current limit, 20 s stroke timeout, the stroke must complete),
followed by the ``[[case]]`` tables it names."""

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
