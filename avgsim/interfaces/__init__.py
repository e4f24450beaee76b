"""The simulated sensor served to other programs: ``serve`` (lockstep ZeroMQ REQ/REP),
``client`` (its Python client), ``paced`` (the sensor on its own clock over UDP, with
``ccsds``'s space packets and time codes) and ``basilisk`` (a Basilisk module). They only
wire ``avgsim.sim`` and ``avgsim.pipeline`` together (docs/interface.md, docs/basilisk.md)."""
