"""Pooled fit of several τ_m(Γ_f) sweeps that share Γ_c and ν but not the time scale A."""

import numpy as np
import pytest

from twin.fits import FitError, fit_common_threshold, fit_melting_time, simulate_melting_times

LEVELS = np.array([3.3, 3.45, 3.6, 3.9, 4.2, 4.5])


def groups(seed, laws, reps=6, sigma=0.2, t_max=220.0):
    """Runs of several sweeps, one (A, Γ_c, ν) per sweep; returns (Γ_f, τ, censored, group)."""
    rng = np.random.default_rng(seed)
    out = [[], [], [], []]
    for name, (A, gc, nu) in laws.items():
        g, tau, cens = simulate_melting_times(rng, np.repeat(LEVELS, reps), A, gc, nu, sigma, t_max)
        for column, v in zip(out, (g, tau, cens, [name] * g.size), strict=True):
            column.extend(v)
    return tuple(np.asarray(c) for c in out)


def test_shared_threshold_is_recovered_and_pooling_narrows_it():
    laws = {"ε 0.9": (7.0, 3.2, 1.8), "ε 0.93": (5.0, 3.2, 1.8), "ε 0.95": (3.5, 3.2, 1.8)}
    g, tau, cens, grp = groups(3, laws)
    fit = fit_common_threshold(g, tau, cens, grp)
    lo, hi = fit.ci["gamma_c"]
    assert lo < 3.2 < hi
    assert fit.ci["nu"][0] < 1.8 < fit.ci["nu"][1]
    for name, (A, _, _) in laws.items():
        assert fit.A[name] == pytest.approx(A, rel=0.35)
    assert fit.lr_p_value > 0.01
    one = grp == "ε 0.93"
    alone = fit_melting_time(g[one], tau[one], cens[one], compute_ci=("gamma_c",))
    width_alone = (alone.ci["gamma_c"][1] or 3.3) - (alone.ci["gamma_c"][0] or 1.0)
    assert hi - lo < width_alone


def test_groups_with_different_thresholds_fail_the_sharing_test():
    g, tau, cens, grp = groups(4, {"stiff": (2.5, 3.2, 1.8), "soft": (2.5, 2.4, 1.8)})
    fit = fit_common_threshold(g, tau, cens, grp)
    assert fit.lr_p_value < 1e-3


@pytest.mark.parametrize(
    ("group", "match"),
    [
        (["a"] * 11, "11 entries for 12 runs"),
        (["a"] * 12, "only one group"),
        (["a"] * 10 + ["b"] * 2, r"groups \['b'\] have no melted run"),
    ],
)
def test_bad_groups_are_refused_with_a_reason(group, match):
    g = np.repeat([3.3, 3.45, 3.6, 3.9, 4.2, 4.5], 2)
    tau = np.array([220.0, 220.0, 50, 60, 20, 22, 6, 7, 3, 3.5, 220.0, 220.0])
    cens = np.array([True, True] + [False] * 8 + [True, True])
    with pytest.raises(FitError, match=match):
        fit_common_threshold(g, tau, cens, group)
