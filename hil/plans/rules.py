"""What every plan obeys, TOML data or Python script: its error type, the names and
directions it may use and the ranges of its numbers (:data:`RANGES`, also applied to a
scripted plan's calls and to ``hil simulate``'s options)."""

from __future__ import annotations

import re

from drivers.ranges import Range, check_number

DIRECTIONS = ("extend", "retract")
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")  # names end up in log file names


class PlanError(ValueError):
    """A plan file is unreadable, not valid TOML/Python, or breaks a rule of the format.
    The message names the file, the key (or line) and the reason."""


# Numeric keys of a plan, with their meaning. The same ranges hold for a scripted plan's
# calls (check_range) and for ``hil simulate``'s options.
RANGES: dict[str, Range] = {
    "nz": Range(0.0, 10.0, lo_incl=False),
    "vdc": Range(0.0, 60.0, lo_incl=False, unit="V"),
    "current_limit_a": Range(0.0, 50.0, lo_incl=False, unit="A"),
    "stroke_timeout_s": Range(0.0, 600.0, lo_incl=False, unit="s"),
    "settle_s": Range(0.0, 60.0, unit="s"),
    # A case's ambient: a climatic chamber's usual span (the actuator's operating range,
    # -40 .. +70 C); the bench's is the lab's, 20 C, unless a plan says otherwise.
    "ambient_c": Range(-40.0, 70.0, unit="degC"),
    # A script's bench.wait(seconds): as long as the longest stroke may take. A longer
    # wait is a plan that never ends (wait(1e9) is 31 years of run time, or hours of CPU
    # in virtual time), not a test.
    "wait_s": Range(0.0, 600.0, unit="s"),
}
MEANINGS = {"nz": "vertical load factor", "vdc": "supply voltage (the HP 6032A's range)",
            "current_limit_a": "supply current limit ISET", "stroke_timeout_s": "stroke timeout",
            "settle_s": "settling wait before a stroke", "wait_s": "a script's wait",
            "ambient_c": "ambient temperature of the case (a climatic chamber) [degC]"}


def check_range(key: str, value: float, where: str = "bench API") -> float:
    """The plan file's range for ``key`` applied to a value from elsewhere (a scripted
    plan's call); raises PlanError with the allowed range."""
    return check_number(value, RANGES[key], where=f"{where}: {key}", key=key, error=PlanError)
