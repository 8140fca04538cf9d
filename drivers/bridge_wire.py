"""The ADXL345 bridge's serial protocol (921600 baud, 8N1), shared by the driver and its simulation.

The firmware in ``drivers/firmware/adxl345_bridge/`` implements the same bytes.

Command mode — ASCII lines ending in ``\\n``; every command gets one reply line:

    ``?``            → ``ID shakelab-adxl345-bridge,<version>,<bus>``
    ``R aa n``       → ``OK v0 v1 …``  read n (1..64) registers from hex address aa (two hex digits each)
    ``W aa vv``      → ``OK``          write hex value vv to register aa
    ``S 1``          → ``OK``          then binary stream frames until ``S 0``
    ``S 0``          (no reply; the host discards what is still in flight)
    errors           → ``ERR <what went wrong>``

Stream frame — 14 bytes, one FIFO sample each::

    A5 5A | seq u32 LE | x i16 LE | y i16 LE | z i16 LE | flags u8 | crc8

``seq`` counts sensor samples since ``S 1``: the firmware advances it by the samples it lost (from its
microsecond timer), so a jump in ``seq`` with ``FLAG_OVERFLOW`` set is a FIFO overflow, a jump without
it is frames lost on the line. ``crc8`` is CRC-8 (polynomial 0x07, init 0) over bytes 2..12.
At 3200 Hz the stream is 44.8 kB/s, 49 % of the line's 92.16 kB/s.
"""

from __future__ import annotations

import numpy as np

BAUDRATE = 921600
SYNC = b"\xa5\x5a"
FRAME_SIZE = 14
FLAG_OVERFLOW = 0x01
"""Set on the first frame after the sensor's FIFO overflowed (samples were lost before it)."""

FRAME_DTYPE = np.dtype(
    [
        ("sync", "<u2"),
        ("seq", "<u4"),
        ("x", "<i2"),
        ("y", "<i2"),
        ("z", "<i2"),
        ("flags", "u1"),
        ("crc", "u1"),
    ]
)
assert FRAME_DTYPE.itemsize == FRAME_SIZE


def _crc8_table() -> np.ndarray:
    table = np.zeros(256, dtype=np.uint8)
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ 0x07) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table[i] = c
    return table


CRC8_TABLE = _crc8_table()


def crc8_rows(body: np.ndarray) -> np.ndarray:
    """CRC-8/0x07 of each row of a (n, k) uint8 array."""
    crc = np.zeros(body.shape[0], dtype=np.uint8)
    for j in range(body.shape[1]):
        crc = CRC8_TABLE[crc ^ body[:, j]]
    return crc


def crc8(data: bytes) -> int:
    return int(crc8_rows(np.frombuffer(data, dtype=np.uint8)[None, :])[0])


def encode_frames(seq: np.ndarray, xyz: np.ndarray, flags: np.ndarray) -> bytes:
    """Frames for samples with sequence numbers ``seq``, counts ``xyz`` (n, 3) and ``flags``."""
    n = len(seq)
    f = np.zeros(n, dtype=FRAME_DTYPE)
    f["sync"] = 0x5AA5
    f["seq"] = seq
    f["x"], f["y"], f["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    f["flags"] = flags
    raw = f.view(np.uint8).reshape(n, FRAME_SIZE)
    raw[:, 13] = crc8_rows(raw[:, 2:13])
    return raw.tobytes()
