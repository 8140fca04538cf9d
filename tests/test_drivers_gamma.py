"""Γ estimator on synthetic signals of known Γ: error within its stated uncertainty; flags at their edges."""

import numpy as np
import pytest

from drivers.gamma import ALL_FLAGS, estimate_gamma

ODR = 3200.0
CLIP = (-2048 * 0.0039, 2047 * 0.0039)


def signal(gamma, f, phase, n=320, noise=0.017, t0=0.0, rng=None, quantise=True):
    rng = rng or np.random.default_rng(0)
    t = t0 + np.arange(n) / ODR
    a = 1.0 + gamma * np.sin(2 * np.pi * f * t + phase) + rng.normal(0.0, noise, n)
    if quantise:
        a = np.clip(np.round(a / 0.0039), -2048, 2047) * 0.0039
    return t, a


@pytest.mark.parametrize("known_f", [True, False])
def test_error_within_stated_uncertainty(known_f):
    rng = np.random.default_rng(42)
    z = []
    for _ in range(400):
        g, f, ph = rng.uniform(0.5, 4.5), rng.uniform(40.0, 200.0), rng.uniform(0, 2 * np.pi)
        noise = rng.uniform(0.005, 0.05)
        n = int(rng.integers(200, 800))
        t, a = signal(g, f, ph, n=n, noise=noise, t0=rng.uniform(0, 100), rng=rng)
        e = estimate_gamma(t, a, f if known_f else None, odr_hz=ODR, clip_g=CLIP)
        assert e.gamma is not None and e.flags == ()
        z.append((e.gamma - g) / e.sigma)
        if not known_f:
            assert abs(e.f_hz - f) < 5 * e.f_sigma
    z = np.array(z)
    # calibrated: about 68 % within 1 σ, essentially all within 4 σ, no bias
    assert 0.60 < np.mean(np.abs(z) < 1) < 0.76
    assert np.all(np.abs(z) < 4.5)
    assert abs(np.mean(z)) < 0.2


def test_uncertainty_scales_with_noise_and_window():
    t, a = signal(2.0, 125.0, 0.3, n=320, noise=0.017)
    s1 = estimate_gamma(t, a, 125.0, odr_hz=ODR).sigma
    t, a = signal(2.0, 125.0, 0.3, n=1280, noise=0.017)
    s4 = estimate_gamma(t, a, 125.0, odr_hz=ODR).sigma
    assert s1 / s4 == pytest.approx(2.0, rel=0.2)
    # theory for white noise σ_n over N samples: σ_Γ = σ_n √(2/N)
    assert s1 == pytest.approx(0.017 * np.sqrt(2 / 320), rel=0.15)


def test_clipping_flagged_at_the_edge():
    # z = 1 + Γ sin: the top reaches the +7.983 g limit at Γ = 6.983
    lim = CLIP[1]
    below = signal(lim - 1.0 - 0.01, 125.0, 0.0, n=640, noise=0.0)
    e = estimate_gamma(*below, 125.0, odr_hz=ODR, clip_g=CLIP)
    assert "clipped" not in e.flags and e.gamma is not None
    at = signal(lim - 1.0 + 0.003, 125.0, 0.0, n=640, noise=0.0)
    e = estimate_gamma(*at, 125.0, odr_hz=ODR, clip_g=CLIP)
    assert "clipped" in e.flags and e.gamma is None and e.sigma is None


def test_clipping_at_2g_range_already_at_gamma0():
    clip2 = (-512 * 0.0039, 511 * 0.0039)
    t = np.arange(640) / ODR
    a = np.clip(np.round((1 + 1.68 * np.sin(2 * np.pi * 125 * t)) / 0.0039), -512, 511) * 0.0039
    assert "clipped" in estimate_gamma(t, a, 125.0, odr_hz=ODR, clip_g=clip2).flags


def test_aliasing_flagged_at_the_edge():
    edge = 0.8 * ODR / 2  # 1280 Hz
    for f, flagged in ((edge * 0.999, False), (edge, True)):
        t, a = signal(1.0, f, 0.2, n=640, noise=0.01)
        e = estimate_gamma(t, a, f, odr_hz=ODR)
        assert ("aliasing" in e.flags) == flagged
        assert (e.gamma is None) == flagged


