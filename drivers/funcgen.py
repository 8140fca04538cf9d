"""Function generators: the manual (operator-set) Pasco units and remote SCPI generators.

Every generator offers the same small surface, so the bench does not care which it has:

    gen.set_sine(f_hz, vpp)    # validated against its limits before anything is sent or asked
    gen.output(True)           # output on / off
    gen.setpoint               # (f_hz, vpp, on) as last set and confirmed
    gen.identity()             # JSON-able description

Units: Hz and volts peak-to-peak at the generator's output.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass

import serial

from drivers.errors import InstrumentError, SetpointError
from drivers.ports import open_port


@dataclass(frozen=True)
class GeneratorLimits:
    """What this bench lets a generator be set to: sine frequency range (Hz) and amplitude ceiling
    (Vpp). The ceiling protects the speaker; it is lower than what the generators can do."""

    f_min_hz: float = 1.0
    f_max_hz: float = 1500.0
    vpp_min: float = 1e-3
    vpp_ceiling: float = 5.0

    def check(self, name: str, f_hz: float, vpp: float) -> None:
        if (
            not isinstance(f_hz, (int, float))
            or math.isnan(f_hz)
            or not self.f_min_hz <= f_hz <= self.f_max_hz
        ):
            raise SetpointError(
                name, f"frequency {f_hz!r} Hz refused: allowed {self.f_min_hz:g}..{self.f_max_hz:g} Hz"
            )
        if (
            not isinstance(vpp, (int, float))
            or math.isnan(vpp)
            or not self.vpp_min <= vpp <= self.vpp_ceiling
        ):
            raise SetpointError(
                name,
                f"amplitude {vpp!r} Vpp refused: allowed {self.vpp_min:g}.."
                f"{self.vpp_ceiling:g} Vpp (the amplitude ceiling)",
            )


class ManualGenerator:
    """A generator set by hand (Pasco PI-9587C, PI-8127): it has no remote interface.

        gen = ManualGenerator("generator 1", confirm=lambda msg: input(msg + " [y/N] ") == "y")
        gen.set_sine(125.0, 1.0)   # asks the operator, records the setpoint once confirmed
        gen.output(True)

    ``confirm(message) -> bool`` asks the operator to do what the message says and to confirm;
    a refusal is an :class:`InstrumentError`. ``notify(message)`` tells the operator something that
    cannot wait for a confirmation (switching outputs off during a shutdown). ``operator`` is called
    with (f_hz, vpp, on) after each confirmed step: the simulated bench's hands on the knobs.
    """

    def __init__(
        self,
        name: str,
        confirm: Callable[[str], bool] | None,
        notify: Callable[[str], None] | None = None,
        operator: Callable[[float, float, bool], None] | None = None,
        limits: GeneratorLimits | None = None,
        model: str = "Pasco PI-9587C",
    ):
        self.name, self.model = name, model
        self.limits = limits or GeneratorLimits()
        self._confirm, self._notify, self._operator = confirm, notify, operator
        self.setpoint = (None, None, False)
        self.history: list[tuple[str, bool]] = []

    def identity(self) -> dict:
        f, v, on = self.setpoint
        return {
            "model": self.model,
            "interface": "manual (operator-confirmed)",
            "port": None,
            "connected": True,
            "setpoint": {"f_hz": f, "vpp": v, "output": on},
        }

    def _ask(self, message: str) -> None:
        if self._confirm is None:
            raise InstrumentError(self.name, "a manual generator needs an operator confirmation callback")
        ok = bool(self._confirm(message))
        self.history.append((message, ok))
        if not ok:
            raise InstrumentError(self.name, f"operator did not confirm: {message}")

    def set_sine(self, f_hz: float, vpp: float) -> None:
        self.limits.check(self.name, f_hz, vpp)
        self._ask(f"Set {self.name} ({self.model}) to a sine of {f_hz:.3f} Hz, {vpp:.3f} Vpp")
        self.setpoint = (float(f_hz), float(vpp), self.setpoint[2])
        if self._operator:
            self._operator(*self.setpoint)

    def output(self, on: bool) -> None:
        self._ask(f"Switch the output of {self.name} {'ON' if on else 'OFF'}")
        self.setpoint = (self.setpoint[0], self.setpoint[1], bool(on))
        if self._operator:
            self._operator(*self.setpoint)

    def safe(self) -> None:
        """Ask for the output off without waiting for a confirmation (raises InstrumentError if the
        operator could not be told)."""
        was_on = self.setpoint[2]
        self.setpoint = (self.setpoint[0], self.setpoint[1], False)
        try:
            if self._notify and was_on:
                self._notify(f"Switch the output of {self.name} OFF")
            if self._operator:
                self._operator(*self.setpoint)
        except Exception as exc:
            raise InstrumentError(self.name, f"could not ask for the output off: {exc}") from None

    def close(self) -> None:
        pass


_ERR = re.compile(r"^\s*([+-]?\d+)\s*,\s*\"?(.*?)\"?\s*$")


class ScpiInstrument:
    """A SCPI generator on a serial (USB-CDC) line: ``*IDN?``, the error queue, and its channels.

        inst = ScpiInstrument("simscpi://bench-1", dialect="keysight")
        ch1 = inst.channel(1, name="generator 1")
        ch1.set_sine(125.0, 1.0)     # SOUR1:FREQ 125 / SOUR1:VOLT 1, then SYST:ERR? until 0,"No error"
        ch1.output(True)             # OUTP1 1

    Dialects: ``keysight`` (33500 series) and ``rigol`` (DG series, ``:SOUR1:APPL:SIN f,amp,0,0``).
    Every setting is followed by draining ``SYST:ERR?``; any error raises with the command that
    caused it.
    """

    def __init__(
        self,
        url: str,
        dialect: str = "keysight",
        name: str = "generator",
        timeout_s: float = 1.0,
        baudrate: int = 115200,
    ):
        if dialect not in ("keysight", "rigol"):
            raise SetpointError(name, f"dialect={dialect!r}: must be 'keysight' or 'rigol'")
        self.url, self.dialect, self.name, self.timeout_s = url, dialect, name, timeout_s
        self.port = open_port(url, name, baudrate=baudrate, timeout=timeout_s)
        self.idn = self.query("*IDN?")
        self.write("*CLS")

    def write(self, command: str) -> None:
        try:
            self.port.write((command + "\n").encode("ascii"))
            self.port.flush()
        except (serial.SerialException, OSError) as exc:
            raise InstrumentError(self.name, f"sending {command!r} on {self.url} failed: {exc}") from None

    def query(self, command: str) -> str:
        self.write(command)
        try:
            line = self.port.read_until(b"\n")
        except (serial.SerialException, OSError) as exc:
            raise InstrumentError(self.name, f"reading the reply to {command!r} failed: {exc}") from None
        if not line.endswith(b"\n"):
            raise InstrumentError(
                self.name, f"no reply to {command!r} within {self.timeout_s} s on {self.url}"
            )
        return line.decode("ascii", "replace").strip()

    def errors(self) -> list[str]:
        """Drain the error queue (at most 32 entries): the errors, oldest first."""
        found = []
        for _ in range(32):
            reply = self.query("SYST:ERR?")
            m = _ERR.match(reply)
            if not m:
                raise InstrumentError(self.name, f"unreadable SYST:ERR? reply {reply!r}")
            if int(m.group(1)) == 0:
                return found
            found.append(f'{m.group(1)},"{m.group(2)}"')
        return found

    def checked(self, *commands: str) -> None:
        """Send commands, then raise if the error queue holds anything."""
        for c in commands:
            self.write(c)
        errs = self.errors()
        if errs:
            raise InstrumentError(self.name, f"refused {' / '.join(commands)!r}: {'; '.join(errs)}")

    def channel(self, n: int, name: str | None = None, limits: GeneratorLimits | None = None) -> ScpiChannel:
        return ScpiChannel(self, n, name or f"{self.name} ch{n}", limits)

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:
            pass


def _num(x: float) -> str:
    return f"{x:.9g}"


class ScpiChannel:
    """One output channel of a :class:`ScpiInstrument`, used as a generator."""

    def __init__(self, inst: ScpiInstrument, n: int, name: str, limits: GeneratorLimits | None = None):
        self.inst, self.n, self.name = inst, n, name
        self.limits = limits or GeneratorLimits()
        self.setpoint = (None, None, False)
        if inst.dialect == "keysight":
            inst.checked(f"SOUR{n}:FUNC SIN", f"SOUR{n}:VOLT:UNIT VPP", f"OUTP{n}:LOAD INF")

    def identity(self) -> dict:
        f, v, on = self.setpoint
        return {
            "model": self.inst.idn,
            "interface": f"SCPI ({self.inst.dialect})",
            "port": self.inst.url,
            "channel": self.n,
            "connected": bool(self.inst.port.is_open),
            "setpoint": {"f_hz": f, "vpp": v, "output": on},
        }

    def set_sine(self, f_hz: float, vpp: float) -> None:
        self.limits.check(self.name, f_hz, vpp)
        n = self.n
        if self.inst.dialect == "keysight":
            self.inst.checked(f"SOUR{n}:FREQ {_num(f_hz)}", f"SOUR{n}:VOLT {_num(vpp)}")
        else:
            self.inst.checked(f":SOUR{n}:APPL:SIN {_num(f_hz)},{_num(vpp)},0,0")
        self.setpoint = (float(f_hz), float(vpp), self.setpoint[2])

    def output(self, on: bool) -> None:
        n = self.n
        if self.inst.dialect == "keysight":
            self.inst.checked(f"OUTP{n} {1 if on else 0}")
        else:
            self.inst.checked(f":OUTP{n} {'ON' if on else 'OFF'}")
        self.setpoint = (self.setpoint[0], self.setpoint[1], bool(on))

    def safe(self) -> None:
        """Output off, without the error-queue check (a dead line must not hold up the shutdown);
        raises InstrumentError when the command could not be sent: the output may still be on."""
        cmd = f"OUTP{self.n} 0" if self.inst.dialect == "keysight" else f":OUTP{self.n} OFF"
        self.inst.write(cmd)
        self.setpoint = (self.setpoint[0], self.setpoint[1], False)

    def close(self) -> None:
        self.inst.close()
