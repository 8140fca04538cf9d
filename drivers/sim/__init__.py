"""Simulated bench: one shared model of the shaker chain and the pyserial URL schemes of its instruments.

``simrelay://``, ``simscpi://`` and ``simadxl://`` are pyserial URL handlers (this package is appended
to ``serial.protocol_handler_packages`` by :mod:`drivers.ports`); each speaks the bytes of the real
instrument and reads or writes the :class:`drivers.sim.bench.SimBench` named in the URL's host part.
"""
