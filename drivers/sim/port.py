"""Base of the simulated instruments' pyserial ports, with fault injection from URL query options.

A simulated port is a ``serial.SerialBase``: the driver writes the instrument's bytes, the
instrument's answer appears in the receive buffer. Time-outs are in the bench clock's seconds.

Fault options every simulated port accepts (seconds of simulated time since the port opened):

    ``drop_after=S``           the line is gone after S s (as an unplugged USB adapter:
                                 reads and writes raise ``SerialException``)
    ``stall_after=S&stall_s=D`` the instrument stops answering for D s from S s on
"""

from __future__ import annotations

import collections
import math
import threading
import urllib.parse

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from drivers.sim.bench import SimBench, lookup

COMMON_OPTIONS = {"drop_after": float, "stall_after": float, "stall_s": float}


class SimPort(SerialBase):
    scheme = ""
    options: dict = {}  # scheme-specific option → type

    def __init__(self, *args, **kwargs):
        self._rx = bytearray()
        self._io_lock = threading.RLock()
        self.bench: SimBench | None = None
        self.opts: dict = {}
        # the bytes exchanged, for wire-level tests: ("tx", host→instrument) / ("rx", short replies)
        self.wire_log: collections.deque = collections.deque(maxlen=2000)
        super().__init__(*args, **kwargs)

    # -- pyserial plumbing ------------------------------------------------------------------------
    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        self.from_url(self._port)
        self._t_open = self.bench.clock.now()
        self.is_open = True
        self.on_open()

    def from_url(self, url: str) -> None:
        parts = urllib.parse.urlsplit(url)
        allowed = {**COMMON_OPTIONS, **self.options}
        if parts.scheme != self.scheme:
            raise SerialException(f"expected a {self.scheme}://<bench>[?options] URL, got {url!r}")
        try:
            self.bench = lookup(parts.netloc)
        except LookupError as exc:
            raise SerialException(f"{self.scheme}://{parts.netloc}: {exc}") from None
        opts = {}
        for key, values in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items():
            if key not in allowed:
                raise SerialException(f"{self.scheme}:// option {key!r} unknown; allowed: {sorted(allowed)}")
            try:
                opts[key] = allowed[key](values[-1])
            except ValueError:
                raise SerialException(
                    f"{self.scheme}:// option {key}={values[-1]!r}: must be {allowed[key].__name__}"
                ) from None
        self.opts = opts

    def _reconfigure_port(self) -> None:
        pass

    def close(self) -> None:
        self.is_open = False

    def _alive(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        drop = self.opts.get("drop_after")
        if drop is not None and self.bench.clock.now() - self._t_open >= drop:
            self.on_unplugged()
            raise SerialException(
                f"{self.scheme}://{self.bench.name}: device disconnected (read failed: no such device)"
            )

    def stalled(self) -> bool:
        s0 = self.opts.get("stall_after")
        if s0 is None:
            return False
        dt = self.bench.clock.now() - self._t_open
        return s0 <= dt < s0 + self.opts.get("stall_s", math.inf)

    @property
    def in_waiting(self) -> int:
        self._alive()
        with self._io_lock:
            self.pump()
            return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        self._alive()
        clock = self.bench.clock
        deadline = None if self._timeout is None else clock.now() + self._timeout
        while True:
            with self._io_lock:
                self.pump()
                if (
                    len(self._rx) >= size
                    or self._timeout == 0
                    or (deadline is not None and clock.now() >= deadline)
                ):
                    out = bytes(self._rx[:size])
                    del self._rx[:size]
                    if len(out) <= 64:
                        self.wire_log.append(("rx", out))
                    return out
            clock.sleep(self.poll_s())
            self._alive()

    def poll_s(self) -> float:
        """How long (bench seconds) a blocked read waits before looking again."""
        return 1e-3

    def write(self, data) -> int:
        self._alive()
        data = bytes(data)
        self.wire_log.append(("tx", data))
        with self._io_lock:
            if not self.stalled():
                self.received(data)
        return len(data)

    def reset_input_buffer(self) -> None:
        self._alive()
        with self._io_lock:
            self.pump()
            self._rx.clear()

    def reset_output_buffer(self) -> None:
        self._alive()

    @property
    def out_waiting(self) -> int:
        return 0

    def _update_break_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True

    # -- what an instrument implements ------------------------------------------------------------
    def on_open(self) -> None:
        pass

    def on_unplugged(self) -> None:
        """The line died: what the instrument itself does then (e.g. the bridge stops streaming)."""

    def received(self, data: bytes) -> None:
        """Bytes from the host arrived; append answers to ``self._rx``."""
        raise NotImplementedError

    def pump(self) -> None:
        """Bring the receive buffer up to the bench's current time (streaming instruments)."""

    def reply(self, data: bytes) -> None:
        self._rx += data
