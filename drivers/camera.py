"""The camera above the box: OpenCV's ``VideoCapture`` with frames stamped on the bench's clock.

    cam = Camera("/dev/video0", clock=bench.clock, width=1280, height=1024, fps=30)   # or 0, a URL, a file
    frame = cam.read()                       # CameraFrame: index, t_s (bench clock), image, flags
    rec = VideoRecorder("data/video/run-7.mp4", fps=30, size=(1280, 1024))
    stream = CameraStream(cam, on_frame=print, recorder=rec)
    stream.start(); ...; stream.stop()       # gaps (a camera unplugged mid-run) are flagged, not fatal
    cam.close()

Sources (:func:`parse_source`): an integer or a decimal string is a camera index (``0``), a path under
``/dev`` a V4L2 device, anything with ``://`` a stream URL (rtsp, http), any other path a video file,
``"sim"`` the simulated camera (:mod:`drivers.sim_camera`, passed in as ``capture``).

Times. A live camera's frame is stamped with ``clock.now()`` just after ``grab()`` returns, on the
same clock as Γ(t) and the relay command (``Bench.clock``); a file's frames with the file's own time
line (frame index / frame rate), since the file's bench clock is long
gone: :attr:`Camera.t0_s` shifts them (the quench's time in the file).

Dropped frames. At the camera's frame rate f, two frames more than 1.5/f apart mean
``round(gap·f) − 1`` frames were lost: they are added to :attr:`Camera.dropped` and the next frame
carries the flag ``"dropped"`` and ``dropped_before``. A frame whose size differs from the first one's
is flagged ``"wrong_size"`` and not handed on; a frame stamped no later than the previous one
``"out_of_order"`` likewise.
"""

from __future__ import annotations

import csv
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from drivers.errors import InstrumentError, SetpointError

CODECS = {".mp4": "mp4v", ".avi": "MJPG", ".mkv": "mp4v"}
"""Container suffix → FourCC of the recorder (compressed; OpenCV's FFmpeg build writes all three)."""

DROP_FACTOR = 1.5
"""Two frames more than this many nominal intervals apart have lost frames between them."""


def parse_source(source) -> int | str:
    """A camera index (int), a device path, a stream URL, a file path, or "sim"; a clear error for
    anything else."""
    if isinstance(source, bool) or source is None:
        raise SetpointError("camera", f"source={source!r}: allowed a camera index (0, 1, …), a device "
                                      "path (/dev/video0), a stream URL (rtsp://…), a video file or 'sim'")
    if isinstance(source, (int, np.integer)):
        if source < 0:
            raise SetpointError("camera", f"source={source}: a camera index must be >= 0")
        return int(source)
    if not isinstance(source, (str, os.PathLike)):
        raise SetpointError("camera", f"source={source!r}: must be an index, a path, a URL or 'sim'")
    s = os.fspath(source).strip()
    if not s:
        raise SetpointError("camera", "source is empty: allowed an index, a device path, a URL, a file "
                                      "or 'sim'")
    if s.isdigit():
        return int(s)
    return s


def source_kind(source: int | str) -> str:
    """"index", "device", "url", "sim" or "file"."""
    if isinstance(source, int):
        return "index"
    if source == "sim":
        return "sim"
    if "://" in source:
        return "url"
    if source.startswith("/dev/"):
        return "device"
    return "file"


@dataclass
class CameraFrame:
    """One image from the camera.

    index           frame number from the start of the stream (counting dropped frames: the index the
                    frame would have at the nominal rate)
    t_s             time on the bench's clock (live) or the file's time line + ``t0_s`` (file), s
    image           (H, W, 3) uint8 BGR or (H, W) uint8
    dropped_before  frames lost just before this one
    flags           "dropped", "after_gap" (first frame after the camera came back)
    """

    index: int
    t_s: float
    image: np.ndarray
    dropped_before: int = 0
    flags: tuple[str, ...] = ()


