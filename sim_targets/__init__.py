"""What stands in for hardware: the EMA plant and ACU firmware model (``ema``).

``sim_targets`` never imports ``hil``; the numerical kernels live here.
"""
