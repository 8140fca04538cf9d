"""Γ from accelerometer samples: a least-squares sine fit over a window of whole periods.

The vertical acceleration a(t) (in g, gravity included) is fitted by c + A cos ωt + B sin ωt, so the
acceleration amplitude in g *is* Γ = √(A² + B²). At a known frequency the fit is linear; otherwise
ω is estimated too (FFT peak, then the least-squares optimum) and fitted jointly. The uncertainty is
the least-squares covariance scaled by the residual variance (noise, quantisation and any misfit —
a transient after a switch — all widen it), propagated to Γ.

A window that cannot give a trustworthy Γ says so: ``gamma`` is None and ``flags`` say why.

    ``clipped``          a sample reached the range limit: the peaks are cut, Γ would be low
    ``aliasing``         f ≥ ``alias_fraction`` × ODR/2: too close to the Nyquist limit (the
                         sensor's output filter attenuates there), Γ would be low
    ``too_few_samples``  fewer than ``min_samples`` samples or ``min_periods`` periods
    ``gap``              samples missing inside the window (seq jump / time gap > 1.5 sample periods);
                         flagged, and Γ is still given when enough samples remain
    ``overflow``         the sensor FIFO overflowed in the window (flagged like a gap)
    ``f_mismatch``       (with ``refine_f``) the fitted frequency is off the commanded one

Units: t in s, a in g, f in Hz; Γ dimensionless.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

FLAGS_UNTRUSTWORTHY = ("clipped", "aliasing", "too_few_samples")
ALL_FLAGS = ("gap", "overflow", "clipped", "aliasing", "too_few_samples", "f_mismatch")
"""Every flag a GammaEstimate (and so a GammaSample) can carry."""


@dataclass(frozen=True)
class GammaEstimate:
    """Γ (None when untrustworthy) ± sigma, frequency (Hz, given or estimated) ± f_sigma (0 when
    given), mean acceleration offset (g), number of samples and flags."""

    gamma: float | None
    sigma: float | None
    f_hz: float | None
    f_sigma: float | None
    offset_g: float | None
    n: int
    flags: tuple[str, ...]


def _design(t: np.ndarray, w: float) -> np.ndarray:
    return np.stack([np.ones_like(t), np.cos(w * t), np.sin(w * t)], axis=1)


def _lsq(t, a, w):
    x = _design(t, w)
    try:  # normal equations: 3 × 3, well conditioned over ≥ 2 periods of centred times
        coef = np.linalg.solve(x.T @ x, x.T @ a)
    except np.linalg.LinAlgError:
        coef, *_ = np.linalg.lstsq(x, a, rcond=None)
    resid = a - x @ coef
    return coef, float(resid @ resid), x


def estimate_gamma(
    t,
    a_g,
    f_hz: float | None = None,
    *,
    odr_hz: float,
    clip_g: tuple[float, float] | None = None,
    lsb_g: float = 0.0039,
    gap: bool | None = None,
    overflow: bool = False,
    min_samples: int = 16,
    min_periods: float = 2.0,
    alias_fraction: float = 0.8,
    refine_f: float = 0.0,
    f_tolerance: float = 0.01,
) -> GammaEstimate:
    """Estimate Γ from samples at times ``t`` (s) of vertical acceleration ``a_g`` (g).

    ``odr_hz``: the data rate (for the aliasing and gap checks). ``clip_g``: (low, high) readable
    limits in g; a sample within half an LSB of either marks the window ``clipped``. ``gap``: whether
    the caller knows samples are missing (None: judge from the times). ``f_hz`` None: estimate f.
    ``refine_f`` > 0: start from ``f_hz`` but fit the frequency too, within f_hz × (1 ± refine_f);
    a fitted frequency more than ``f_tolerance`` (relative) off ``f_hz``, or none found, is flagged
    ``f_mismatch`` (a generator off its setting, the accelerometer's data rate off nominal, or the
    wrong generator connected).
    """
    t = np.asarray(t, dtype=np.float64)
    a = np.asarray(a_g, dtype=np.float64)
    if t.shape != a.shape or t.ndim != 1:
        raise ValueError(f"t and a_g must be 1-d arrays of equal length, got {t.shape} and {a.shape}")
    if not odr_hz > 0:
        raise ValueError(f"odr_hz={odr_hz}: must be > 0")
    if f_hz is not None and not f_hz > 0:
        raise ValueError(f"f_hz={f_hz}: must be > 0 Hz (or None to estimate it)")
    n = len(t)
    flags = []
    if gap is None:
        gap = n > 1 and bool(np.max(np.diff(t)) > 1.5 / odr_hz)
    if gap:
        flags.append("gap")
    if overflow:
        flags.append("overflow")
    if (
        clip_g is not None
        and n
        and (a.max() >= clip_g[1] - 0.5 * lsb_g or a.min() <= clip_g[0] + 0.5 * lsb_g)
    ):
        flags.append("clipped")
    if f_hz is not None and f_hz >= alias_fraction * odr_hz / 2:
        flags.append("aliasing")
    span = (t[-1] - t[0] + 1.0 / odr_hz) if n else 0.0
    if n < min_samples or (f_hz is not None and span * f_hz < min_periods - 1e-9):
        flags.append("too_few_samples")
    if any(f in FLAGS_UNTRUSTWORTHY for f in flags):
        return GammaEstimate(None, None, f_hz, None, None, n, tuple(flags))

    tc = t - t.mean()  # centred times keep the frequency fit well conditioned
    if f_hz is None:
        f_est = _estimate_frequency(tc, a, odr_hz)
        if f_est is None or f_est >= alias_fraction * odr_hz / 2 or span * f_est < min_periods:
            flags.append("aliasing" if f_est and f_est >= alias_fraction * odr_hz / 2 else "too_few_samples")
            return GammaEstimate(None, None, f_est, None, None, n, tuple(flags))
        w = 2 * math.pi * f_est
    else:
        w = 2 * math.pi * f_hz
    fitted_f = f_hz is None
    if f_hz is not None and refine_f > 0:
        w_ref = _refine_omega(tc, a, w, refine_f)
        if w_ref is None:
            flags.append("f_mismatch")  # no sine near the commanded frequency: Γ there is given
        else:
            fitted_f = True
            w = w_ref
            if abs(w / (2 * math.pi * f_hz) - 1.0) > f_tolerance:
                flags.append("f_mismatch")
    coef, rss, x = _lsq(tc, a, w)
    c, p, q = coef
    gamma = math.hypot(p, q)
    dof = n - (4 if fitted_f else 3)
    s2 = rss / max(dof, 1)
    if fitted_f:
        # Jacobian of the model with respect to (c, A, B, ω) at the optimum
        dw = (-p * np.sin(w * tc) + q * np.cos(w * tc)) * tc
        jac = np.column_stack([x, dw])
    else:
        jac = x
    cov = s2 * np.linalg.pinv(jac.T @ jac)
    if gamma > 0:
        grad = np.array([p / gamma, q / gamma])
        var = float(grad @ cov[1:3, 1:3] @ grad)
    else:
        var = float(cov[1, 1])
    f_sigma = math.sqrt(max(cov[3, 3], 0.0)) / (2 * math.pi) if fitted_f else 0.0
    return GammaEstimate(
        gamma, math.sqrt(max(var, 0.0)), w / (2 * math.pi), f_sigma, float(c), n, tuple(flags)
    )


def _refine_omega(tc: np.ndarray, a: np.ndarray, w0: float, max_rel: float) -> float | None:
    """Gauss-Newton on (c, A, B, ω) from the commanded ω0; None if ω leaves ω0 (1 ± max_rel)."""
    (c, p, q), _, _ = _lsq(tc, a, w0)
    w = w0
    ones = np.ones_like(tc)
    for _ in range(8):
        sn, cs = np.sin(w * tc), np.cos(w * tc)
        r = a - (c + p * cs + q * sn)
        jac = np.column_stack([ones, cs, sn, (q * cs - p * sn) * tc])
        try:
            d = np.linalg.solve(jac.T @ jac, jac.T @ r)  # 4 × 4 normal equations: cheap per window
        except np.linalg.LinAlgError:
            return None
        c, p, q, w = c + d[0], p + d[1], q + d[2], w + d[3]
        if not abs(w / w0 - 1.0) <= max_rel:
            return None
        if abs(d[3]) < 1e-9 * w0:
            break
    return w


def _estimate_frequency(tc: np.ndarray, a: np.ndarray, odr_hz: float) -> float | None:
    n = len(a)
    # the FFT needs a regular grid: resample onto one (gaps are rare and short)
    grid = np.linspace(tc[0], tc[-1], n)
    ag = np.interp(grid, tc, a) - a.mean()
    nfft = 1 << int(math.ceil(math.log2(n * 8)))
    spec = np.abs(np.fft.rfft(ag * np.hanning(n), nfft))
    dt = (tc[-1] - tc[0]) / (n - 1) if n > 1 else 1.0 / odr_hz
    freqs = np.fft.rfftfreq(nfft, dt)
    k = int(np.argmax(spec[1:])) + 1
    if spec[k] <= 0:
        return None
    f0 = freqs[k]
    bin_hz = 1.0 / (n * dt)
    res = minimize_scalar(
        lambda f: _lsq(tc, a, 2 * math.pi * f)[1],
        bounds=(max(f0 - bin_hz, 1e-6), f0 + bin_hz),
        method="bounded",
        options={"xatol": 1e-6 * f0},
    )
    return float(res.x)
