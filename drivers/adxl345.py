"""The ADXL345 accelerometer on the container, read through the microcontroller bridge.

    acc = Adxl345("simadxl://bench-1", clock=bench_clock)   # or "/dev/ttyACM0"
    acc.bring_up()               # DEVID 0xE5; 3200 Hz; full resolution ±8 g; FIFO stream; measure
    acc.start_stream()
    block = acc.read_block()     # StreamBlock: seq, t (s, host clock), g (n, 3), flags; counters
    acc.stop_stream()

Wire format: :mod:`drivers.bridge_wire`. Sample times come from the sequence counter at the nominal
data rate, anchored to the host timestamp of the ``S 1`` command (sample k is taken (k+1)/ODR after
the bridge starts the sensor's stream); the arrival time of each block is kept as well. The ODR's
own tolerance is not corrected (a 1 % fast sensor gains 1 % in time). The driver
detects corrupt frames (CRC or sync), gaps in ``seq`` (frames lost on the line) and FIFO overflow
(``FLAG_OVERFLOW``), counts them, and marks the samples that follow them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import serial

from drivers import bridge_wire as wire
from drivers.errors import InstrumentError, SetpointError
from drivers.ports import open_port
from drivers.sim.clock import WallClock

DEVID, BW_RATE, POWER_CTL, DATA_FORMAT, FIFO_CTL = 0x00, 0x2C, 0x2D, 0x31, 0x38
LSB_G = 0.0039
RATE_CODES = {3200.0: 0x0F, 1600.0: 0x0E, 800.0: 0x0D, 400.0: 0x0C, 200.0: 0x0B, 100.0: 0x0A}
RANGE_CODES = {2: 0b00, 4: 0b01, 8: 0b10, 16: 0b11}
FULL_RES = 0x08
FIFO_STREAM = 0b10 << 6
MEASURE = 0x08

# sample marks in StreamBlock.marks
MARK_GAP = 1  # frames missing before this sample (line loss or corrupt frames)
MARK_OVERFLOW = 2  # FIFO overflow before this sample


@dataclass
class StreamBlock:
    """Samples that arrived in one read: ``seq`` (int64, unwrapped), ``t`` (s, host clock),
    ``g`` (n, 3) acceleration in g (x, y, z), ``marks`` (MARK_* bits), ``t_arrival`` (s)."""

    seq: np.ndarray
    t: np.ndarray
    g: np.ndarray
    marks: np.ndarray
    t_arrival: float


class Adxl345:
    def __init__(
        self, url: str, clock: WallClock | None = None, timeout_s: float = 0.5, name: str = "accelerometer"
    ):
        self.url, self.name, self.timeout_s = url, name, timeout_s
        self.clock = clock or WallClock()
        self.port = open_port(url, name, baudrate=wire.BAUDRATE, timeout=timeout_s)
        self.bridge_id = None
        self.odr_hz = None
        self.range_g = None
        self.streaming = False
        self.frames_ok = 0
        self.frames_corrupt = 0
        self.samples_lost_line = 0
        self.samples_lost_overflow = 0
        self.overflows = 0

    # -- command mode -----------------------------------------------------------------------------
    def _io_error(self, what: str, exc: Exception) -> InstrumentError:
        return InstrumentError(self.name, f"{what} on {self.url} failed: {exc}")

    def command(self, line: str) -> str:
        """Send one command line, return the bridge's reply without the leading ``OK``."""
        try:
            self.port.write((line + "\n").encode("ascii"))
            reply = self.port.read_until(b"\n")
        except (serial.SerialException, OSError) as exc:
            raise self._io_error(f"command {line!r}", exc) from None
        if not reply.endswith(b"\n"):
            raise InstrumentError(
                self.name,
                f"bridge did not answer {line!r} within {self.timeout_s} s (read time-out on {self.url})",
            )
        text = reply.decode("ascii", "replace").strip()
        if text.startswith("ERR"):
            raise InstrumentError(self.name, f"bridge refused {line!r}: {text[3:].strip()}")
        if text.startswith("OK"):
            return text[2:].strip()
        if text.startswith("ID"):
            return text[2:].strip()
        raise InstrumentError(self.name, f"unexpected bridge reply {text!r} to {line!r}")

    def read_registers(self, addr: int, n: int = 1) -> bytes:
        return bytes(int(x, 16) for x in self.command(f"R {addr:02X} {n}").split())

    def write_register(self, addr: int, value: int, verify: bool = True) -> None:
        self.command(f"W {addr:02X} {value:02X}")
        if verify:
            back = self.read_registers(addr)[0]
            if back != value:
                raise InstrumentError(
                    self.name, f"register 0x{addr:02X} reads 0x{back:02X} after writing 0x{value:02X}"
                )

    def bring_up(self, odr_hz: float = 3200.0, range_g: int = 8) -> None:
        """Check the sensor and configure it for the bench: full resolution, FIFO stream, measuring."""
        if odr_hz not in RATE_CODES:
            raise SetpointError(self.name, f"data rate {odr_hz} Hz: allowed {sorted(RATE_CODES)}")
        if range_g not in RANGE_CODES:
            raise SetpointError(self.name, f"range ±{range_g} g: allowed ±{sorted(RANGE_CODES)} g")
        try:
            self.port.write(b"S 0\n")  # a bridge left streaming by an earlier session stops first
            self.clock.sleep(0.02)
            self.port.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            raise self._io_error("flushing the line", exc) from None
        self.bridge_id = self.command("?")
        devid = self.read_registers(DEVID)[0]
        if devid != 0xE5:
            raise InstrumentError(
                self.name, f"DEVID reads 0x{devid:02X}, an ADXL345 reads 0xE5 (wrong sensor or wiring)"
            )
        self.write_register(POWER_CTL, 0x00)  # standby while configuring
        self.write_register(BW_RATE, RATE_CODES[odr_hz])
        self.write_register(DATA_FORMAT, FULL_RES | RANGE_CODES[range_g])
        self.write_register(FIFO_CTL, FIFO_STREAM | 16)  # watermark 16 of 32
        self.write_register(POWER_CTL, MEASURE)
        self.odr_hz, self.range_g = float(odr_hz), range_g

    @property
    def clip_g(self) -> tuple[float, float]:
        """Lowest and highest readable acceleration in the current range, g."""
        half = RANGE_CODES[self.range_g] + 9  # full resolution: 10..13 bits
        return -(2**half) * LSB_G, (2**half - 1) * LSB_G

    def identity(self) -> dict:
        return {
            "model": "ADXL345 via serial bridge",
            "bridge": self.bridge_id,
            "port": self.url,
            "connected": bool(self.port and self.port.is_open),
            "odr_hz": self.odr_hz,
            "range_g": self.range_g,
            "frames_ok": self.frames_ok,
            "frames_corrupt": self.frames_corrupt,
            "samples_lost_line": self.samples_lost_line,
            "samples_lost_overflow": self.samples_lost_overflow,
        }

    # -- streaming --------------------------------------------------------------------------------
    def start_stream(self) -> None:
        if self.odr_hz is None:
            raise InstrumentError(self.name, "bring_up() must run before streaming")
        t_send = self.clock.now()
        self.command("S 1")
        self.streaming = True
        self._buf = bytearray()
        self._t0 = t_send
        self._last_seq = None  # last unwrapped seq delivered

    def stop_stream(self) -> None:
        """Stop streaming and discard frames still in flight (never raises on a dead line)."""
        if not self.streaming:
            return
        self.streaming = False
        try:
            self.port.write(b"S 0\n")
            self.clock.sleep(0.02)
            self.port.reset_input_buffer()
        except Exception:
            pass

    def read_block(self, min_s: float = 0.01) -> StreamBlock:
        """Everything that has arrived, at least ``min_s`` seconds of stream when it is flowing
        (fewer, larger reads cost the host less); waits up to the time-out for the first frame."""
        try:
            n = self.port.in_waiting
            want = int(min_s * self.odr_hz) * wire.FRAME_SIZE
            if n < want:
                self.clock.sleep((want - n) / (wire.FRAME_SIZE * self.odr_hz))
                n = self.port.in_waiting
            data = self.port.read(n) if n >= wire.FRAME_SIZE else self.port.read(max(n, wire.FRAME_SIZE))
        except (serial.SerialException, OSError) as exc:
            raise self._io_error("reading the stream", exc) from None
        t_arr = self.clock.now()
        if not data:
            raise InstrumentError(
                self.name,
                f"no stream data for {self.timeout_s} s (read time-out on "
                f"{self.url}: bridge stalled or sensor stopped)",
            )
        self._buf += data
        return self._parse(t_arr)

    def _parse(self, t_arr: float) -> StreamBlock:
        buf = self._buf
        chunks = []
        pos = 0
        while len(buf) - pos >= wire.FRAME_SIZE:
            if buf[pos : pos + 2] != wire.SYNC:
                j = buf.find(wire.SYNC, pos + 1)
                self.frames_corrupt += 1  # bytes of a damaged frame
                if j < 0:
                    pos = len(buf) - 1 if buf[-1:] == wire.SYNC[:1] else len(buf)
                    break
                pos = j
                continue
            m = (len(buf) - pos) // wire.FRAME_SIZE
            raw = np.frombuffer(bytes(buf[pos : pos + m * wire.FRAME_SIZE]), dtype=np.uint8).reshape(m, -1)
            sync_ok = (raw[:, 0] == 0xA5) & (raw[:, 1] == 0x5A)
            n_ok = m if sync_ok.all() else int(np.argmin(sync_ok))  # frames up to the first lost sync
            raw = raw[:n_ok]
            good = wire.crc8_rows(raw[:, 2:13]) == raw[:, 13]
            self.frames_corrupt += int((~good).sum())
            if good.any():
                chunks.append(raw[good].copy().view(wire.FRAME_DTYPE).ravel())
            pos += n_ok * wire.FRAME_SIZE
        del buf[:pos]
        frames = np.concatenate(chunks) if chunks else np.zeros(0, dtype=wire.FRAME_DTYPE)
        self.frames_ok += len(frames)
        return self._samples(frames, t_arr)

    def _samples(self, f: np.ndarray, t_arr: float) -> StreamBlock:
        # the 32-bit counter wraps after 15 days at 3200 Hz: longer than any run, so no unwrapping
        seq = f["seq"].astype(np.int64)
        marks = np.zeros(len(seq), dtype=np.uint8)
        first_prev = self._last_seq if self._last_seq is not None else (seq[0] - 1 if len(seq) else 0)
        prev = np.concatenate([[first_prev], seq[:-1]])
        jump = seq - prev - 1
        over = (f["flags"] & wire.FLAG_OVERFLOW) != 0
        marks[over] |= MARK_OVERFLOW
        marks[(jump > 0) & ~over] |= MARK_GAP
        self.samples_lost_overflow += int(jump[over].clip(min=0).sum())
        self.overflows += int(over.sum())
        self.samples_lost_line += int(jump[~over].clip(min=0).sum())
        if len(seq):
            self._last_seq = int(seq[-1])
        t = self._t0 + (seq + 1) / self.odr_hz
        g = np.stack([f["x"], f["y"], f["z"]], axis=1).astype(np.float64) * LSB_G
        return StreamBlock(seq=seq, t=t, g=g, marks=marks, t_arrival=t_arr)

    def close(self) -> None:
        self.stop_stream()
        try:
            self.port.close()
        except Exception:
            pass
