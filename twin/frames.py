"""Frame files (for replay and analysis) and checkpoints (to stop a run and resume it identically).

Frame file layout (little-endian):

    b"SHAKELAB-FRAMES1"                 16 bytes, magic and version
    uint32 L, then L bytes of JSON      header: n, side, box, dtype, and the run's metadata
    zero padding to a multiple of 8
    records of fixed size, one per frame:
        float64 t (s from the quench), float64 floor_z (m),
        float32 positions (N,3) m, orientations (N,4), velocities (N,3) m/s, angular velocities (N,3)
        rad/s

Fixed-size records give random access by index (``FrameFile[k]``) and let a reader follow a file that
is still being written (a partial last record is ignored). float32 keeps positions to ~10 nm in a
0.15 m box, far below what any observable resolves.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from twin.frame import Frame

MAGIC = b"SHAKELAB-FRAMES1"


class FrameFileError(ValueError):
    """A file that is not a shakelab frame file, or is damaged."""


def _record_size(n: int) -> int:
    return 16 + 4 * 13 * n


class FrameWriter:
    """Appends frames to a file. ``keep`` > 0 reopens an existing file and keeps its first ``keep``
    frames (a resumed run continues after the frame of its checkpoint)."""

    def __init__(self, path: str | os.PathLike, n: int, side: float, box: tuple[float, float],
                 meta: dict | None = None, keep: int = 0):
        self.path = Path(path)
        self.n = n
        self._rec = _record_size(n)
        if keep > 0 and self.path.exists():
            ff = FrameFile(self.path)
            if ff.n != n:
                raise FrameFileError(f"{self.path}: holds {ff.n} cubes, the run has {n}")
            if len(ff) < keep:
                raise FrameFileError(f"{self.path}: has {len(ff)} frames, the checkpoint needs {keep}")
            offset = ff.data_offset + keep * self._rec
            self._fh = open(self.path, "r+b")
            self._fh.truncate(offset)
            self._fh.seek(offset)
            self.count = keep
            return
        header = json.dumps({"n": n, "side": side, "box": list(box), "dtype": "float32",
                             "meta": meta or {}}).encode()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")
        self._fh.write(MAGIC + struct.pack("<I", len(header)) + header)
        pad = (-self._fh.tell()) % 8
        self._fh.write(b"\0" * pad)
        self._fh.flush()
        self.count = 0

    def append(self, frame: Frame) -> None:
        if frame.n != self.n:
            raise FrameFileError(f"frame has {frame.n} cubes, the file {self.n}")
        n = self.n
        zeros = np.zeros((n, 3), dtype=np.float32)
        body = np.concatenate([
            np.asarray(frame.positions, dtype=np.float32).ravel(),
            np.asarray(frame.orientations, dtype=np.float32).ravel(),
            (zeros if frame.velocities is None else np.asarray(frame.velocities, np.float32)).ravel(),
            (zeros if frame.angular_velocities is None
             else np.asarray(frame.angular_velocities, np.float32)).ravel(),
        ])
        self._fh.write(struct.pack("<dd", frame.t, frame.floor_z) + body.astype("<f4").tobytes())
        self._fh.flush()
        self.count += 1

    def close(self) -> None:
        self._fh.close()


class FrameFile:
    """Read access to a frame file: ``len(ff)``, ``ff[k]`` (negative k from the end), iteration,
    ``ff.times()``. The length is re-read on each call, so a file being written can be followed."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        with open(self.path, "rb") as fh:
            if fh.read(16) != MAGIC:
                raise FrameFileError(f"{self.path}: not a shakelab frame file (bad magic)")
            (length,) = struct.unpack("<I", fh.read(4))
            try:
                self.header = json.loads(fh.read(length))
            except ValueError as exc:
                raise FrameFileError(f"{self.path}: damaged header ({exc})") from None
            pos = 20 + length
            self.data_offset = pos + (-pos) % 8
        self.n = int(self.header["n"])
        self.side = float(self.header["side"])
        self.box = tuple(self.header["box"])
        self.meta = self.header.get("meta", {})
        self._rec = _record_size(self.n)

    def __len__(self) -> int:
        return max(0, (self.path.stat().st_size - self.data_offset) // self._rec)

    def __getitem__(self, k: int) -> Frame:
        count = len(self)
        if k < 0:
            k += count
        if not 0 <= k < count:
            raise IndexError(f"frame {k}: the file holds {count} frames")
        with open(self.path, "rb") as fh:
            fh.seek(self.data_offset + k * self._rec)
            return self._decode(fh.read(self._rec))

    def _decode(self, raw: bytes) -> Frame:
        n = self.n
        t, floor_z = struct.unpack("<dd", raw[:16])
        arr = np.frombuffer(raw, dtype="<f4", offset=16).astype(np.float64)
        pos = arr[: 3 * n].reshape(n, 3)
        quat = arr[3 * n: 7 * n].reshape(n, 4)
        vel = arr[7 * n: 10 * n].reshape(n, 3)
        omg = arr[10 * n: 13 * n].reshape(n, 3)
        return Frame(t=t, positions=pos, orientations=quat, floor_z=floor_z, side=self.side,
                     box=(float(self.box[0]), float(self.box[1])), velocities=vel,
                     angular_velocities=omg)

    def __iter__(self) -> Iterator[Frame]:
        count = len(self)
        with open(self.path, "rb") as fh:
            fh.seek(self.data_offset)
            for _ in range(count):
                yield self._decode(fh.read(self._rec))

    def times(self) -> np.ndarray:
        """Frame times, s from the quench."""
        out = np.empty(len(self))
        with open(self.path, "rb") as fh:
            for k in range(out.size):
                fh.seek(self.data_offset + k * self._rec)
                out[k] = struct.unpack("<d", fh.read(8))[0]
        return out


def read_frames(path: str | os.PathLike) -> FrameFile:
    """Open a frame file: iterate its Frames, or index them (``read_frames(p)[k]``)."""
    return FrameFile(path)


def save_checkpoint(path: str | os.PathLike, meta: dict, arrays: dict[str, np.ndarray]) -> None:
    """Write the engine's complete state atomically (a crash mid-write leaves the old checkpoint),
    compressed: the contact-history slots are mostly empty, and a 900-cube checkpoint shrinks from
    3.8 MB to ~0.2 MB (small enough to carry a stopped sweep in git), in ~0.04 s."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    blob = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, __meta__=blob, **arrays)
    os.replace(tmp, path)


def load_checkpoint(path: str | os.PathLike) -> tuple[dict, dict[str, np.ndarray]]:
    try:
        with np.load(Path(path), allow_pickle=False) as data:
            meta = json.loads(bytes(data["__meta__"]).decode())
            arrays = {k: data[k].copy() for k in data.files if k != "__meta__"}
    except (OSError, ValueError, KeyError) as exc:
        raise FrameFileError(f"{path}: not a readable shakelab checkpoint ({exc})") from None
    return meta, arrays
