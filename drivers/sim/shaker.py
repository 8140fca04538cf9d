"""The loudspeaker under the container as a driven, damped oscillator.

    z'' + (ω₀/Q) z' + ω₀² z = K u(t)

z is the plate displacement (m), u the amplifier input (V, the connected generator's sine, or 0 while
the relay contacts are open), K the amplifier + speaker gain (m s⁻² V⁻¹). The steady response to
u = U sin(ωt) has acceleration amplitude K U ω² / |ω₀² − ω² + iωω₀/Q|, so Γ = that / g depends on
frequency at a fixed generator setting, which is how the study's frequency change raises Γ.

The drive is piecewise sinusoidal; in each piece the motion is solved exactly (steady sine plus the
under-damped homogeneous solution) with z and z' continuous at every change, so a relay switch gives
the transient a real cone has (decay time 2Q/ω₀ ≈ 13 ms for the defaults).

Defaults (:func:`default_params`): resonance f₀ = 80 Hz, Q and K solved so that a generator at
1.0 Vpp gives Γ = 1.68 at 125 Hz and Γ = 3.36 at 78 Hz — the study's bench, where both generators sit at
the same setting and only the frequency differs.
"""

from __future__ import annotations

import bisect
import cmath
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import brentq

from drivers.protocol import G

DEFAULT_VPP = 1.0
"""Generator setting, volts peak-to-peak, at which the default bench gives the study's Γ values."""


@dataclass(frozen=True)
class ShakerParams:
    """Oscillator parameters: resonance ``f0_hz`` (Hz), quality factor ``q``, gain ``k`` (m s⁻² per V of
    sine amplitude, i.e. half the peak-to-peak setting)."""

    f0_hz: float
    q: float
    k: float

    @property
    def omega0(self) -> float:
        return 2.0 * math.pi * self.f0_hz

    def response(self, f_hz: float) -> complex:
        """Displacement per volt of drive at f_hz, m/V (complex: amplitude and phase)."""
        w = 2.0 * math.pi * f_hz
        return self.k / complex(self.omega0**2 - w * w, w * self.omega0 / self.q)

    def gamma_per_vpp(self, f_hz: float) -> float:
        """Steady Γ per volt peak-to-peak of generator setting at f_hz."""
        w = 2.0 * math.pi * f_hz
        return abs(self.response(f_hz)) * 0.5 * w * w / G


@lru_cache(maxsize=1)
def default_params() -> ShakerParams:
    """The study's bench: f₀ = 80 Hz; Q, K such that 1.0 Vpp gives Γ(125 Hz) = 1.68, Γ(78 Hz) = 3.36."""
    f0 = 80.0

    def ratio(q: float) -> float:
        p = ShakerParams(f0, q, 1.0)
        return p.gamma_per_vpp(78.0) / p.gamma_per_vpp(125.0) - 3.36 / 1.68

    q = brentq(ratio, 1.0, 10.0, xtol=1e-12)
    k = 1.68 / (ShakerParams(f0, q, 1.0).gamma_per_vpp(125.0) * DEFAULT_VPP)
    return ShakerParams(f0, q, k)


class Shaker:
    """The plate's motion under a piecewise sinusoidal drive.

    ``set_drive(t, amplitude_v, f_hz, phase)`` starts a new piece at time t (s): from t on the drive is
    amplitude_v · sin(2π f (t' − t) + phase). Pieces must come in time order; a piece set at or before
    a later-starting one replaces it (a relay command cancels the bounce it had scheduled).
    """

    def __init__(self, params: ShakerParams | None = None):
        self.params = params or default_params()
        p = self.params
        self._alpha = p.omega0 / (2.0 * p.q)
        self._wd = p.omega0 * math.sqrt(1.0 - 1.0 / (4.0 * p.q * p.q))
        # pieces: (t_start, U, ω, φ, c1, c2, zp0 complex amplitude H·U·e^{iφ})
        self._starts: list[float] = [-math.inf]
        self._pieces: list[tuple] = [(-math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0j)]

    def set_drive(self, t: float, amplitude_v: float, f_hz: float, phase: float) -> None:
        i = bisect.bisect_left(self._starts, t)
        del self._starts[max(i, 1) :]
        del self._pieces[max(i, 1) :]
        z0, v0 = self._state_scalar(t)
        w = 2.0 * math.pi * f_hz
        h = self.params.response(f_hz) if amplitude_v else 0j
        zc = h * amplitude_v * cmath.exp(1j * phase)  # particular solution: Im(zc e^{iωs})
        zp0, vp0 = zc.imag, (1j * w * zc).imag
        c1 = z0 - zp0
        c2 = (v0 - vp0 + self._alpha * c1) / self._wd
        self._starts.append(t)
        self._pieces.append((t, amplitude_v, w, phase, c1, c2, zc))

    def _state_scalar(self, t: float) -> tuple[float, float]:
        z, v, _ = self.state(t)
        return z, v

    def state(self, t):
        """Plate (z [m], v [m/s], a [m/s²]) at time(s) t [s, bench clock]; the same call as
        :meth:`drivers.protocol.PlateMotion.state` (scalars in, floats out), so the motion the
        simulated bench produces can stand where the commanded motion does."""
        t_in = np.asarray(t, dtype=np.float64)
        z, v, a = self._state(np.atleast_1d(t_in).ravel())
        if t_in.ndim == 0:
            return float(z[0]), float(v[0]), float(a[0])
        return z.reshape(t_in.shape), v.reshape(t_in.shape), a.reshape(t_in.shape)

    def _state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        z = np.zeros_like(t)
        v = np.zeros_like(t)
        a = np.zeros_like(t)
        idx = np.searchsorted(np.asarray(self._starts), t, side="right") - 1
        p = self.params
        for i in np.unique(idx):
            if i == 0:
                continue  # at rest before the first drive
            t0, u, w, phi, c1, c2, zc = self._pieces[i]
            m = idx == i
            s = t[m] - t0
            e = np.exp(-self._alpha * s)
            cs, sn = np.cos(self._wd * s), np.sin(self._wd * s)
            ph = np.exp(1j * w * s)
            zi = (zc * ph).imag + e * (c1 * cs + c2 * sn)
            vi = (1j * w * zc * ph).imag + e * (
                (-self._alpha * c1 + self._wd * c2) * cs + (-self._alpha * c2 - self._wd * c1) * sn
            )
            drive = u * np.sin(w * s + phi)
            z[m], v[m] = zi, vi
            a[m] = p.k * drive - (p.omega0 / p.q) * vi - p.omega0**2 * zi
        return z, v, a
