"""The plate-only scene: the shaker's motion and Γ(t) under a protocol, with no cubes and no particle
engine.

    from twin.plate_only import plate_run
    res = plate_run(QuenchProtocol.quench(1.68, 3.5, prep_s=1.0, duration_s=2.0), sample_rate_hz=3200)
    res.t, res.accel, res.gamma            # s, m/s², dimensionless

A scene that asks only for the plate (Γ(t), the quench's transient, what the accelerometer would read)
needs nothing but drivers.protocol's plate motion: it costs microseconds per sample, where the
particle engine costs ~10⁵ steps per simulated second. ``gamma`` is the measured shaking strength per
plate period: (max a − min a) / 2g over the period that ends at each sample (NaN during the first
period), which is what the bench's Γ estimator reports from an ideal accelerometer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.protocol import G, QuenchProtocol


@dataclass
class PlateRun:
    t: np.ndarray
    """Sample times, s from the quench."""
    z: np.ndarray
    """Plate displacement, m."""
    accel: np.ndarray
    """Plate acceleration, m/s² (what an accelerometer on the container reads, gravity removed)."""
    gamma: np.ndarray
    """Γ over the last plate period ((max a − min a) / 2g), NaN where less than one period is known."""
    gamma_commanded: np.ndarray
    """The protocol's steady Γ at each sample."""


def plate_run(protocol: QuenchProtocol, sample_rate_hz: float = 3200.0) -> PlateRun:
    """Sample the plate motion of ``protocol`` from its start to its end at ``sample_rate_hz`` (Hz)."""
    if not isinstance(protocol, QuenchProtocol):
        raise TypeError(f"protocol: need a drivers.protocol.QuenchProtocol, got {type(protocol).__name__}")
    if not (math.isfinite(sample_rate_hz) and 10.0 <= sample_rate_hz <= 1e6):
        raise ValueError(f"sample_rate_hz={sample_rate_hz}: allowed 10..1e6 Hz")
    f_max = max(s.f_hz for s in protocol.segments)
    if sample_rate_hz < 4 * f_max:
        raise ValueError(f"sample_rate_hz={sample_rate_hz}: need at least 4 samples per period of the "
                         f"fastest segment ({f_max:g} Hz), i.e. ≥ {4 * f_max:g} Hz")
    n = int(math.floor((protocol.t_end - protocol.t_start) * sample_rate_hz)) + 1
    t = protocol.t_start + np.arange(n) / sample_rate_hz
    plate = protocol.plate()
    z, _, a = plate.state(t)
    commanded = np.array([s.gamma for s in protocol.segments])[
        np.minimum(np.searchsorted(protocol.t_start + np.cumsum([s.duration_s for s in protocol.segments]),
                                   t, side="right"), len(protocol.segments) - 1)]
    gamma = np.full(n, np.nan)
    # the window is one period of the segment commanded at each sample
    edges = protocol.t_start + np.cumsum([s.duration_s for s in protocol.segments])
    seg = np.minimum(np.searchsorted(edges, t, side="right"), len(protocol.segments) - 1)
    f_of = np.array([s.f_hz for s in protocol.segments])[seg]
    width = np.ceil(sample_rate_hz / f_of).astype(int)
    for w in np.unique(width):
        if w > n:
            continue
        win = np.lib.stride_tricks.sliding_window_view(a, w)  # win[j] = a[j : j + w]
        idx = np.where(width == w)[0]
        idx = idx[idx >= w - 1]
        gamma[idx] = (win[idx - w + 1].max(axis=1) - win[idx - w + 1].min(axis=1)) / (2.0 * G)
    return PlateRun(t, z, a, gamma, commanded)
