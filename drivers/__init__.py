"""Hardware-facing drivers with one API for real and simulated devices.

Planned here (issue 3): the HP 6032A supply over pyvisa, the ACU over python-can with its
DBC, and the load-servo I/O. Nothing in this package is implemented yet; the plant in
``sim_targets`` runs stand-alone through ``hil simulate`` until then.
"""
