"""``simscpi://<bench>[?options]``: a simulated SCPI function generator over USB-CDC.

Options: ``dialect=keysight|rigol`` (default keysight), ``slot=1|2`` (which bench generator its
channel 1 is; channel 2, if ``channels=2``, is the other slot), ``channels=1|2``, ``fault=HEADER``
(every command whose header starts with HEADER is refused with ``-200,"Execution error"``), and the
common ``drop_after``/``stall_after``/``stall_s``. Lines end in ``\\n``.

Implemented: ``*IDN?``, ``*RST``, ``*CLS``, ``*OPC?``, ``SYST:ERR?`` (FIFO error queue of 20,
``-350,"Queue overflow"`` when full), and per channel n —
Keysight: ``SOURn:FUNC SIN``, ``SOURn:FREQ f``, ``SOURn:VOLT v``, ``SOURn:VOLT:UNIT VPP``,
``OUTPn:LOAD INF``, ``OUTPn 1|0|ON|OFF``, queries ``SOURn:FREQ?``, ``SOURn:VOLT?``, ``OUTPn?``;
Rigol: ``:SOURn:APPL:SIN f,amp,offset,phase``, ``:SOURn:FREQ f``, ``:SOURn:VOLT v``,
``:OUTPn ON|OFF``, ``:OUTPn?``. Limits: sine 1 µHz..20 MHz, 1 mVpp..10 Vpp (high-Z load).
"""

from __future__ import annotations

import re

from drivers.sim.port import SimPort

F_MIN, F_MAX = 1e-6, 20e6
V_MIN, V_MAX = 1e-3, 10.0
_IDN = {
    "keysight": "Keysight Technologies,33522B,SIM00001,5.03-3.15-2.00-58-00",
    "rigol": "Rigol Technologies,DG1022Z,SIMDG0001,00.03.00",
}


class Serial(SimPort):
    scheme = "simscpi"
    options = {"dialect": str, "slot": int, "channels": int, "fault": str}

    def on_open(self) -> None:
        self.dialect = self.opts.get("dialect", "keysight")
        if self.dialect not in _IDN:
            self.is_open = False
            from serial import SerialException

            raise SerialException(f"simscpi:// dialect={self.dialect!r}: must be keysight or rigol")
        slot = self.opts.get("slot", 1)
        nch = self.opts.get("channels", 1)
        self.slots = {1: slot} if nch == 1 else {1: slot, 2: 3 - slot}
        self.errors: list[str] = []
        self._line = bytearray()

    def _err(self, code: int, text: str) -> None:
        if len(self.errors) >= 20:
            self.errors[-1] = '-350,"Queue overflow"'
        else:
            self.errors.append(f'{code},"{text}"')

    def received(self, data: bytes) -> None:
        self._line += data
        while b"\n" in self._line:
            raw, _, rest = self._line.partition(b"\n")
            self._line = bytearray(rest)
            line = raw.decode("ascii", "replace").strip()
            if line:
                self._command(line)

    def _channel(self, n: str) -> int | None:
        ch = int(n or 1)
        if ch not in self.slots:
            self._err(-114, "Header suffix out of range")
            return None
        return self.slots[ch]

    def _number(self, text: str, lo: float, hi: float) -> float | None:
        try:
            value = float(text)
        except ValueError:
            self._err(-104, "Data type error")
            return None
        if not lo <= value <= hi:
            self._err(-222, "Data out of range")
            return None
        return value

    def _command(self, line: str) -> None:
        head, _, arg = line.partition(" ")
        head_u, arg = head.upper().lstrip(":"), arg.strip()
        fault = self.opts.get("fault")
        if fault and head_u.startswith(fault.upper().lstrip(":")):
            self._err(-200, "Execution error")
            return
        b = self.bench
        if head_u == "*IDN?":
            self.reply((_IDN[self.dialect] + "\n").encode())
        elif head_u == "*OPC?":
            self.reply(b"1\n")
        elif head_u == "*CLS":
            self.errors.clear()
        elif head_u == "*RST":
            for slot in self.slots.values():
                b.set_generator(slot, f_hz=1000.0, vpp=0.1, on=False)
        elif head_u in ("SYST:ERR?", "SYSTEM:ERROR?", "SYST:ERR:NEXT?"):
            self.reply(((self.errors.pop(0) if self.errors else '0,"No error"') + "\n").encode())
        elif m := re.fullmatch(r"SOUR(?:CE)?(\d?):(FUNC|FREQ|VOLT|VOLT:UNIT|APPL:SIN)(\?)?", head_u):
            slot = self._channel(m.group(1))
            if slot is None:
                return
            what, query = m.group(2), m.group(3)
            g = b.generators[slot]
            if query:
                value = {"FREQ": g.f_hz, "VOLT": g.vpp}.get(what)
                if value is None:
                    self._err(-113, "Undefined header")
                else:
                    self.reply(f"{value:+.9E}\n".encode())
            elif what == "FUNC":
                if arg.upper() not in ("SIN", "SINUSOID"):
                    self._err(-224, "Illegal parameter value")  # only the sine is simulated
            elif what == "VOLT:UNIT":
                if arg.upper() != "VPP":
                    self._err(-224, "Illegal parameter value")
            elif what == "FREQ":
                if (f := self._number(arg, F_MIN, F_MAX)) is not None:
                    b.set_generator(slot, f_hz=f)
            elif what == "VOLT":
                if (v := self._number(arg, V_MIN, V_MAX)) is not None:
                    b.set_generator(slot, vpp=v)
            elif what == "APPL:SIN" and self.dialect == "rigol":
                parts = [p.strip() for p in arg.split(",")]
                if len(parts) < 2:
                    self._err(-109, "Missing parameter")
                    return
                f = self._number(parts[0], F_MIN, F_MAX)
                v = self._number(parts[1], V_MIN, V_MAX)
                if f is not None and v is not None:
                    b.set_generator(slot, f_hz=f, vpp=v)
            else:
                self._err(-113, "Undefined header")
        elif m := re.fullmatch(r"OUTP(?:UT)?(\d?)(:LOAD)?(\?)?", head_u):
            slot = self._channel(m.group(1))
            if slot is None:
                return
            if m.group(3):
                on = b.generators[slot].on
                self.reply(
                    (("ON" if on else "OFF") if self.dialect == "rigol" else str(int(on))).encode() + b"\n"
                )
            elif m.group(2):
                if arg.upper() not in ("INF", "INFINITY", "50"):
                    self._err(-224, "Illegal parameter value")
            elif arg.upper() in ("1", "ON"):
                b.set_generator(slot, on=True)
            elif arg.upper() in ("0", "OFF"):
                b.set_generator(slot, on=False)
            else:
                self._err(-224, "Illegal parameter value")
        else:
            self._err(-113, "Undefined header")