class Camera:
    """One camera (or video file) read frame by frame; see the module docstring.

    source     index, device path, URL, file path, or "sim" (then ``capture`` is the simulated camera)
    clock      the bench's clock (``now()``); live frames are stamped with it
    width, height, fps, exposure   requested settings; a live camera may keep its own (``identity()``
               reports what it took). Ignored for files. ``exposure`` is in the driver's units
               (V4L2: 100 µs steps; a manual exposure also turns auto-exposure off)
    capture    an object with VideoCapture's read/grab/retrieve/get/set/isOpened/release (tests, sim)
    t0_s       added to a file's times (the quench's time in the file, negated)
    """

    def __init__(self, source, clock=None, *, width: int | None = None, height: int | None = None,
                 fps: float | None = None, exposure: float | None = None, capture=None,
                 t0_s: float = 0.0, name: str = "camera"):
        self.name = name
        self.source = parse_source(source)
        self.kind = source_kind(self.source)
        self.clock = clock
        for key, v in (("width", width), ("height", height)):
            if v is not None and (not isinstance(v, (int, np.integer)) or not 16 <= v <= 16384):
                raise SetpointError(name, f"{key}={v!r}: allowed an integer number of pixels, 16..16384")
        if fps is not None and (not isinstance(fps, (int, float)) or not 0 < fps <= 1000):
            raise SetpointError(name, f"fps={fps!r}: allowed 0 < fps <= 1000 frames/s")
        self.requested = {"width": width, "height": height, "fps": fps, "exposure": exposure}
        self.t0_s = float(t0_s)
        self.dropped = 0
        self.bad_frames = 0
        self.count = 0
        self.gaps: list[tuple[float, float | None]] = []
        self._size: tuple[int, int] | None = None
        self._t_prev: float | None = None
        self._index = -1
        self._after_gap = False
        self.error: str | None = None
        self.last_flag: str | None = None  # why the last refused frame was refused
        self._cap = capture
        self._open()

    # -- opening ------------------------------------------------------------------------------------

    def _open(self) -> None:
        if self._cap is None:
            if self.kind == "sim":
                raise SetpointError(self.name, "source 'sim' needs the simulated camera as capture= "
                                               "(drivers.sim_camera.SimCapture)")
            if self.kind == "file":
                p = Path(self.source)
                if not p.is_file():
                    raise InstrumentError(self.name, f"{self.source}: no such video file")
            self._cap = cv2.VideoCapture(self.source)
        if not self._cap.isOpened():
            what = {"index": "no camera at index", "device": "cannot open the camera device",
                    "url": "cannot open the stream", "file": "not a video OpenCV can read:"}[self.kind]
            raise InstrumentError(self.name, f"{what} {self.source}")
        if self.kind in ("index", "device", "url"):
            self._apply_settings()
        if self.kind == "file":
            ok = self._cap.grab()
            if not ok:
                raise InstrumentError(self.name, f"{self.source}: not a video OpenCV can read "
                                                 "(no frame could be decoded)")
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
        fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        if not (fps > 0 and math.isfinite(fps)):
            fps = 0.0
        if self.kind == "file" and self.requested["fps"]:
            fps = float(self.requested["fps"])  # the operator knows better than the container
        self.fps = fps or float(self.requested["fps"] or 30.0)

    def _apply_settings(self) -> None:
        cap, r = self._cap, self.requested
        if r["width"]:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, r["width"])
        if r["height"]:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, r["height"])
        if r["fps"]:
            cap.set(cv2.CAP_PROP_FPS, r["fps"])
        if r["exposure"] is not None:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2: 1 = manual
            cap.set(cv2.CAP_PROP_EXPOSURE, r["exposure"])

    def identity(self) -> dict:
        cap = self._cap
        got = {}
        if cap is not None and cap.isOpened():
            got = {"width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0),
                   "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0),
                   "fps": float(self.fps)}
            exp = cap.get(cv2.CAP_PROP_EXPOSURE)
            if exp:
                got["exposure"] = float(exp)
        d = {"model": getattr(cap, "model", "OpenCV VideoCapture"), "source": str(self.source),
             "kind": self.kind, "connected": bool(cap is not None and cap.isOpened() and self.error is None),
             "requested": {k: v for k, v in self.requested.items() if v is not None}, "settings": got,
             "frames": self.count, "dropped": self.dropped, "bad_frames": self.bad_frames,
             "gaps": len(self.gaps)}
        if self.error:
            d["error"] = self.error
        return d

    # -- reading ------------------------------------------------------------------------------------

    def _now(self) -> float:
        return self.clock.now() if self.clock is not None else time.monotonic()

    def read(self) -> CameraFrame | None:
        """The next good frame, or None at the end of a file or when a live camera gives nothing
        (then :attr:`error` says why; :class:`CameraStream` reconnects)."""
        while True:
            ok = self._cap.grab()
            t_live = self._now()
            if not ok:
                if self.kind != "file":
                    self.error = f"{self.source}: the camera gave no frame (unplugged or stalled)"
                return None
            ok, image = self._cap.retrieve()
            if not ok or image is None:
                if self.kind == "file":
                    return None
                self.error = f"{self.source}: a frame could not be decoded"
                return None
            self.error = None
            t = self.t0_s + (self.count + self.bad_frames) / self.fps if self.kind == "file" else t_live
            frame = self._accept(image, t)
            if frame is not None:
                return frame

    def _accept(self, image: np.ndarray, t: float) -> CameraFrame | None:
        size = (image.shape[1], image.shape[0])
        if self._size is None:
            self._size = size
        elif size != self._size:
            self.bad_frames += 1
            self.last_flag = (f"wrong_size {size[0]}×{size[1]} (the stream's frames are "
                              f"{self._size[0]}×{self._size[1]})")
            return None
        if self._t_prev is not None and t <= self._t_prev:
            self.bad_frames += 1
            self.last_flag = f"out_of_order t={t:.4f} s after t={self._t_prev:.4f} s"
            return None
        lost, flags = 0, []
        if self._t_prev is not None and self.kind != "file":
            gap = t - self._t_prev
            if gap > DROP_FACTOR / self.fps:
                lost = max(1, int(round(gap * self.fps)) - 1)
                self.dropped += lost
                flags.append("dropped")
        if self._after_gap:
            flags.append("after_gap")
            self._after_gap = False
        self._index += 1 + lost
        self._t_prev = t
        self.count += 1
        return CameraFrame(self._index, t, image, lost, tuple(flags))

    def reconnect(self) -> bool:
        """Try to open a live camera again after it stopped giving frames; True when it is back."""
        if self.kind == "file":
            return False
        try:
            self._cap.release()
        except Exception:  # noqa: BLE001 - a dead device may fail to release
            pass
        if self.kind != "sim":
            self._cap = cv2.VideoCapture(self.source)
        elif hasattr(self._cap, "reopen"):
            self._cap.reopen()
        if not self._cap.isOpened():
            return False
        self._apply_settings()
        self._after_gap = True
        return True

    def close(self) -> None:
        if self._cap is not None:
            try:
                self._cap.release()
            except Exception:  # noqa: BLE001
                pass


