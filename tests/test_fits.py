"""Censored power-law fit of τ_m(Γ_f), its alternative law, and the JMAK fit of Φ_s(t)."""

import json
import math

import numpy as np
import pytest

from twin.fits import (
    FitError,
    fit_exponent,
    fit_jmak,
    fit_melting_time,
    fit_time_scale,
    simulate_melting_times,
)

TRUE = {"A": 2.5, "gamma_c": 3.225, "nu": 1.8}
LEVELS = np.array([3.20, 3.26, 3.28, 3.30, 3.33, 3.36, 3.40, 3.45, 3.50])


def runs(seed, reps=5, sigma=0.3, t_max=220.0, levels=LEVELS, **law):
    law = {**TRUE, **law}
    rng = np.random.default_rng(seed)
    g = np.repeat(levels, reps)
    return simulate_melting_times(rng, g, law["A"], law["gamma_c"], law["nu"], sigma, t_max)


@pytest.fixture(scope="module")
def rich_fit():
    """Many realizations, mild scatter: the estimates must land close to the truth."""
    g, tau, cens = runs(7, reps=20, sigma=0.15, t_max=400.0)
    return fit_melting_time(g, tau, cens), (g, tau, cens)


def test_fit_recovers_the_law_and_its_intervals_hold_the_truth(rich_fit):
    fit, (g, tau, cens) = rich_fit
    assert cens.sum() > 20  # the censoring is real in this data set
    for name, se_name in (("gamma_c", "gamma_c"), ("nu", "nu")):
        assert abs(getattr(fit, name) - TRUE[name]) < 3 * fit.stderr[se_name]
        lo, hi = fit.ci[name]
        assert lo < TRUE[name] < hi
        assert lo < getattr(fit, name) < hi
    lo, hi = fit.ci["A"]
    assert lo < TRUE["A"] < hi
    # σ: a single data set, so a 3-standard-error check (the 95 % interval misses 0.15 for this seed,
    # as it must for one seed in twenty; coverage is what benchmarks/fit_coverage.py measures)
    assert abs(math.log(fit.sigma / 0.15)) < 3 * fit.stderr["ln_sigma"]
    assert fit.ci["sigma"][0] < fit.sigma < fit.ci["sigma"][1]
    assert fit.gamma_c < g[~cens].min() and not fit.gamma_c_at_bound
    # Γ_c and ν trade off against each other: a lower Γ_c needs a larger ν
    assert fit.corr_gamma_c_nu < -0.5
    # data drawn from the power law: the power law wins on AIC
    assert fit.delta_aic < -4


def test_curve_and_json(rich_fit):
    fit, _ = rich_fit
    grid = np.array([3.20, 3.23, 3.24, 3.4, 3.45])
    tau, lo, hi = fit.curve(grid)
    assert np.isinf(tau[0]) and np.isinf(hi[0])
    finite = np.isfinite(tau)
    assert np.all(lo[finite] <= tau[finite]) and np.all(tau[finite] <= hi[finite])
    assert tau[3] == pytest.approx(fit.A * (3.4 - fit.gamma_c) ** (-fit.nu))
    # the band widens towards Γ_c, where the power law diverges and runs are censored
    assert hi[4] / lo[4] < hi[2] / lo[2]
    d = json.loads(json.dumps(fit.to_dict(), allow_nan=False))
    assert set(d) >= {"gamma_c", "nu", "A", "ci", "corr_gamma_c_nu", "aic", "alternative", "curve"}
    assert set(d["alternative"]) >= {"name", "params", "aic"}
    assert len(d["curve"]["gamma_f"]) == len(d["curve"]["tau_s"]) == len(d["curve"]["hi"])


def test_censored_runs_below_gamma_c_change_nothing(rich_fit):
    """A run below Γ_c that never melted carries no information on the law (probability 1)."""
    fit, (g, tau, cens) = rich_fit
    keep = g > 3.21
    assert np.all(cens[~keep])
    other = fit_melting_time(g[keep], tau[keep], cens[keep], compute_ci=())
    assert other.gamma_c == pytest.approx(fit.gamma_c, abs=1e-5)
    assert other.nu == pytest.approx(fit.nu, rel=1e-4)
    assert other.log_likelihood == pytest.approx(fit.log_likelihood, abs=1e-6)


def test_arrhenius_data_are_not_claimed_by_the_power_law():
    rng = np.random.default_rng(3)
    g = np.repeat(np.linspace(3.3, 3.8, 8), 10)
    tau = 1e-6 * np.exp(60 / g) * np.exp(0.2 * rng.standard_normal(g.size))
    fit = fit_melting_time(g, tau, np.zeros(g.size, dtype=bool), compute_ci=())
    assert fit.alternative.params["c"] == pytest.approx(60, rel=0.15)
    assert fit.gamma_c_at_bound  # no divergence in sight: Γ_c runs to the bottom of its range
    # the power law can only mimic it with Γ_c far below the data and a huge ν, and pays for its extra
    # parameter
    assert fit.delta_aic > -2


