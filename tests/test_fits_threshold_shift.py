"""A base and a changed sweep fitted with one exponent ν and a Γ_c each: how far the change moves Γ_c."""

import numpy as np
import pytest

from twin.fits import FitError, fit_threshold_shift, simulate_melting_times

LEVELS = np.repeat([3.3, 3.45, 3.6, 3.9, 4.2], 3)


def two_sweeps(seed, base, changed, sigma=0.25, t_max=220.0):
    """Runs drawn from (A, Γ_c, ν) for the base and the changed sweep; returns (Γ_f, τ, censored, group)."""
    rng = np.random.default_rng(seed)
    out = [[], [], [], []]
    for name, (A, gc, nu) in (("base", base), ("halved μ", changed)):
        g, tau, cens = simulate_melting_times(rng, LEVELS, A, gc, nu, sigma, t_max)
        for column, v in zip(out, (g, tau, cens, [name] * g.size), strict=True):
            column.extend(v)
    return tuple(np.asarray(c) for c in out)


def test_a_threshold_moved_down_is_measured_with_nu_shared():
    fit = fit_threshold_shift(*two_sweeps(1, (2.5, 3.2, 1.8), (2.5, 3.0, 1.8)))
    lo, hi = fit.shift_ci
    assert lo < -0.2 < hi < 0
    assert fit.gamma_c["halved μ"] == pytest.approx(fit.gamma_c["base"] + fit.shift)
    for group, true_gc in (("base", 3.2), ("halved μ", 3.0)):  # each threshold's own interval
        lo, hi = fit.gamma_c_ci[group]
        assert lo < fit.gamma_c[group] < hi and lo < true_gc < hi and hi - lo < 0.3, (group, lo, hi)
        lo, hi = fit.A_ci[group]
        assert lo < fit.A[group] < hi and lo < 2.5 < hi and hi / lo < 2, (group, lo, hi)
    assert fit.p_no_shift < 0.01
    assert fit.p_same_nu > 0.01
    assert fit.nu == pytest.approx(1.8, rel=0.3)
    assert fit.A["base"] == pytest.approx(2.5, rel=0.5)


def test_an_unchanged_threshold_gives_an_interval_around_zero():
    fit = fit_threshold_shift(*two_sweeps(2, (2.5, 3.2, 1.8), (4.0, 3.2, 1.8)))
    assert fit.shift_ci[0] < 0 < fit.shift_ci[1]
    assert fit.p_no_shift > 0.05
    assert fit.A["halved μ"] > fit.A["base"]


def test_different_exponents_fail_the_shared_nu_test():
    fit = fit_threshold_shift(*two_sweeps(3, (2.5, 3.2, 1.8), (0.3, 2.6, 4.5)))
    assert fit.p_same_nu < 1e-3


def test_a_helper_sweep_shares_nu_and_keeps_its_own_threshold():
    """A third sweep (another twin setting, say) with its own Γ_c and A and the same ν: the shift
    between the first two is still measured, and the helper's threshold is its own."""
    g, tau, cens, group = two_sweeps(1, (2.5, 3.2, 1.8), (2.5, 3.0, 1.8))
    gh, tau_h, cens_h = simulate_melting_times(np.random.default_rng(101), LEVELS, 6.0, 2.6, 1.8, 0.25, 220.0)
    fit = fit_threshold_shift(np.concatenate([g, gh]), np.concatenate([tau, tau_h]),
                              np.concatenate([cens, cens_h]), np.concatenate([group, ["helper"] * gh.size]))
    assert fit.groups == ("base", "halved μ", "helper") and fit.n_runs["helper"] == LEVELS.size
    lo, hi = fit.shift_ci
    assert lo < -0.2 < hi < 0 and fit.p_no_shift < 0.01
    assert fit.gamma_c["halved μ"] == pytest.approx(fit.gamma_c["base"] + fit.shift)
    assert fit.gamma_c["helper"] == pytest.approx(2.6, abs=0.15)
    assert fit.A["helper"] > 2 * fit.A["base"]
    assert fit.nu == pytest.approx(1.8, rel=0.2) and fit.p_same_nu > 0.01


@pytest.mark.parametrize(
    ("group", "match"),
    [
        (["a"] * 12, r"1 group \('a'\): give two or more"),
        (["a"] * 6 + ["b"] * 5 + ["c"], "group 'c' has no melted run"),
        (["a"] * 10 + ["b"] * 2, "group 'b' has no melted run"),
        (["a"] * 11, "11 entries for 12 runs"),
    ],
)
def test_bad_groups_are_refused_with_a_reason(group, match):
    g = np.repeat([3.3, 3.45, 3.6, 3.9, 4.2, 4.5], 2)
    tau = np.array([220.0, 220.0, 50, 60, 20, 22, 6, 7, 3, 3.5, 220.0, 220.0])
    cens = np.array([True, True] + [False] * 8 + [True, True])
    with pytest.raises(FitError, match=match):
        fit_threshold_shift(g, tau, cens, group)
