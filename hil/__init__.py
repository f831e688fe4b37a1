"""The bench runtime: CLI and, as the issues land, loop, plans, runner, logs, replay.

Today: ``hil simulate`` (one stroke of the plant) and ``hil bench plant`` (kernel speed).
"""

__version__ = "0.1.0"