def test_censoring_keeps_nu_unbiased_where_dropping_censored_runs_biases_it():
    """A small version of benchmarks/fit_coverage.py (which runs 400 repetitions)."""
    nu_c, se_c, nu_d = [], [], []
    for seed in range(25):
        g, tau, cens = runs(1000 + seed)
        fit = fit_melting_time(g, tau, cens, compute_ci=())
        nu_c.append(fit.nu)
        se_c.append(fit.stderr["nu"])
        nu_d.append(fit_melting_time(g[~cens], tau[~cens], cens[~cens], compute_ci=()).nu)
    se = float(np.median(se_c))
    assert abs(np.mean(nu_c) - TRUE["nu"]) < se
    assert np.mean(nu_d) - TRUE["nu"] > se


def test_profile_intervals_cover_the_truth_in_most_repetitions():
    """A small coverage check; the ≥200-repetition study is benchmarks/fit_coverage.py."""
    hits = {"gamma_c": 0, "nu": 0}
    n = 10
    for seed in range(n):
        g, tau, cens = runs(2000 + seed)
        fit = fit_melting_time(g, tau, cens, compute_ci=("gamma_c", "nu"))
        for name in hits:
            lo, hi = fit.ci[name]
            hits[name] += (lo is None or lo <= TRUE[name]) and (hi is None or TRUE[name] <= hi)
    # at a true coverage of 95 %, 7 or fewer hits out of 10 happen with probability 0.012
    assert hits["gamma_c"] >= 8 and hits["nu"] >= 8


@pytest.mark.parametrize(
    "args, match",
    [
        (([], [], []), "empty"),
        (([3.3, 3.4], [10.0], [False]), "lengths"),
        (([3.3, 3.4, 3.5], [10.0, math.nan, 5.0], [False] * 3), "NaN"),
        (([3.3, 3.4, 3.5], [10.0, -1.0, 5.0], [False] * 3), "tau_s must be > 0"),
        (([3.3, 3.4, 3.5] * 2, [220.0] * 6, [True] * 6), "all 6 runs are censored"),
        (([3.3, 3.3, 3.4, 3.4, 3.5, 3.5], [50, 60, 20, 22, 220, 220], [0, 0, 0, 0, 1, 1]), "only 2 distinct"),
        (([3.3, 3.4, 3.5], [50.0, 20.0, 9.0], [False] * 3), "at least 5 melted"),
        (([0.5, 0.6, 0.7, 0.8, 0.9], [50.0, 20.0, 9.0, 5, 3], [False] * 5), "no Γ_c candidate"),
        (([3.3, 3.4, 3.5], [10.0, 5.0, 2.0], [0, 2, 0]), "booleans"),
    ],
)
def test_bad_melting_data_is_refused_with_a_reason(args, match):
    with pytest.raises(FitError, match=match):
        fit_melting_time(*args)


def test_melting_fit_rejects_bad_options():
    g, tau, cens = runs(1)
    with pytest.raises(FitError, match="alternative"):
        fit_melting_time(g, tau, cens, alternative="vogel")
    with pytest.raises(FitError, match="ci_level"):
        fit_melting_time(g, tau, cens, ci_level=95)


@pytest.mark.parametrize("gamma", [1.0, 2.0])
def test_jmak_recovers_rate_onset_and_exponent(gamma):
    rng = np.random.default_rng(int(gamma))
    t = np.linspace(0, 80, 400)
    k, t0 = 0.08, 25.0
    phi = np.clip(np.exp(-((k * np.maximum(t - t0, 0)) ** gamma)) + rng.normal(0, 0.02, t.size), 0, 1)
    fit = fit_jmak(t, phi, gamma_free=True)
    assert abs(fit.k - k) < 4 * fit.stderr["k"] and fit.stderr["k"] < 0.1 * k
    assert abs(fit.t0 - t0) < 4 * fit.stderr["t0"] + 0.2
    assert abs(fit.gamma - gamma) < 4 * fit.stderr["gamma"]
    assert fit.rms == pytest.approx(0.02, rel=0.25)
    fixed = fit_jmak(t, phi, gamma_free=False)
    assert fixed.gamma == 1.0 and fixed.stderr["gamma"] == 0.0
    if gamma == 1.0:
        assert abs(fixed.k - k) < 4 * fixed.stderr["k"]
    else:  # a wrong exponent fits worse
        assert fixed.rms > 1.3 * fit.rms
    assert json.dumps(fit.to_dict())
    assert fit(np.array([0.0]))[0] == 1.0