class VideoRecorder:
    """Writes frames to a compressed video (``.mp4``/``.mkv``: MPEG-4 part 2, ``.avi``: MJPEG) and their
    bench times to ``<path>.times.csv`` (index, t_s, dropped_before, flags), so a recording lines up
    with Γ(t) even where frames were lost."""

    def __init__(self, path: str | os.PathLike, fps: float, size: tuple[int, int], name: str = "camera"):
        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in CODECS:
            raise SetpointError(name, f"{self.path.name}: allowed video suffixes {', '.join(CODECS)}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.size = (int(size[0]), int(size[1]))
        self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*CODECS[suffix]), float(fps),
                                       self.size)
        if not self._writer.isOpened():
            raise InstrumentError(name, f"cannot write {self.path} with codec {CODECS[suffix]}")
        self.times_path = self.path.with_name(self.path.name + ".times.csv")
        self._times = open(self.times_path, "w", newline="")
        self._csv = csv.writer(self._times)
        self._csv.writerow(["index", "t_s", "dropped_before", "flags"])
        self.count = 0

    def write(self, frame: CameraFrame) -> None:
        img = frame.image
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        if (img.shape[1], img.shape[0]) != self.size:
            raise SetpointError("camera", f"frame {frame.index} is {img.shape[1]}×{img.shape[0]}, the "
                                          f"recording {self.size[0]}×{self.size[1]}")
        self._writer.write(img)
        self._csv.writerow([frame.index, f"{frame.t_s:.6f}", frame.dropped_before, " ".join(frame.flags)])
        self.count += 1

    def close(self) -> None:
        self._writer.release()
        self._times.close()


def read_times(path: str | os.PathLike) -> np.ndarray:
    """The bench times (s) of a recording's frames from its ``.times.csv``."""
    p = Path(path)
    if p.suffix != ".csv":
        p = p.with_name(p.name + ".times.csv")
    with open(p, newline="") as fh:
        return np.array([float(r["t_s"]) for r in csv.DictReader(fh)])


@dataclass
class CameraStream:
    """Reads a live camera in a thread: each good frame goes to ``on_frame`` and the recorder.

    When the camera stops giving frames the stream records a gap (``on_gap(t_start, None)``), retries
    every ``reconnect_s`` and, once frames come back, closes the gap (``on_gap(t_start, t_end)``); the
    bench's Γ logging is not touched. A file ends the stream at its last frame."""

    camera: Camera
    on_frame: Callable[[CameraFrame], None] | None = None
    recorder: VideoRecorder | None = None
    on_gap: Callable[[float, float | None], None] | None = None
    reconnect_s: float = 0.5
    _stop: threading.Event = field(default_factory=threading.Event, init=False)
    _thread: threading.Thread | None = field(default=None, init=False)
    error: str | None = field(default=None, init=False)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name=f"{self.camera.name}-stream", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        cam = self.camera
        gap_start = None
        try:
            while not self._stop.is_set():
                frame = cam.read()
                if frame is None:
                    if cam.kind == "file":
                        return
                    if gap_start is None:
                        gap_start = cam._now()
                        cam.gaps.append((gap_start, None))
                        if self.on_gap:
                            self.on_gap(gap_start, None)
                    self._stop.wait(self.reconnect_s / max(getattr(cam.clock, "speed", 1.0), 1.0))
                    cam.reconnect()
                    continue
                if gap_start is not None:
                    cam.gaps[-1] = (gap_start, frame.t_s)
                    if self.on_gap:
                        self.on_gap(gap_start, frame.t_s)
                    gap_start = None
                if self.recorder is not None:
                    self.recorder.write(frame)
                if self.on_frame is not None:
                    self.on_frame(frame)
        except Exception as exc:  # noqa: BLE001 - kept for the run to report; the bench goes on
            self.error = f"{type(exc).__name__}: {exc}"

    def stop(self, wait_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(wait_s)
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()


__all__ = ["Camera", "CameraFrame", "CameraStream", "VideoRecorder", "parse_source", "read_times",
           "source_kind"]
