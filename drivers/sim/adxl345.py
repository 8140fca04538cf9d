"""A simulated ADXL345 glued to the container: register map, data rate, noise, quantisation, clipping.

The sensor reads the bench's plate: z = plate acceleration + 1 g (gravity; the z axis points up),
x and y = a small cross-axis share of it; plus white noise at the datasheet densities
(290 µg/√Hz x, y; 430 µg/√Hz z) over the output bandwidth ODR/2, rounded to the LSB
(3.9 mg in full resolution, 3.9 mg·2^range in 10-bit mode) and clipped at the range.
The output low-pass filter and the FIFO's own timing are not modelled: samples are instantaneous.
"""

from __future__ import annotations

import numpy as np

from drivers.protocol import G
from drivers.sim.bench import SimBench

DEVID, BW_RATE, POWER_CTL, INT_SOURCE, DATA_FORMAT = 0x00, 0x2C, 0x2D, 0x30, 0x31
DATAX0, FIFO_CTL, FIFO_STATUS = 0x32, 0x38, 0x39
LSB_G = 0.0039
_READ_ONLY = {DEVID, INT_SOURCE, 0x32, 0x33, 0x34, 0x35, 0x36, 0x37, FIFO_STATUS}


def odr_hz(bw_rate: int) -> float:
    """Output data rate for a BW_RATE value (rate code in bits 3:0): 3200 Hz / 2^(15 − code)."""
    return 3200.0 / 2 ** (15 - (bw_rate & 0x0F))


class SimAdxl345:
    def __init__(self, bench: SimBench):
        self.bench = bench
        self.regs = bytearray(64)
        self.regs[DEVID] = 0xE5
        self.regs[BW_RATE] = 0x0A  # power-on: 100 Hz
        self.regs[INT_SOURCE] = 0x02

    def read(self, addr: int) -> int:
        return self.regs[addr]

    def write(self, addr: int, value: int) -> None:
        if addr not in _READ_ONLY:
            self.regs[addr] = value & 0xFF

    @property
    def odr(self) -> float:
        return odr_hz(self.regs[BW_RATE])

    @property
    def measuring(self) -> bool:
        return bool(self.regs[POWER_CTL] & 0x08)

    @property
    def fifo_stream(self) -> bool:
        return (self.regs[FIFO_CTL] >> 6) == 0b10

    def scale_and_limits(self) -> tuple[float, int, int]:
        """(g per LSB, lowest count, highest count) for the current DATA_FORMAT."""
        fmt = self.regs[DATA_FORMAT]
        rng = fmt & 0x03
        if fmt & 0x08:
            bits = 10 + rng
            lsb = LSB_G
        else:
            bits = 10
            lsb = LSB_G * 2**rng
        return lsb, -(2 ** (bits - 1)), 2 ** (bits - 1) - 1

    def sample_counts(self, t: np.ndarray) -> np.ndarray:
        """Counts (n, 3) int16 at simulated times t (s)."""
        p = self.bench.sensor_params
        az = self.bench.plate_acceleration(t) / G  # in g
        bw = self.odr / 2.0
        rng = self.bench.rng_sensor
        n = len(t)
        g_xyz = np.empty((n, 3))
        g_xyz[:, 0] = p.cross_axis[0] * az + rng.normal(0.0, p.noise_xy_g_rthz * np.sqrt(bw), n)
        g_xyz[:, 1] = p.cross_axis[1] * az + rng.normal(0.0, p.noise_xy_g_rthz * np.sqrt(bw), n)
        g_xyz[:, 2] = 1.0 + az + rng.normal(0.0, p.noise_z_g_rthz * np.sqrt(bw), n)
        lsb, lo, hi = self.scale_and_limits()
        return np.clip(np.rint(g_xyz / lsb), lo, hi).astype(np.int16)