def test_gap_flagged_from_one_missing_sample():
    t, a = signal(1.68, 125.0, 0.0, n=320)
    e = estimate_gamma(t, a, 125.0, odr_hz=ODR)
    assert "gap" not in e.flags
    keep = np.ones(len(t), bool)
    keep[100] = False  # one sample lost
    e = estimate_gamma(t[keep], a[keep], 125.0, odr_hz=ODR)
    assert "gap" in e.flags and e.gamma == pytest.approx(1.68, abs=5 * e.sigma)
    # the caller's knowledge (sequence counter) overrides the time check
    assert "gap" in estimate_gamma(t, a, 125.0, odr_hz=ODR, gap=True).flags


def test_too_few_samples_or_periods_at_the_edge():
    f = 125.0
    n2 = int(np.ceil(2 * ODR / f))  # two whole periods: 52 samples at 125 Hz
    t, a = signal(1.68, f, 0.0, n=n2)
    assert "too_few_samples" not in estimate_gamma(t, a, f, odr_hz=ODR).flags
    e = estimate_gamma(t[:-1], a[:-1], f, odr_hz=ODR)
    assert "too_few_samples" in e.flags and e.gamma is None
    t, a = signal(1.68, 10.0, 0.0, n=15)
    assert "too_few_samples" in estimate_gamma(t, a, 10.0, odr_hz=ODR, min_periods=0.01).flags


def test_bad_input_is_refused_clearly():
    with pytest.raises(ValueError, match="equal length"):
        estimate_gamma(np.zeros(3), np.zeros(4), 10.0, odr_hz=ODR)
    with pytest.raises(ValueError, match="f_hz=-1"):
        estimate_gamma(np.zeros(3), np.zeros(3), -1.0, odr_hz=ODR)


def test_refined_frequency_absorbs_a_data_rate_error_and_flags_a_mismatch():
    rng = np.random.default_rng(7)
    t, a = signal(3.36, 78.0 * 1.005, 0.4, n=1280, noise=0.017, rng=rng)  # 0.5 % off the commanded 78 Hz
    fixed = estimate_gamma(t, a, 78.0, odr_hz=ODR)
    assert fixed.gamma < 3.36 - 0.05  # a fit at the wrong frequency reads low, beyond the tolerance
    e = estimate_gamma(t, a, 78.0, odr_hz=ODR, refine_f=0.05)
    assert abs(e.gamma - 3.36) < 4 * e.sigma and abs(e.f_hz - 78.39) < 4 * e.f_sigma
    assert "f_mismatch" not in e.flags
    t, a = signal(3.36, 78.0 * 1.02, 0.4, n=1280, noise=0.017, rng=rng)
    e = estimate_gamma(t, a, 78.0, odr_hz=ODR, refine_f=0.05)
    assert "f_mismatch" in e.flags and abs(e.gamma - 3.36) < 4 * e.sigma
    # nothing near the commanded frequency (the other generator connected): flagged, Γ at 78 Hz ≈ 0
    t, a = signal(1.68, 125.0, 0.4, n=1280, noise=0.017, rng=rng)
    e = estimate_gamma(t, a, 78.0, odr_hz=ODR, refine_f=0.05)
    assert "f_mismatch" in e.flags and e.gamma < 0.1


def test_refined_fit_uncertainty_is_calibrated():
    rng = np.random.default_rng(3)
    z = []
    for _ in range(300):
        g, f, ph = rng.uniform(0.5, 4.5), rng.uniform(60.0, 130.0), rng.uniform(0, 2 * np.pi)
        t, a = signal(g, f * rng.uniform(0.99, 1.01), ph, n=320, noise=0.017, t0=rng.uniform(0, 100), rng=rng)
        e = estimate_gamma(t, a, f, odr_hz=ODR, refine_f=0.05, f_tolerance=0.02)
        assert e.flags == ()
        z.append((e.gamma - g) / e.sigma)
    assert 0.60 < np.mean(np.abs(np.array(z)) < 1) < 0.76


def test_flags_are_the_documented_set():
    t, a = signal(9.0, 1300.0, 0.0, n=20, noise=0.0)  # clipped, aliasing and too few at once
    e = estimate_gamma(t[::2], a[::2], 1300.0, odr_hz=ODR, clip_g=CLIP, overflow=True)
    assert set(e.flags) == {"gap", "overflow", "clipped", "aliasing", "too_few_samples"}
    assert set(e.flags) <= set(ALL_FLAGS)