def test_jmak_from_the_quench_fixes_the_exponent_a_free_onset_cannot():
    """A decay with no plateau before it (the general JMAK law from t = 0): with the onset held at the
    quench the fit recovers k and γ; with the onset free, onset and γ trade off."""
    rng = np.random.default_rng(3)
    t = np.linspace(0, 40, 300)
    k, gamma = 0.1, 1.6
    phi = np.clip(np.exp(-((k * t) ** gamma)) + rng.normal(0, 0.01, t.size), 0, 1)
    held = fit_jmak(t, phi, gamma_free=True, t0_s=0.0)
    assert held.t0 == 0.0 and held.stderr["t0"] == 0.0
    assert abs(held.k - k) < 4 * held.stderr["k"] and held.stderr["k"] < 0.05 * k
    assert abs(held.gamma - gamma) < 4 * held.stderr["gamma"] and held.stderr["gamma"] < 0.05 * gamma
    assert held.rms == pytest.approx(0.01, rel=0.25)
    exponential = fit_jmak(t, phi, gamma_free=False, t0_s=0.0)
    assert exponential.gamma == 1.0 and exponential.rms > 2 * held.rms
    free = fit_jmak(t, phi, gamma_free=True)
    assert free.stderr["gamma"] > 2 * held.stderr["gamma"], "a free onset leaves γ less determined"
    with pytest.raises(FitError, match=r"t0_s=30.0: the onset held must come before Φ_s has fallen halfway"):
        fit_jmak(t, phi, t0_s=30.0)


def test_jmak_refuses_series_it_cannot_fit():
    t = np.linspace(0, 10, 50)
    with pytest.raises(FitError, match="never decays"):
        fit_jmak(t, np.full(50, 0.97))
    with pytest.raises(FitError, match="increase strictly"):
        fit_jmak(t[::-1], np.linspace(1, 0, 50))
    with pytest.raises(FitError, match="NaN"):
        fit_jmak(np.r_[t[:-1], np.nan], np.linspace(1, 0, 50))
    with pytest.raises(FitError, match="at least"):
        fit_jmak([], [])
    with pytest.raises(FitError, match="equal length"):
        fit_jmak(t, np.ones(3))


# ------------------------------------------------------- a held shape, A free ----------------------------

TWIN_LEVELS = np.array([3.3, 3.45, 3.6, 3.9, 4.2])


def test_time_scale_fit_at_the_true_shape_recovers_A_and_is_rarely_rejected():
    p_values = []
    for seed in range(20):
        g, tau, cens = runs(100 + seed, reps=4, levels=TWIN_LEVELS)
        held = fit_time_scale(fit_melting_time(g, tau, cens, compute_ci=()), TRUE["gamma_c"], TRUE["nu"])
        assert abs(math.log(held.A / TRUE["A"])) < 0.4
        p_values.append(held.p_value)
    # under the null the p-value is uniform (asymptotically): about 1 in 20 below 0.05
    assert sum(p < 0.05 for p in p_values) <= 4
    assert np.median(p_values) > 0.2


def test_time_scale_fit_rejects_a_shape_the_runs_do_not_have():
    # a gentler divergence from a lower threshold, like the twin's (docs/calibration.md)
    g, tau, cens = runs(3, reps=4, levels=TWIN_LEVELS, A=10.0, gamma_c=2.85, nu=3.8)
    fit = fit_melting_time(g, tau, cens, compute_ci=())
    held = fit_time_scale(fit, TRUE["gamma_c"], TRUE["nu"])
    assert held.p_value < 0.01
    assert held.log_likelihood < fit.log_likelihood
    assert fit_time_scale(fit, 2.85, 3.8).p_value > 0.05


def test_time_scale_fit_refuses_a_threshold_above_a_melted_run():
    g, tau, cens = runs(5, reps=3, levels=TWIN_LEVELS)
    fit = fit_melting_time(g, tau, cens, compute_ci=())
    with pytest.raises(FitError, match=r"Γ_f = 3.3, at or below the held Γ_c = 3.35"):
        fit_time_scale(fit, 3.35, 1.8)


def test_bootstrap_p_rejects_a_wrong_shape_and_keeps_the_true_one():
    wrong = fit_melting_time(*runs(3, reps=4, levels=TWIN_LEVELS, A=10.0, gamma_c=2.85, nu=3.8),
                             compute_ci=())
    held = fit_time_scale(wrong, TRUE["gamma_c"], TRUE["nu"], n_bootstrap=29, t_max_s=220.0)
    assert held.n_bootstrap >= 25
    assert held.p_bootstrap < 0.05  # no bootstrap data set from the held law looks as unlike it
    right = fit_melting_time(*runs(11, reps=2, levels=TWIN_LEVELS), compute_ci=())
    held = fit_time_scale(right, TRUE["gamma_c"], TRUE["nu"], n_bootstrap=29, t_max_s=220.0)
    assert held.p_bootstrap > 0.05
    assert held.p_bootstrap >= held.p_value  # with 10 runs the asymptotic χ² rejects too often


