"""The quench protocol and the plate motion it commands: the one interface bench and twin share.

A protocol is a list of segments (Γ, f, duration). Time is measured from the quench: the segments
before ``quench_index`` are the preparation and lie at negative times, the quench is t = 0.

The plate follows z(t) = A_i sin(ω_i s + φ_i) + e^{-s/τ} (c1_i + c2_i s) in segment i, where
s = t - t_i is the time since the segment started, A_i = Γ_i g / ω_i² and ω_i = 2π f_i. The
critically damped transient (time constant τ, the shaker's settling time) is what a real cone does
at a switch: its displacement and velocity cannot jump. c1_i and c2_i are chosen so that z and ż are
continuous at every switch; the sine's phase also continues (φ_i is the previous sine's phase at the
switch). The first segment starts from rest (z = ż = 0). The acceleration may jump at a switch.

Units: SI throughout (s, Hz, m, m/s, m/s²); Γ is dimensionless.

Both the bench simulator and the twin evaluate the motion through :func:`plate_state`, a numba
kernel over the array from :meth:`PlateMotion.table`, so a twin step costs a few flops for the floor.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numba
import numpy as np

G = 9.80665
"""Standard gravity, m/s²: Γ = A ω² / G."""

DEFAULT_SETTLE_S = 5e-3
"""Shaker settling time constant τ, s (a cone of resonance ~100 Hz and quality factor ~1.5)."""


class ProtocolError(ValueError):
    """A protocol that cannot be executed; the message says which value and what is allowed."""


@dataclass(frozen=True)
class Segment:
    """Steady shaking at strength ``gamma`` (dimensionless) and frequency ``f_hz`` (Hz) for
    ``duration_s`` seconds."""

    gamma: float
    f_hz: float
    duration_s: float

    def __post_init__(self) -> None:
        for name, value in (("gamma", self.gamma), ("f_hz", self.f_hz), ("duration_s", self.duration_s)):
            if not isinstance(value, (int, float)) or math.isnan(value):
                raise ProtocolError(f"segment {name}={value!r}: must be a number")
        if self.gamma < 0:
            raise ProtocolError(f"segment gamma={self.gamma}: must be >= 0")
        if self.f_hz <= 0 or math.isinf(self.f_hz):
            raise ProtocolError(f"segment f_hz={self.f_hz}: must be a positive, finite frequency in Hz")
        if self.duration_s < 0 or math.isinf(self.duration_s):
            raise ProtocolError(f"segment duration_s={self.duration_s}: must be >= 0 s and finite")

    @property
    def omega(self) -> float:
        """Angular frequency, rad/s."""
        return 2.0 * math.pi * self.f_hz

    @property
    def amplitude_m(self) -> float:
        """Displacement amplitude A = Γ g / ω², m."""
        return self.gamma * G / self.omega**2


@dataclass(frozen=True)
class QuenchProtocol:
    """Segments of steady shaking; t = 0 is the start of segment ``quench_index`` (the quench)."""

    segments: tuple[Segment, ...]
    quench_index: int = 1
    settle_s: float = DEFAULT_SETTLE_S
    label: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if not self.segments:
            raise ProtocolError("a protocol needs at least one segment")
        object.__setattr__(self, "segments", tuple(self.segments))
        if not 0 <= self.quench_index <= len(self.segments):
            raise ProtocolError(
                f"quench_index={self.quench_index}: must be within 0..{len(self.segments)}")
        if not self.settle_s > 0:
            raise ProtocolError(f"settle_s={self.settle_s}: the shaker settling time must be > 0 s")

    @classmethod
    def quench(cls, gamma0: float, gamma_f: float, f0_hz: float = 125.0, f_hz: float = 78.0,
               prep_s: float = 5.0, duration_s: float = 120.0,
               settle_s: float = DEFAULT_SETTLE_S) -> QuenchProtocol:
        """The study's protocol: prepare at Γ₀ (f0_hz) for prep_s, then quench to Γ_f (f_hz) for
        duration_s. With prep_s = 0 the run starts at Γ_f (the study's simulations, f = 60 Hz)."""
        if prep_s > 0:
            segs = (Segment(gamma0, f0_hz, prep_s), Segment(gamma_f, f_hz, duration_s))
            return cls(segs, quench_index=1, settle_s=settle_s)
        return cls((Segment(gamma_f, f_hz, duration_s),), quench_index=0, settle_s=settle_s)

    @property
    def t_start(self) -> float:
        """Time of the protocol's start relative to the quench, s (≤ 0). A float also without segments before
        the quench: the engine passes it to its kernels, which an int would compile a second time."""
        return -float(sum(s.duration_s for s in self.segments[: self.quench_index]))

    @property
    def t_end(self) -> float:
        """Time of the protocol's end relative to the quench, s."""
        return sum(s.duration_s for s in self.segments[self.quench_index:])

    @property
    def gamma0(self) -> float:
        return self.segments[0].gamma

    @property
    def gamma_f(self) -> float:
        return self.segments[min(self.quench_index, len(self.segments) - 1)].gamma

    def segment_at(self, t: float) -> Segment:
        """The segment commanded at time t (s from the quench)."""
        edge = self.t_start
        for seg in self.segments:
            edge += seg.duration_s
            if t < edge:
                return seg
        return self.segments[-1]

    def plate(self) -> PlateMotion:
        return PlateMotion(self)

    def to_dict(self) -> dict:
        return {"segments": [asdict(s) for s in self.segments], "quench_index": self.quench_index,
                "settle_s": self.settle_s, "label": self.label}

    @classmethod
    def from_dict(cls, data: dict) -> QuenchProtocol:
        try:
            segs = tuple(Segment(float(s["gamma"]), float(s["f_hz"]), float(s["duration_s"]))
                         for s in data["segments"])
        except (KeyError, TypeError) as exc:
            raise ProtocolError(f"protocol segments need gamma, f_hz and duration_s: {exc}") from None
        return cls(segs, quench_index=int(data.get("quench_index", 1)),
                   settle_s=float(data.get("settle_s", DEFAULT_SETTLE_S)), label=data.get("label", ""))


# Columns of PlateMotion.table(); plate_state reads them by position.
TABLE_COLUMNS = ("t_start_s", "amplitude_m", "omega_rad_s", "phase_rad", "c1_m", "c2_m_s", "tau_s")


class PlateMotion:
    """The floor's displacement, velocity and acceleration commanded by a protocol.

    ``state(t)`` works on scalars and arrays (t in s from the quench; before the protocol starts the
    plate is at rest at z = 0). ``table()`` is the same motion as a float64 array for numba kernels.
    """

    def __init__(self, protocol: QuenchProtocol):
        self.protocol = protocol
        self._table = _build_table(protocol)

    def table(self) -> np.ndarray:
        return self._table

    def state(self, t):
        """(z [m], v [m/s], a [m/s²]) at time(s) t [s from the quench]."""
        t_arr = np.asarray(t, dtype=np.float64)
        out = plate_state_many(self._table, t_arr.ravel())
        z, v, a = (col.reshape(t_arr.shape) for col in out)
        if t_arr.ndim == 0:
            return float(z), float(v), float(a)
        return z, v, a

    def gamma(self, t) -> np.ndarray:
        """Commanded steady-state Γ at time(s) t (the transient after a switch is not included)."""
        t_arr = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return np.array([self.protocol.segment_at(x).gamma for x in t_arr])


def _build_table(protocol: QuenchProtocol) -> np.ndarray:
    tau = protocol.settle_s
    rows = []
    t_i = protocol.t_start
    z_prev = v_prev = 0.0
    phase_prev = 0.0
    for i, seg in enumerate(protocol.segments):
        amp, om = seg.amplitude_m, seg.omega
        phi = phase_prev if i > 0 else 0.0
        c1 = z_prev - amp * math.sin(phi)
        c2 = v_prev - amp * om * math.cos(phi) + c1 / tau
        row = np.array([t_i, amp, om, phi, c1, c2, tau])
        rows.append(row)
        # state at the end of this segment becomes the start of the next
        dur = seg.duration_s
        z_prev, v_prev, _ = _segment_state(row, dur)
        phase_prev = math.fmod(om * dur + phi, 2.0 * math.pi)
        t_i += dur
    return np.array(rows, dtype=np.float64)


@numba.njit(cache=True, inline="always")
def _segment_state(row, s):
    amp, om, phi, c1, c2, tau = row[1], row[2], row[3], row[4], row[5], row[6]
    arg = om * s + phi
    sn, cs = math.sin(arg), math.cos(arg)
    decay = math.exp(-s / tau) if s < 50.0 * tau else 0.0
    z = amp * sn + decay * (c1 + c2 * s)
    v = amp * om * cs + decay * (c2 - (c1 + c2 * s) / tau)
    a = -amp * om * om * sn + decay * ((c1 + c2 * s) / (tau * tau) - 2.0 * c2 / tau)
    return z, v, a


@numba.njit(cache=True)
def plate_state(table, t):
    """Plate (z [m], v [m/s], a [m/s²]) at time t [s from the quench], from ``PlateMotion.table()``."""
    if t < table[0, 0]:
        return 0.0, 0.0, 0.0
    i = table.shape[0] - 1
    while i > 0 and t < table[i, 0]:
        i -= 1
    return _segment_state(table[i], t - table[i, 0])


@numba.njit(cache=True)
def plate_state_many(table, ts):
    n = ts.shape[0]
    z = np.empty(n)
    v = np.empty(n)
    a = np.empty(n)
    for k in range(n):
        z[k], v[k], a[k] = plate_state(table, ts[k])
    return z, v, a
