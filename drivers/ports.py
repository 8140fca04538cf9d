"""Opening an instrument's serial line: a device path or any pyserial URL, our simulated schemes
(``simrelay://``, ``simscpi://``, ``simadxl://``, see :mod:`drivers.sim`) included."""

from __future__ import annotations

import serial

from drivers.errors import InstrumentError

SIM_PACKAGE = "drivers.sim"


def register_sim_schemes() -> None:
    if SIM_PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(SIM_PACKAGE)


def open_port(url: str, instrument: str, *, baudrate: int, timeout: float) -> serial.SerialBase:
    """The open port for ``url``; a failure is an :class:`InstrumentError` naming the instrument."""
    register_sim_schemes()
    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout, write_timeout=timeout)
    except (serial.SerialException, ValueError, OSError) as exc:
        raise InstrumentError(instrument, f"cannot open {url!r}: {exc}") from None
