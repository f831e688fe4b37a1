"""The bench: everything a run goes through while the devices are live.

========================  ===============================================================
module                    what it holds
========================  ===============================================================
``config``                the bench file (TOML): each device's backend, address, envelope
``backends``              one backend table per device kind: real driver + simulated peer
``devices``               :func:`open_bench`: the drivers opened from a configuration
``doctor``                ``hil doctor``: every device checked through its driver
``loop``                  the loop's pacing: real time (deadlines) or virtual time
``force_control``         load-servo force control: demand ``Nz * F_1g(x_a)``, PI + feed-forward
``interlocks``            declared interlocks with their trip messages
``session``               :class:`BenchSession`, the bench API plans call (TOML and scripts)
``stroke_trace``          a stroke's per-tick samples and the measurements judged on them
``execute``               one run end to end: devices, log, plan, safe state, summary
========================  ===============================================================

Scripted plans import the bench API from :mod:`hil.api`.
"""
