"""What stands in for hardware, below the real transports.

* ``ema``: the EMA plant and ACU firmware model, and the compiled kernel that also
  integrates the hydraulic load servo and the supply's output stage;
* ``world``: :class:`SimWorld`, that coupled integration advanced one bench tick at a time,
  implementing the physical ports of ``ports``;
* ``supply``: the HP 6032A behind GPIB strings, and the pyvisa VISA-library backend;
* ``acu_peer``, ``load_io_peer``: the ACU and the load-servo I/O module as peers on a
  python-can virtual bus, speaking the DBC frames.

``sim_targets`` never imports ``hil``; the numerical kernels live here.
"""
