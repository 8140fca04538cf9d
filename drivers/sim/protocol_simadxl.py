"""``simadxl://<bench>[?options]``: the ADXL345 bridge (firmware + sensor), speaking
:mod:`drivers.bridge_wire`.

Streaming is computed lazily: when the host looks at the port, the samples the sensor took since the
last look (at the ODR, on the bench clock) become frames. The host side can hold ``buffer`` bytes
(default 64 KiB in real time, 64 KiB × 8 × speed under a speed-up: a sped-up host does many hosts'
work on a shared machine, so it gets more real-time slack); when
the host reads too slowly the bridge cannot send, the sensor's 32-sample FIFO overwrites its oldest
entries, and the next frame carries ``FLAG_OVERFLOW`` with ``seq`` advanced past the lost samples.

Options: ``buffer=BYTES``, ``corrupt_every=K`` (flip a bit in every K-th frame, from
``corrupt_after=S`` seconds after the port opened on), ``devid=0xNN``
(a wrong sensor), and the common ``drop_after``/``stall_after``/``stall_s`` (a stalled bridge sends
nothing and answers nothing).
"""

from __future__ import annotations

import math

import numpy as np

from drivers import bridge_wire as wire
from drivers.sim.adxl345 import DATAX0, DEVID, FIFO_STATUS, SimAdxl345
from drivers.sim.port import SimPort

FIFO_DEPTH = 32
VERSION = "1.0"


class Serial(SimPort):
    scheme = "simadxl"
    options = {"buffer": int, "corrupt_every": int, "corrupt_after": float, "devid": lambda s: int(s, 0)}

    def on_open(self) -> None:
        self.sensor = SimAdxl345(self.bench)
        if "devid" in self.opts:
            self.sensor.regs[DEVID] = self.opts["devid"] & 0xFF
        speed = self.bench.clock.speed
        # a sped-up host does the work of `speed` real-time hosts on a machine it shares: give it the
        # same real-time slack as a real host (64 KiB) times 8, so load alone does not overflow it
        self.capacity = self.opts.get("buffer", 65536 if speed <= 1 else int(65536 * 8 * speed))
        self._line = bytearray()
        self.streaming = False
        self.frames_sent = 0

    def poll_s(self) -> float:
        return 2e-3

    def on_unplugged(self) -> None:
        self.streaming = False

    def received(self, data: bytes) -> None:
        self._line += data
        while b"\n" in self._line:
            raw, _, rest = self._line.partition(b"\n")
            self._line = bytearray(rest)
            self._command(raw.decode("ascii", "replace").strip())

    def _command(self, line: str) -> None:
        if self.streaming:
            if line == "S 0":
                self.pump()
                self.streaming = False
            return  # while streaming the firmware listens only for S 0
        parts = line.split()
        s = self.sensor
        try:
            if line == "?":
                self.reply(f"ID shakelab-adxl345-bridge,{VERSION},spi\n".encode())
            elif parts[:1] == ["R"] and len(parts) == 3:
                addr, n = int(parts[1], 16), int(parts[2])
                if not (0 <= addr < 64 and 1 <= n <= 64 and addr + n <= 64):
                    raise ValueError("register range outside 0x00..0x3F or n outside 1..64")
                if addr <= DATAX0 < addr + n:
                    counts = s.sample_counts(np.array([self.bench.clock.now()]))[0]
                    s.regs[DATAX0 : DATAX0 + 6] = counts.astype("<i2").tobytes()
                s.regs[FIFO_STATUS] = 0
                self.reply(
                    ("OK " + " ".join(f"{s.read(a):02X}" for a in range(addr, addr + n)) + "\n").encode()
                )
            elif parts[:1] == ["W"] and len(parts) == 3:
                addr, value = int(parts[1], 16), int(parts[2], 16)
                if not (0 <= addr < 64 and 0 <= value <= 0xFF):
                    raise ValueError("register 0x00..0x3F, value 0x00..0xFF")
                s.write(addr, value)
                self.reply(b"OK\n")
            elif line == "S 1":
                if not s.measuring:
                    self.reply(b"ERR sensor in standby (POWER_CTL measure bit clear)\n")
                elif not s.fifo_stream:
                    self.reply(b"ERR FIFO not in stream mode (FIFO_CTL bits 7:6 must be 10)\n")
                else:
                    self.reply(b"OK\n")
                    self.streaming = True
                    self.t0 = self.bench.clock.now()
                    self.next_k = 0
                    self.odr = s.odr
                    self.pending_overflow = False
            elif line == "S 0":
                pass
            else:
                self.reply(f"ERR unknown command {line[:20]!r}\n".encode())
        except ValueError as exc:
            self.reply(f"ERR bad arguments: {exc}\n".encode())

    def pump(self) -> None:
        if not self.streaming or self.stalled():
            if self.streaming:  # a stalled bridge loses what the FIFO cannot hold
                k_now = int(math.floor((self.bench.clock.now() - self.t0) * self.odr))
                if k_now - self.next_k > FIFO_DEPTH:
                    self.next_k = k_now - FIFO_DEPTH
                    self.pending_overflow = True
            return
        k_end = int(math.floor((self.bench.clock.now() - self.t0) * self.odr))
        n_new = k_end - self.next_k
        if n_new <= 0:
            return
        free = max(0, (self.capacity - len(self._rx)) // wire.FRAME_SIZE)
        ks = np.arange(self.next_k, k_end, dtype=np.int64)
        flags = np.zeros(len(ks), dtype=np.uint8)
        if n_new > free + FIFO_DEPTH:
            # the host did not read: the line filled, then the FIFO kept only its last 32 samples
            ks = np.concatenate([ks[:free], ks[-FIFO_DEPTH:]])
            flags = np.zeros(len(ks), dtype=np.uint8)
            flags[free] = wire.FLAG_OVERFLOW
        if self.pending_overflow and len(flags):
            flags[0] |= wire.FLAG_OVERFLOW
            self.pending_overflow = False
        self.next_k = k_end
        t = self.t0 + (ks + 1) / self.odr
        counts = self.sensor.sample_counts(t)
        data = bytearray(wire.encode_frames(ks.astype(np.uint32), counts, flags))
        k = self.opts.get("corrupt_every")
        if k and self.bench.clock.now() - self._t_open >= self.opts.get("corrupt_after", 0.0):
            idx = np.arange(len(ks)) + self.frames_sent
            for j in np.nonzero((idx + 1) % k == 0)[0]:
                data[j * wire.FRAME_SIZE + 7] ^= 0x10
        self.frames_sent += len(ks)
        self.reply(bytes(data))
