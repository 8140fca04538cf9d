"""The live Γ(t) of the bench: the accelerometer stream cut into windows of whole periods.

    mon = GammaMonitor(accel, window_s=0.1, on_window=print)
    mon.set_frequency(125.0, t_from=clock.now())   # the frequency now driving the plate
    mon.poll()                                     # read what arrived, emit finished windows

A window spans a whole number of periods (≈ ``window_s``, at least 2) of the frequency commanded at
its start and ends early at the next frequency change, so no window straddles a switch. Each
finished window gives a :class:`WindowGamma` (absolute bench time of its centre, the estimate).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.adxl345 import MARK_GAP, MARK_OVERFLOW, Adxl345
from drivers.gamma import GammaEstimate, estimate_gamma


@dataclass(frozen=True)
class WindowGamma:
    t_start: float
    t_end: float
    estimate: GammaEstimate

    @property
    def t_mid(self) -> float:
        return 0.5 * (self.t_start + self.t_end)


class GammaMonitor:
    def __init__(
        self,
        accel: Adxl345,
        window_s: float = 0.1,
        on_window: Callable[[WindowGamma], None] | None = None,
        refine_f: float = 0.05,
        f_tolerance: float = 0.01,
    ):
        if not window_s > 0:
            raise ValueError(f"window_s={window_s}: must be > 0 s")
        self.accel, self.window_s, self.on_window = accel, window_s, on_window
        # the frequency is fitted too, from the commanded one: a data rate or generator slightly off
        # nominal then costs nothing, and one off by more than f_tolerance is flagged f_mismatch
        self.refine_f, self.f_tolerance = refine_f, f_tolerance
        self._changes: list[tuple[float, float]] = []  # (t_from, f_hz), in time order
        self._t: list[np.ndarray] = []
        self._z: list[np.ndarray] = []
        self._m: list[np.ndarray] = []
        self._ws: float | None = None  # start of the window being filled
        self.windows: list[WindowGamma] = []
        self.last_t = -math.inf
        self.last_samples: tuple[np.ndarray, np.ndarray] | None = None  # (t, z) of the last window

    def set_frequency(self, f_hz: float, t_from: float) -> None:
        """From bench time ``t_from`` on, the plate is driven at ``f_hz``."""
        if self._changes and t_from < self._changes[-1][0]:
            raise ValueError("frequency changes must come in time order")
        self._changes.append((t_from, f_hz))

    def diagnose(self) -> str:
        """What the plate does in the last window, frequency not assumed (for error messages)."""
        if self.last_samples is None or len(self.last_samples[0]) < 16:
            return "no recent samples"
        t, z = self.last_samples
        e = estimate_gamma(t, z, None, odr_hz=self.accel.odr_hz, clip_g=self.accel.clip_g)
        if e.gamma is None:
            return f"no clear sine in the last window ({', '.join(e.flags)})"
        return f"the plate shakes at {e.f_hz:.1f} Hz with Γ = {e.gamma:.3f}"

    def _f_at(self, t: float) -> tuple[float | None, float]:
        """(frequency at t, time of the next change after t or +inf)."""
        starts = [c[0] for c in self._changes]
        i = bisect.bisect_right(starts, t) - 1
        f = self._changes[i][1] if i >= 0 else None
        nxt = starts[i + 1] if i + 1 < len(starts) else math.inf
        return f, nxt

    def poll(self) -> list[WindowGamma]:
        """Read the stream once; the windows it finished."""
        block = self.accel.read_block()
        if len(block.t):
            self._t.append(block.t)
            self._z.append(block.g[:, 2])
            self._m.append(block.marks)
            self.last_t = float(block.t[-1])
        return self._cut()

    def _cut(self) -> list[WindowGamma]:
        if not self._t or not self._changes:
            return []
        t = np.concatenate(self._t)
        z = np.concatenate(self._z)
        m = np.concatenate(self._m)
        done = []
        if self._ws is None:
            self._ws = max(self._changes[0][0], t[0] - 0.5 / self.accel.odr_hz)
        while True:
            f, nxt = self._f_at(self._ws)
            if f is None:  # samples before any frequency is known are not windowed
                self._ws = self._changes[0][0]
                continue
            periods = max(2, round(self.window_s * f))
            we = min(self._ws + periods / f, nxt)
            if nxt - we < 2.0 / f:
                we = nxt  # a known change close ahead: take the rest rather than leave a stub window
            if t[-1] < we:
                break
            sel = slice(*np.searchsorted(t, [self._ws, we]))  # t is increasing: no full scans
            est = estimate_gamma(
                t[sel],
                z[sel],
                f,
                odr_hz=self.accel.odr_hz,
                clip_g=self.accel.clip_g,
                gap=bool(np.any(m[sel] & MARK_GAP)) or None,
                overflow=bool(np.any(m[sel] & MARK_OVERFLOW)),
                refine_f=self.refine_f,
                f_tolerance=self.f_tolerance,
            )
            self.last_samples = (t[sel], z[sel])
            w = WindowGamma(self._ws, we, est)
            self.windows.append(w)
            done.append(w)
            if self.on_window:
                self.on_window(w)
            self._ws = we
        keep = slice(np.searchsorted(t, self._ws), None)
        self._t, self._z, self._m = [t[keep]], [z[keep]], [m[keep]]
        return done
