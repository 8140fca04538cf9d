"""The USB relay module (CH340, 9600 baud) that selects which generator drives the speaker.

    relay = UsbRelay("/dev/ttyUSB1")          # or "simrelay://bench-1"
    relay.energise()                          # A0 01 01 A2: COM → NO (generator 2)
    relay.release()                           # A0 01 00 A1: COM → NC (generator 1)
    relay.query()                             # A0 01 02 A3 → True/False, only with readback=True
    relay.close()

Commands are ``A0 ch state (A0+ch+state)&FF``. Many modules never answer, so the driver relies on
read-back only when told the module has it (``readback=True``); the accelerometer verifies the
switch either way.
"""

from __future__ import annotations

import serial

from drivers.errors import InstrumentError, SetpointError
from drivers.ports import open_port

BAUDRATE = 9600


def command_bytes(channel: int, state: int) -> bytes:
    """The 4-byte command: state 1 on, 0 off, 2 status query."""
    return bytes([0xA0, channel, state, (0xA0 + channel + state) & 0xFF])


class UsbRelay:
    def __init__(
        self, url: str, channel: int = 1, readback: bool = False, timeout_s: float = 0.5, name: str = "relay"
    ):
        if not 1 <= channel <= 8:
            raise SetpointError(name, f"channel={channel}: must be 1..8")
        self.name, self.url, self.channel, self.readback = name, url, channel, readback
        self.timeout_s = timeout_s
        self.port = open_port(url, name, baudrate=BAUDRATE, timeout=timeout_s)
        self.energised = False

    def identity(self) -> dict:
        return {
            "model": "CH340 USB relay module",
            "port": self.url,
            "channel": self.channel,
            "readback": self.readback,
            "connected": bool(self.port and self.port.is_open),
            "energised": self.energised,
        }

    def _send(self, data: bytes) -> None:
        try:
            self.port.write(data)
            self.port.flush()
        except (serial.SerialException, OSError) as exc:
            raise InstrumentError(self.name, f"writing {data.hex(' ')} on {self.url} failed: {exc}") from None

    def set(self, energise: bool) -> None:
        self._send(command_bytes(self.channel, 1 if energise else 0))
        self.energised = bool(energise)
        if self.readback:
            state = self.query()
            if state != self.energised:
                raise InstrumentError(
                    self.name,
                    f"commanded {'on' if energise else 'off'} but the module "
                    f"reports {'on' if state else 'off'}",
                )

    def energise(self) -> None:
        """COM → NO."""
        self.set(True)

    def release(self) -> None:
        """COM → NC (the coil's rest state, also the state a module without power falls to)."""
        self.set(False)

    def query(self) -> bool:
        """The module's reported coil state; InstrumentError if it does not answer in time."""
        if not self.readback:
            raise InstrumentError(self.name, "this module is configured without status read-back")
        try:
            self.port.reset_input_buffer()
            self._send(command_bytes(self.channel, 2))
            reply = self.port.read(4)
        except (serial.SerialException, OSError) as exc:
            raise InstrumentError(self.name, f"status query on {self.url} failed: {exc}") from None
        if len(reply) < 4:
            raise InstrumentError(
                self.name,
                f"no answer to the status query "
                f"({command_bytes(self.channel, 2).hex(' ')}) within "
                f"{self.timeout_s} s on {self.url}",
            )
        if reply[0] != 0xA0 or reply[1] != self.channel or (sum(reply[:3]) & 0xFF) != reply[3]:
            raise InstrumentError(self.name, f"malformed status reply {reply.hex(' ')}")
        return reply[2] == 1

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:  # closing a dead port must not mask the error that killed it
            pass
