"""``simrelay://<bench>[?options]``: a simulated CH340 USB relay module (1 channel, 9600 baud).

Commands are 4 bytes ``A0 ch state (A0+ch+state)&FF``; state 1 energises the coil, 0 releases it,
2 asks for the status. Options: ``readback=1`` (answer status queries with ``A0 ch state sum``; many
modules answer nothing), ``dead=1`` (the module takes the bytes but never switches nor answers),
and the common ``drop_after``/``stall_after``/``stall_s``. Bytes sent at a baud rate other than 9600
arrive as garbage and are ignored, as on the real module.
"""

from __future__ import annotations

from drivers.sim.port import SimPort


def _flag(v: str) -> bool:
    if v not in ("0", "1"):
        raise ValueError(v)
    return v == "1"


_flag.__name__ = "0 or 1"


class Serial(SimPort):
    scheme = "simrelay"
    options = {"readback": _flag, "dead": _flag}

    def on_open(self) -> None:
        self._pending = bytearray()

    def received(self, data: bytes) -> None:
        if self.baudrate != 9600 or self.opts.get("dead"):
            return
        self._pending += data
        while len(self._pending) >= 4:
            if self._pending[0] != 0xA0:
                del self._pending[0]  # resynchronise on the start byte
                continue
            start, ch, state, cs = self._pending[:4]
            del self._pending[:4]
            if (start + ch + state) & 0xFF != cs or ch != 1:
                continue  # the module ignores a bad checksum or a channel it does not have
            if state in (0, 1):
                self.bench.relay_command(bool(state))
            elif state == 2 and self.opts.get("readback"):
                on = int(self.bench.coil)
                self.reply(bytes([0xA0, ch, on, (0xA0 + ch + on) & 0xFF]))

    def on_unplugged(self) -> None:
        # a CH340 module losing USB power drops its coil
        self.bench.relay_command(False)