# ------------------------------------------------------- a held Γ_c and A, ν free ------------------------


def test_exponent_fit_at_the_true_threshold_and_time_scale_recovers_nu():
    p_values, covered = [], 0
    for seed in range(20):
        g, tau, cens = runs(200 + seed, reps=4, levels=TWIN_LEVELS)
        target = fit_exponent(fit_melting_time(g, tau, cens, compute_ci=()), TRUE["gamma_c"], TRUE["A"])
        assert target.held == ("gamma_c", "A") and target.A == TRUE["A"]
        assert abs(target.nu - TRUE["nu"]) < 0.3
        lo, hi = target.nu_ci
        assert lo < target.nu < hi
        covered += lo < TRUE["nu"] < hi
        p_values.append(target.p_value)
    assert covered >= 16  # a 95 % interval: about 19 of 20
    assert sum(p < 0.05 for p in p_values) <= 4
    assert np.median(p_values) > 0.2


def test_exponent_fit_rejects_a_threshold_and_time_scale_the_runs_do_not_have():
    # the twin's kind of curve: a lower threshold, a steeper law (docs/calibration.md)
    fit = fit_melting_time(*runs(3, reps=4, levels=TWIN_LEVELS, A=10.0, gamma_c=2.85, nu=3.8), compute_ci=())
    target = fit_exponent(fit, TRUE["gamma_c"], TRUE["A"], n_bootstrap=29, t_max_s=220.0)
    assert target.p_value < 0.01 and target.p_bootstrap < 0.05
    assert target.log_likelihood < fit.log_likelihood
    assert fit_exponent(fit, 2.85, 10.0).p_value > 0.05


def test_exponent_fit_refuses_bad_held_values():
    fit = fit_melting_time(*runs(5, reps=3, levels=TWIN_LEVELS), compute_ci=())
    with pytest.raises(FitError, match=r"at or below the held Γ_c = 3.35"):
        fit_exponent(fit, 3.35, 2.5)
    with pytest.raises(FitError, match=r"A=0: the held time scale must be > 0 s"):
        fit_exponent(fit, 3.225, 0)


def test_synthetic_runs_are_censored_each_at_its_own_horizon():
    # a run stopped early (at 50 s) is censored there, a full one (220 s) only at its duration
    g = np.full(400, 3.3)  # the law's median there is 2.5 × 0.075^-1.8 ≈ 265 s
    horizon = np.where(np.arange(g.size) % 2 == 0, 50.0, 220.0)
    _, tau, cens = simulate_melting_times(np.random.default_rng(1), g, 2.5, 3.225, 1.8, 0.8, horizon)
    assert np.all(tau <= horizon) and np.all(tau[cens] == horizon[cens])
    early, full = cens[horizon == 50.0].mean(), cens[horizon == 220.0].mean()
    assert 0.9 < early and 0.4 < full < 0.7, (early, full)
    with pytest.raises(ValueError):
        simulate_melting_times(np.random.default_rng(1), g, 2.5, 3.225, 1.8, 0.8, horizon[:3])


def test_report_states_both_held_tests_or_why_they_cannot_hold(tool_script):
    report = tool_script("melting_report")
    fit = fit_melting_time(*runs(13, reps=4, levels=TWIN_LEVELS), compute_ci=())
    shape, target = report.bench_held_lines(fit, 220.0, n_bootstrap=9)
    assert shape.startswith("- τ_m with the bench's Γ_c = 3.225 and ν = 1.8 held, A free: A = ")
    assert abs(float(shape.split("A = ")[1].split()[0]) - TRUE["A"]) < 1.0
    nu = float(target.split("ν free: ν = ")[1].split()[0])
    assert abs(nu - TRUE["nu"]) < 0.3 and "by a parametric bootstrap of" in target
    # a twin whose threshold lies lower melts at 3.2, where the bench's law never melts
    low = fit_melting_time(*runs(13, reps=4, levels=np.array([3.2, 3.45, 3.6, 3.9]), gamma_c=2.9, nu=3.0),
                           compute_ci=())
    lines = report.bench_held_lines(low, 220.0, n_bootstrap=0)
    assert len(lines) == 2
    for line in lines:
        assert "**impossible**" in line and "Γ_f = 3.2, at or below the held Γ_c = 3.225" in line
    assert report.bench_held_lines(None, 220.0) == []
