"""Fits of the melting data: τ_m(Γ_f) by censored maximum likelihood, and the JMAK law for Φ_s(t).

Usage::

    fit = fit_melting_time(gamma_f, tau_s, censored)     # one entry per run
    fit.gamma_c, fit.nu, fit.A, fit.ci["nu"], fit.alternative.aic
    tau, lo, hi = fit.curve(np.linspace(3.25, 3.6, 100))
    pooled = fit_common_threshold(gamma_f, tau_s, censored, group)   # shared Γ_c, ν; A per group
    shift = fit_threshold_shift(gamma_f, tau_s, censored, group)  # Γ_c moved, ν shared
    bench = fit_time_scale(fit, gamma_c=3.225, nu=1.8)   # that shape, A free: bench.A, bench.p_value
    target = fit_exponent(fit, gamma_c=3.225, A=2.5)     # that Γ_c and A, ν free: target.nu, .nu_ci
    jmak = fit_jmak(t_s, phi_s, gamma_free=False)        # k (1/s), t0 (s), gamma
    avrami = fit_jmak(t_s, phi_s, t0_s=0.0)              # the general law from the quench: k, gamma
    signs = paired_sign_test(tau_base, cens_base, tau_halved, cens_halved)   # no law: who melts first

**Melting time.** τ = A (Γ_f − Γ_c)^(−ν) is the *median* melting time at Γ_f; runs scatter around
it log-normally, ln τ = ln A − ν ln(Γ_f − Γ_c) + σ ε with ε ~ N(0, 1), σ the same at every Γ_f.
A run that ended before melting (``censored``) contributes the probability that it would have
melted later than its τ (its lower bound), P(τ > τ_i) = Φ((μ_i − ln τ_i)/σ) — it is neither dropped
nor treated as a melting time, which would bias ν. Below Γ_c the crystal never melts: a censored run
there contributes probability 1 (consistent with the limit Γ_f ↓ Γ_c, where μ → ∞), and a melted run
there is impossible, so Γ_c is searched below the lowest Γ_f at which a run melted and above
``gamma_c_min`` (default 1: below Γ = 1 the cubes never leave the floor).

Confidence intervals are profile-likelihood intervals: all values v of a parameter with
2 [ℓ_max − max ℓ(· | parameter = v)] ≤ χ²₁(level). An interval that reaches the search range
without closing is reported open (None on that side). The correlation of Γ_c and ν and the standard
errors come from the observed information (numerical Hessian of the log-likelihood).

The alternative law (default Arrhenius-like, τ = B exp(c/Γ_f), no divergence) is fitted by the same
likelihood with the same censoring; AIC = 2k − 2ℓ for both, so ``fit.delta_aic`` = AIC_power −
AIC_alternative < 0 favours the power law. The same function fits τ_{N_c}(Γ_f): pass the times of
the N_c-th escape, censored where fewer than N_c cubes escaped.

Units: τ and t in s, k in 1/s, Γ dimensionless.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats
from scipy.special import log_ndtr

__all__ = [
    "AlternativeFit",
    "FitError",
    "JMAKFit",
    "CommonThresholdFit",
    "FixedShapeFit",
    "MeltingTimeFit",
    "PairedSignTest",
    "ThresholdShiftFit",
    "fit_common_threshold",
    "fit_exponent",
    "fit_jmak",
    "fit_melting_time",
    "fit_threshold_shift",
    "fit_time_scale",
    "paired_sign_test",
    "simulate_melting_times",
]

_LOG_2PI = math.log(2 * math.pi)
_LNS_BOUNDS = (math.log(1e-3), math.log(20.0))
_LOG_TAU_INF = 700.0


class FitError(ValueError):
    """The data cannot determine the fit; the message says what is missing and what would help."""


# ------------------------------------------------------------ likelihood ------------------------------


def _censored_lognormal_nll(mu, dmu, lns, y, cens, active):
    """Negative log-likelihood and gradient for log-times y with medians e^mu and log-scatter e^lns.

    dmu    (n, k) derivatives of mu with respect to the law's k parameters
    cens   (n,) bool, y is a lower bound
    active (n,) bool, the law gives a finite time (inactive censored runs contribute 0; an inactive
           melted run makes the parameters impossible)
    """
    if np.any(~cens & ~active):
        return math.inf, np.zeros(dmu.shape[1] + 1)
    sig = math.exp(lns)
    m = ~cens
    c = cens & active
    z = np.zeros_like(y)
    z[active] = (y[active] - mu[active]) / sig
    zm = z[m]
    zc = z[c]
    log_surv = log_ndtr(-zc)
    nll = float(np.sum(lns + 0.5 * _LOG_2PI + 0.5 * zm**2 + y[m]) - np.sum(log_surv))
    # hazard ratio φ(z)/Φ(−z), computed in logs so that it stays finite deep in the tail
    lam = np.exp(-0.5 * zc**2 - 0.5 * _LOG_2PI - log_surv)
    d_mu = np.zeros_like(y)
    d_mu[m] = -zm / sig
    d_mu[c] = -lam / sig
    d_lns = float(np.sum(1.0 - zm**2) - np.sum(lam * zc))
    return nll, np.append(d_mu @ dmu, d_lns)


class _PowerLaw:
    """μ = ln A − ν ln(Γ − Γ_c); parameters (Γ_c, ν, ln A)."""

    names = ("gamma_c", "nu", "ln_A")

    @staticmethod
    def mu(p, g):
        gc, nu, lna = p
        active = g > gc
        x = np.log(np.where(active, g - gc, 1.0))
        mu = lna - nu * x
        d_gc = np.where(active, nu / np.where(active, g - gc, 1.0), 0.0)
        jac = np.column_stack([d_gc, -x, np.ones_like(g)])
        return mu, jac, active


class _Arrhenius:
    """μ = ln B + c/Γ; parameters (ln B, c)."""

    names = ("ln_B", "c")
    label = "arrhenius: tau = B exp(c / gamma_f)"

    @staticmethod
    def mu(p, g):
        return p[0] + p[1] / g, np.column_stack([np.ones_like(g), 1 / g]), np.ones(g.shape, dtype=bool)


class _Exponential:
    """μ = ln B − c Γ; parameters (ln B, c)."""

    names = ("ln_B", "c")
    label = "exponential: tau = B exp(-c gamma_f)"

    @staticmethod
    def mu(p, g):
        return p[0] - p[1] * g, np.column_stack([np.ones_like(g), -g]), np.ones(g.shape, dtype=bool)


_ALTERNATIVES = {"arrhenius": _Arrhenius, "exponential": _Exponential}


class _Problem:
    """One data set and one law: the negative log-likelihood over (law parameters, ln σ)."""

    def __init__(self, law, g, y, cens, bounds):
        self.law, self.g, self.y, self.cens = law, g, y, cens
        self.bounds = list(bounds) + [_LNS_BOUNDS]

    def nll(self, p):
        mu, jac, active = self.law.mu(p[:-1], self.g)
        return _censored_lognormal_nll(mu, jac, p[-1], self.y, self.cens, active)

    def minimise(self, start, fixed: dict[int, float] | None = None):
        """Minimum of the NLL over the parameters not in ``fixed`` (index → value)."""
        fixed = fixed or {}
        free = [i for i in range(len(start)) if i not in fixed]
        full = np.array(start, dtype=float)
        for i, v in fixed.items():
            full[i] = v

        def f(q):
            full[free] = q
            val, grad = self.nll(full)
            return val, grad[free]

        x0 = np.clip(full[free], [self.bounds[i][0] for i in free], [self.bounds[i][1] for i in free])
        # TNC rather than L-BFGS-B: L-BFGS-B's small dense solves go through multithreaded OpenBLAS,
        # which on a busy machine made each call ~20x slower (measured); TNC needs no BLAS
        res = optimize.minimize(f, x0, jac=True, method="TNC", bounds=[self.bounds[i] for i in free],
                                options={"maxfun": 2000, "ftol": 1e-12, "gtol": 1e-8})
        out = full.copy()
        out[free] = res.x
        return float(res.fun), out

    def minimise_global(self, warm, fixed: dict[int, float], gc_grid):
        """Like :meth:`minimise` with Γ_c (index 0) free, but safe against the likelihood's several
        valleys in Γ_c: the warm start competes with the best point of a Γ_c grid (each point with
        Γ_c held, where the rest is a well-behaved censored regression), and the winner is polished."""
        best_val, best_p = self.minimise(warm, fixed)
        grid_best = (math.inf, None)
        start = np.array(warm, dtype=float)
        for gc in gc_grid:
            start[0] = gc
            val, p = self.minimise(start, {**fixed, 0: gc})
            if val < grid_best[0]:
                grid_best = (val, p)
        if grid_best[0] < best_val:
            val, p = self.minimise(grid_best[1], fixed)
            best_val, best_p = (val, p) if val <= grid_best[0] else grid_best
        return best_val, best_p

    def hessian(self, p):
        h = np.empty((p.size, p.size))
        for i in range(p.size):
            step = 1e-5 * max(1.0, abs(p[i]))
            up, dn = p.copy(), p.copy()
            up[i] += step
            dn[i] -= step
            h[i] = (self.nll(up)[1] - self.nll(dn)[1]) / (2 * step)
        return 0.5 * (h + h.T)


def _ols_start(x, y):
    """Least-squares line y = a + b x and its residual scatter, as a starting point."""
    if x.size < 2 or np.ptp(x) == 0:
        return float(np.mean(y)), 0.0, 0.3
    b, a = np.polyfit(x, y, 1)
    s = float(np.std(y - a - b * x)) if x.size > 2 else 0.3
    return float(a), float(b), max(s, 0.05)


def _profile_interval(prob, p_hat, nll_min, index, scale, crit, lo_bound, hi_bound, gc_grid=None):
    """Profile-likelihood interval of parameter ``index``; None on a side that does not close.

    With ``gc_grid`` the profile searches Γ_c globally at each value (see ``minimise_global``)."""

    def excess(v, start):
        if gc_grid is None:
            val, p = prob.minimise(start, {index: v})
        else:
            val, p = prob.minimise_global(start, {index: v}, gc_grid)
        return val - nll_min - crit / 2, p

    out = []
    for direction, bound in ((-1, lo_bound), (1, hi_bound)):
        start = p_hat
        v_in, step = p_hat[index], scale
        found = None
        for _ in range(40):
            v_out = v_in + direction * step
            if (v_out - bound) * direction >= 0:
                v_out = bound - direction * 1e-9 * max(1.0, abs(bound))
                e_out, p_out = excess(v_out, start)
                if e_out > 0:
                    found = (v_in, v_out, start)
                break
            e_out, p_out = excess(v_out, start)
            if e_out > 0:
                found = (v_in, v_out, start)
                break
            v_in, start, step = v_out, p_out, step * 1.6
        if found is None:
            out.append(None)
            continue
        a, b, start = found
        root = optimize.brentq(lambda v, s=start: excess(v, s)[0], a, b, xtol=1e-7 * max(1, abs(a)))
        out.append(float(root))
    return tuple(out)


# ------------------------------------------------------------ melting time ----------------------------


@dataclass
class AlternativeFit:
    """A competing law fitted to the same runs: ``name`` (with its formula), ``params``, ``aic``."""

    name: str
    params: dict
    aic: float
    log_likelihood: float

    def to_dict(self) -> dict:
        return {"name": self.name, "params": self.params, "aic": self.aic,
                "log_likelihood": self.log_likelihood}


@dataclass
class MeltingTimeFit:
    """τ = A (Γ_f − Γ_c)^(−ν) fitted to runs (see the module docstring).

    gamma_c, nu, A     maximum-likelihood values (A in s)
    sigma              log-normal scatter of τ at fixed Γ_f (standard deviation of ln τ)
    ci                 {"gamma_c", "nu", "A", "sigma"}: (lo, hi) profile-likelihood intervals at ``ci_level``;
                       None on a side that stays open within the search range
    stderr             standard errors of gamma_c, nu, ln_A, ln_sigma from the observed information
    corr_gamma_c_nu    correlation of the Γ_c and ν estimates
    aic, log_likelihood, alternative, delta_aic (AIC_power − AIC_alternative)
    gamma_f, tau_s, censored   the runs fitted
    """

    gamma_c: float
    nu: float
    A: float
    sigma: float
    ci: dict
    ci_level: float
    stderr: dict
    corr_gamma_c_nu: float
    log_likelihood: float
    aic: float
    alternative: AlternativeFit
    gamma_f: np.ndarray
    tau_s: np.ndarray
    censored: np.ndarray
    gamma_c_range: tuple[float, float]
    _cov: np.ndarray = field(repr=False, default=None)

    @property
    def delta_aic(self) -> float:
        return self.aic - self.alternative.aic

    @property
    def gamma_c_at_bound(self) -> bool:
        """True when Γ_c sits on ``gamma_c_min``: the data show no divergence within the search range,
        so the power law is not identified (compare ``alternative``)."""
        return self.gamma_c <= self.gamma_c_range[0] + 1e-6 * (self.gamma_c_range[1] - self.gamma_c_range[0])

    @property
    def n_melted(self) -> int:
        return int((~self.censored).sum())

    def median_tau(self, gamma_f) -> np.ndarray:
        """A (Γ_f − Γ_c)^(−ν), s; inf at and below Γ_c."""
        g = np.asarray(gamma_f, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(g > self.gamma_c, self.A * np.abs(g - self.gamma_c) ** (-self.nu), np.inf)

    def curve(self, gamma_f_grid, n_draws: int = 4000, seed: int = 0):
        """The fitted median τ on ``gamma_f_grid`` with a pointwise band at ``ci_level``, s.

        The band comes from parameter draws from the estimates' asymptotic normal distribution,
        restricted to Γ_c below the lowest melted Γ_f; a draw with Γ_c ≥ Γ_f contributes τ = ∞, so
        the upper edge is inf where Γ_c cannot be excluded. Returns (tau, lo, hi) arrays.
        """
        g = np.asarray(gamma_f_grid, dtype=float)
        if g.ndim != 1 or g.size == 0 or not np.all(np.isfinite(g)):
            raise FitError("gamma_f_grid must be a non-empty 1-D array of finite Γ_f values")
        rng = np.random.default_rng(seed)
        mean = np.array([self.gamma_c, self.nu, math.log(self.A)])
        draws = rng.multivariate_normal(mean, self._cov[:3, :3], size=n_draws, method="eigh")
        draws = draws[draws[:, 0] < self.gamma_c_range[1]]
        with np.errstate(divide="ignore", invalid="ignore"):
            gap = g[None, :] - draws[:, :1]
            log_tau = np.where(gap > 0, draws[:, 2:3] - draws[:, 1:2] * np.log(np.abs(gap)), np.inf)
        # a stand-in for τ = ∞ that percentiles can interpolate through; mapped back to inf below
        log_tau = np.minimum(log_tau, _LOG_TAU_INF)
        tail = (1 - self.ci_level) / 2 * 100
        lo, hi = np.percentile(log_tau, [tail, 100 - tail], axis=0)
        lo, hi = (np.where(v >= _LOG_TAU_INF, np.inf, np.exp(v)) for v in (lo, hi))
        return self.median_tau(g), lo, hi

    def to_dict(self, gamma_f_grid=None) -> dict:
        """JSON-able summary (the API's melting-time fit); inf and open interval ends become None."""

        def num(v):
            return None if v is None or not math.isfinite(v) else float(v)

        if gamma_f_grid is None:
            top = float(self.gamma_f.max())
            gamma_f_grid = np.linspace(self.gamma_c + 0.02 * (top - self.gamma_c), top, 60)
        tau, lo, hi = self.curve(gamma_f_grid)
        return {
            "gamma_c": self.gamma_c,
            "nu": self.nu,
            "A": self.A,
            "sigma": self.sigma,
            "ci": {k: [num(a), num(b)] for k, (a, b) in self.ci.items()},
            "ci_level": self.ci_level,
            "stderr": {k: num(v) for k, v in self.stderr.items()},
            "corr_gamma_c_nu": num(self.corr_gamma_c_nu),
            "log_likelihood": self.log_likelihood,
            "aic": self.aic,
            "alternative": self.alternative.to_dict(),
            "delta_aic": self.delta_aic,
            "n_runs": int(self.gamma_f.size),
            "n_melted": self.n_melted,
            "gamma_c_range": list(self.gamma_c_range),
            "gamma_c_at_bound": self.gamma_c_at_bound,
            "curve": {
                "gamma_f": [float(v) for v in gamma_f_grid],
                "tau_s": [num(v) for v in tau],
                "lo": [num(v) for v in lo],
                "hi": [num(v) for v in hi],
            },
        }


def _runs(gamma_f, tau_s, censored):
    arrays = []
    for name, v in (("gamma_f", gamma_f), ("tau_s", tau_s), ("censored", censored)):
        a = np.asarray(v)
        if a.ndim != 1:
            raise FitError(f"{name} has shape {a.shape}: must be a 1-D array with one entry per run")
        arrays.append(a)
    g, tau, cens = arrays
    if g.size == 0:
        raise FitError("no runs: gamma_f, tau_s and censored are empty; give one entry per run")
    if not (g.size == tau.size == cens.size):
        raise FitError(
            f"gamma_f, tau_s, censored have lengths {g.size}, {tau.size}, {cens.size}: must be equal"
        )
    try:
        g = g.astype(float)
        tau = tau.astype(float)
    except (TypeError, ValueError) as exc:
        raise FitError("gamma_f and tau_s must be numbers") from exc
    if cens.dtype != bool:
        if not np.all(np.isin(cens, (0, 1))):
            raise FitError("censored must hold booleans (True: the run ended before melting)")
        cens = cens.astype(bool)
    for name, a in (("gamma_f", g), ("tau_s", tau)):
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise FitError(
                f"{name} is NaN or infinite for runs {bad.tolist()[:10]}: every run needs a finite value "
                "(a run that did not melt gives its duration as tau_s with censored=True)"
            )
    if np.any(g <= 0):
        raise FitError(f"gamma_f must be > 0; got {g[g <= 0][:5].tolist()}")
    if np.any(tau <= 0):
        raise FitError(f"tau_s must be > 0 s; got {tau[tau <= 0][:5].tolist()}")
    return g, tau, cens


def _check_ci_level(ci_level: float) -> None:
    if not 0 < ci_level < 1:
        raise FitError(f"ci_level={ci_level!r}: must lie in (0, 1), e.g. 0.95")


def _gamma_c_top(g, melted, gamma_c_min: float) -> float:
    """The lowest Γ_f at which a run melted: Γ_c is searched between ``gamma_c_min`` and it."""
    g_top = float(g[melted].min())
    if not math.isfinite(gamma_c_min) or g_top <= gamma_c_min:
        raise FitError(
            f"no Γ_c candidate: Γ_c must lie below the lowest Γ_f at which a run melted ({g_top:g}) and "
            f"above gamma_c_min={gamma_c_min:g}; give runs that melted at Γ_f above gamma_c_min or lower "
            "gamma_c_min"
        )
    return g_top


def _fit_from_gamma_c_grid(prob, g_top: float, span: float, start_at):
    """Minimum of the NLL: the best of the fits with Γ_c held at each of 24 values crowding towards
    ``g_top`` from ``g_top − span`` (each started from ``start_at(Γ_c)``), then polished with Γ_c free.
    Returns (nll, parameters)."""
    best = (math.inf, None)
    for gc in g_top - span * np.geomspace(1e-3, 1.0, 24):
        val, p = prob.minimise(start_at(gc), {0: gc})
        if val < best[0]:
            best = (val, p)
    nll_min, p_hat = prob.minimise(best[1])
    return best if nll_min > best[0] else (nll_min, p_hat)


def fit_melting_time(
    gamma_f,
    tau_s,
    censored,
    *,
    gamma_c_min: float = 1.0,
    alternative: str = "arrhenius",
    ci_level: float = 0.95,
    compute_ci: tuple[str, ...] = ("gamma_c", "nu", "A", "sigma"),
) -> MeltingTimeFit:
    """Fit τ = A (Γ_f − Γ_c)^(−ν) to runs by censored log-normal maximum likelihood.

    gamma_f      (n,) Γ_f of each run
    tau_s        (n,) melting time of each run, s; for a censored run its lower bound (run duration)
    censored     (n,) bool, True where the run ended before melting
    gamma_c_min  lowest Γ_c considered
    alternative  "arrhenius" (τ = B e^{c/Γ_f}) or "exponential" (τ = B e^{−c Γ_f}), fitted for AIC
    ci_level     confidence level of the profile-likelihood intervals
    compute_ci   which intervals to compute (profiling costs a few hundred likelihood fits each)

    Raises FitError when the runs cannot identify Γ_c, ν and A.
    """
    g, tau, cens = _runs(gamma_f, tau_s, censored)
    if alternative not in _ALTERNATIVES:
        raise FitError(f"alternative={alternative!r}: must be one of {sorted(_ALTERNATIVES)}")
    _check_ci_level(ci_level)
    unknown = set(compute_ci) - {"gamma_c", "nu", "A", "sigma"}
    if unknown:
        raise FitError(f"compute_ci names {sorted(unknown)}: allowed are gamma_c, nu, A, sigma")
    melted = ~cens
    n_melted = int(melted.sum())
    if n_melted == 0:
        raise FitError(
            f"all {g.size} runs are censored (none melted by its end), so nothing fixes the time scale: "
            "run longer, or add runs at larger Γ_f where the crystal melts within the run"
        )
    levels = np.unique(g[melted])
    if levels.size < 3:
        raise FitError(
            f"runs melted at only {levels.size} distinct Γ_f ({', '.join(f'{v:g}' for v in levels)}); Γ_c, ν "
            "and A need melted runs at 3 or more Γ_f: add runs at other Γ_f above Γ_c (or run the censored "
            "ones longer)"
        )
    if n_melted < 5:
        raise FitError(
            f"only {n_melted} runs melted; the law and its scatter have 4 parameters, so at least 5 melted "
            "runs are needed: add realizations at the Γ_f already used"
        )
    g_top = _gamma_c_top(g, melted, gamma_c_min)
    y = np.log(tau)
    span = g_top - gamma_c_min
    gc_hi = g_top - 1e-6 * span
    prob = _Problem(_PowerLaw, g, y, cens, [(gamma_c_min, gc_hi), (1e-3, 50.0), (-60.0, 60.0)])

    # start: the profile over a grid of Γ_c, each from a least-squares line through the melted runs
    def start_at(gc):
        a, b, s = _ols_start(np.log(g[melted] - gc), y[melted])
        return np.array([gc, max(-b, 1e-2), a, math.log(s)])

    nll_min, p_hat = _fit_from_gamma_c_grid(prob, g_top, span, start_at)
    hess = prob.hessian(p_hat)
    try:
        cov = np.linalg.inv(hess)
        if np.any(np.diag(cov) <= 0):
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(hess)
    se = np.sqrt(np.abs(np.diag(cov)))
    corr = float(cov[0, 1] / (se[0] * se[1])) if se[0] > 0 and se[1] > 0 else math.nan

    profile_grid = g_top - span * np.geomspace(1e-3, 1.0, 10)
    crit = float(stats.chi2.ppf(ci_level, 1))
    ci = {}
    index = {"gamma_c": 0, "nu": 1, "A": 2, "sigma": 3}
    for name in compute_ci:
        i = index[name]
        lo_b, hi_b = prob.bounds[i]
        scale = se[i] if 0 < se[i] < abs(hi_b - lo_b) else 0.05 * (hi_b - lo_b)
        lo, hi = _profile_interval(prob, p_hat, nll_min, i, scale, crit, lo_b, hi_b,
                                   None if i == 0 else profile_grid)
        if name in ("A", "sigma"):
            lo = None if lo is None else math.exp(lo)
            hi = None if hi is None else math.exp(hi)
        ci[name] = (lo, hi)

    alt_law = _ALTERNATIVES[alternative]
    alt = _Problem(alt_law, g, y, cens, [(-200.0, 200.0), (-1e3, 1e3)])
    x_alt = 1 / g if alt_law is _Arrhenius else -g
    a, b, s = _ols_start(x_alt[melted], y[melted])
    alt_nll, alt_p = alt.minimise(np.array([a, b, math.log(s)]))
    alternative_fit = AlternativeFit(
        name=alt_law.label,
        params={"B": math.exp(alt_p[0]), "c": float(alt_p[1]), "sigma": math.exp(alt_p[2])},
        aic=2 * 3 + 2 * alt_nll,
        log_likelihood=-alt_nll,
    )
    return MeltingTimeFit(
        gamma_c=float(p_hat[0]),
        nu=float(p_hat[1]),
        A=math.exp(p_hat[2]),
        sigma=math.exp(p_hat[3]),
        ci=ci,
        ci_level=ci_level,
        stderr=dict(zip(("gamma_c", "nu", "ln_A", "ln_sigma"), (float(v) for v in se), strict=True)),
        corr_gamma_c_nu=corr,
        log_likelihood=-nll_min,
        aic=2 * 4 + 2 * nll_min,
        alternative=alternative_fit,
        gamma_f=g,
        tau_s=tau,
        censored=cens,
        gamma_c_range=(float(gamma_c_min), g_top),
        _cov=cov,
    )


@dataclass
class FixedShapeFit:
    """τ = A (Γ_f − Γ_c)^(−ν) with Γ_c and one of ν, A held (e.g. at the bench's), the rest and σ fitted.

    held         the names of the held parameters: ("gamma_c", "nu") or ("gamma_c", "A")
    gamma_c, nu, A, sigma   the law (A in s): the held values and the fitted ones
    nu_ci        with ν fitted (:func:`fit_exponent`): its profile-likelihood interval at ``ci_level``
                 under the held Γ_c and A, None on a side that does not close; else None
    p_value      likelihood-ratio test of the held values against the free fit, asymptotic χ² with 2
                 degrees of freedom: small means the runs' τ_m(Γ_f) cannot have them. With few runs it
                 is too small (10 runs of one 16 × 16 setting of the reference twin runs: 0.012
                 against a bootstrap p of 0.05); use p_bootstrap there
    p_bootstrap  the same test calibrated by a parametric bootstrap (runs drawn from the held law with
                 the fitted parameters, censored at t_max_s), or None when not asked for
    n_bootstrap  bootstrap data sets that could be fitted (those with too few melted runs are left out)
    """

    held: tuple[str, ...]
    gamma_c: float
    nu: float
    A: float
    sigma: float
    log_likelihood: float
    p_value: float
    p_bootstrap: float | None = None
    n_bootstrap: int = 0
    nu_ci: tuple | None = None
    ci_level: float = 0.95


def _held_law(g, tau, cens, gamma_c, *, nu=None, ln_a=None):
    """(problem, NLL, parameters (Γ_c, ν, ln A, ln σ)) of the runs with Γ_c and one of ν, ln A held;
    FitError if a run melted at Γ_f ≤ Γ_c."""
    below = g[~cens & (g <= gamma_c)]
    if below.size:
        raise FitError(f"runs melted at Γ_f = {', '.join(f'{v:g}' for v in np.unique(below))}, at or below "
                       f"the held Γ_c = {gamma_c:g}: that law cannot describe them at any A")
    y = np.log(tau)
    melted = ~cens
    x = np.log(g[melted] - gamma_c)
    if nu is not None:
        resid = y[melted] + nu * x
        bounds, start = [(nu, nu), (-60.0, 60.0)], [nu, resid.mean()]
    else:
        # least squares through ln A: y − ln A = −ν x
        nu0 = float(np.clip(-np.dot(x, y[melted] - ln_a) / max(np.dot(x, x), 1e-12), 0.05, 50.0))
        resid = y[melted] - ln_a + nu0 * x
        bounds, start = [(1e-3, 50.0), (ln_a, ln_a)], [nu0, ln_a]
    # the held parameters also get bounds of zero width, so that a profile over the free one
    # (_profile_interval fixes only that one) keeps them held
    prob = _Problem(_PowerLaw, g, y, cens, [(gamma_c, gamma_c)] + bounds)
    s0 = math.log(max(resid.std(), 0.05))
    fixed = {0: gamma_c, 1: nu} if nu is not None else {0: gamma_c, 2: ln_a}
    nll, p = prob.minimise(np.array([gamma_c, *start, s0]), fixed=fixed)
    return prob, nll, p


def _bootstrap_p(fit: MeltingTimeFit, held: FixedShapeFit, stat: float, refit, n_bootstrap: int,
                 t_max_s, seed: int) -> None:
    """Fill ``held.p_bootstrap``: data sets drawn from the held law, each refitted free and by ``refit``
    (g, tau, cens) → held NLL, and their likelihood-ratio statistics compared with ``stat``."""
    g, tau, cens = fit.gamma_f, fit.tau_s, fit.censored
    if t_max_s is None:
        t_max_s = float(tau[cens].max()) if cens.any() else math.inf
    rng = np.random.default_rng(seed)
    stats_b = []
    for _ in range(n_bootstrap):
        gb, taub, censb = simulate_melting_times(rng, g, held.A, held.gamma_c, held.nu, held.sigma, t_max_s)
        try:
            free_b = fit_melting_time(gb, taub, censb, compute_ci=())
            nll_b = refit(gb, taub, censb)
        except FitError:
            continue
        stats_b.append(2.0 * (nll_b + free_b.log_likelihood))
    held.n_bootstrap = len(stats_b)
    if stats_b:
        held.p_bootstrap = (1 + sum(b >= stat for b in stats_b)) / (1 + len(stats_b))


def fit_time_scale(fit: MeltingTimeFit, gamma_c: float, nu: float, *, n_bootstrap: int = 0,
                   t_max_s=None, seed: int = 0) -> FixedShapeFit:
    """Refit ``fit``'s runs with Γ_c and ν held at the given values, A and σ free: is the runs' curve
    that shape at some time scale? See :class:`FixedShapeFit`.

    n_bootstrap  bootstrap data sets for ``p_bootstrap`` (0: none; each costs one free fit, ~0.3 s)
    t_max_s      the runs' duration, s, where the bootstrap censors: one for all, or (n,) one per run
                 of ``fit`` (a run stopped early censors sooner); default: the largest censored
                 bound of the runs, no censoring if none is censored

    Raises FitError when a run melted at a Γ_f ≤ gamma_c (the held law gives it an infinite time).
    """
    if not nu > 0:
        raise FitError(f"nu={nu!r}: the held exponent must be > 0")
    _, nll, p = _held_law(fit.gamma_f, fit.tau_s, fit.censored, gamma_c, nu=nu)
    stat = max(2.0 * (nll + fit.log_likelihood), 0.0)
    held = FixedShapeFit(held=("gamma_c", "nu"), gamma_c=float(gamma_c), nu=float(nu), A=math.exp(p[2]),
                         sigma=math.exp(p[3]), log_likelihood=-nll, p_value=float(stats.chi2.sf(stat, 2)))
    if n_bootstrap > 0:
        _bootstrap_p(fit, held, stat, lambda gb, tb, cb: _held_law(gb, tb, cb, gamma_c, nu=nu)[1],
                     n_bootstrap, t_max_s, seed)
    return held


def fit_exponent(fit: MeltingTimeFit, gamma_c: float, A: float, *, ci_level: float = 0.95,
                 n_bootstrap: int = 0, t_max_s=None, seed: int = 0) -> FixedShapeFit:
    """Refit ``fit``'s runs with Γ_c and A (s) held, ν and σ free: can the runs have the bench's
    threshold and time scale, and which exponent do they predict then? (Issue 9 calibrates Γ_c and A;
    ν is the prediction.) ``nu_ci`` is ν's profile interval under the held values; ``n_bootstrap``,
    ``t_max_s`` and ``seed`` as in :func:`fit_time_scale`. See :class:`FixedShapeFit`.

    Raises FitError when a run melted at a Γ_f ≤ gamma_c or A is not > 0.
    """
    if not A > 0:
        raise FitError(f"A={A!r}: the held time scale must be > 0 s")
    _check_ci_level(ci_level)
    ln_a = math.log(A)
    prob, nll, p = _held_law(fit.gamma_f, fit.tau_s, fit.censored, gamma_c, ln_a=ln_a)
    stat = max(2.0 * (nll + fit.log_likelihood), 0.0)
    crit = float(stats.chi2.ppf(ci_level, 1))
    nu_ci = _profile_interval(prob, p, nll, 1, 0.1 * max(p[1], 0.1), crit, *prob.bounds[1])
    held = FixedShapeFit(held=("gamma_c", "A"), gamma_c=float(gamma_c), nu=float(p[1]), A=float(A),
                         sigma=math.exp(p[3]), log_likelihood=-nll, p_value=float(stats.chi2.sf(stat, 2)),
                         nu_ci=nu_ci, ci_level=ci_level)
    if n_bootstrap > 0:
        _bootstrap_p(fit, held, stat, lambda gb, tb, cb: _held_law(gb, tb, cb, gamma_c, ln_a=ln_a)[1],
                     n_bootstrap, t_max_s, seed)
    return held


def _groups(group, n_runs: int):
    """(group names in the order first met, each run's index into them); FitError unless one label a run."""
    labels = list(np.asarray(group, dtype=object))
    if len(labels) != n_runs:
        raise FitError(f"group has {len(labels)} entries for {n_runs} runs: give one label per run")
    names = tuple(dict.fromkeys(labels))
    return names, np.array([names.index(v) for v in labels])


def _separate_log_likelihood(g, tau, cens, codes, n_groups: int, gamma_c_min: float) -> float | None:
    """Sum of the groups' own :func:`fit_melting_time` log-likelihoods; None where one cannot be fitted."""
    total = 0.0
    for k in range(n_groups):
        sel = codes == k
        try:
            total += fit_melting_time(g[sel], tau[sel], cens[sel], gamma_c_min=gamma_c_min,
                                      compute_ci=()).log_likelihood
        except FitError:
            return None
    return total


class _GroupedPowerLaw:
    """μ = ln A_k − ν ln(Γ − Γ_c) for a run of group k; parameters (Γ_c, ν, ln A_1 … ln A_K)."""

    def __init__(self, codes: np.ndarray, n_groups: int):
        self.onehot = np.eye(n_groups)[codes]

    def mu(self, p, g):
        mu, jac, active = _PowerLaw.mu(p[:3], g)
        mu = mu - p[2] + self.onehot @ p[2:]
        return mu, np.column_stack([jac[:, :2], self.onehot]), active


@dataclass
class CommonThresholdFit:
    """τ = A_k (Γ_f − Γ_c)^(−ν) over groups of runs that share Γ_c, ν and σ (one A_k per group).

    gamma_c, nu, sigma   maximum-likelihood values shared by the groups
    A                    {group: A_k, s}
    ci                   {"gamma_c", "nu"}: (lo, hi) profile-likelihood intervals (None: open side)
    log_likelihood       of the shared fit
    separate_log_likelihood, lr_p_value
                         the sum of the groups' own :func:`fit_melting_time` log-likelihoods and the
                         likelihood-ratio test of sharing (Γ_c, ν, σ) against them (χ² with 3 (K − 1)
                         degrees of freedom; small: the groups do not share a threshold and exponent);
                         None where a group cannot be fitted alone. The χ² law is asymptotic: with about
                         ten runs per group each group's own σ comes out too small and the test rejects
                         too often (three groups of 12 runs simulated from one shared law, 60 times:
                         13 % of p < 0.05, 7 % of p < 0.01), so read a p of a few 0.01 as weak evidence
    """

    gamma_c: float
    nu: float
    sigma: float
    A: dict
    ci: dict
    ci_level: float
    log_likelihood: float
    separate_log_likelihood: float | None
    lr_p_value: float | None
    n_runs: dict
    gamma_c_range: tuple[float, float]


def fit_common_threshold(gamma_f, tau_s, censored, group, *, gamma_c_min: float = 1.0,
                         ci_level: float = 0.95) -> CommonThresholdFit:
    """Fit one Γ_c, ν and σ to several groups of runs, each with its own time scale A_k.

    For sweeps that differ in a parameter believed to rescale time only (the twin's restitution,
    say): if they share the threshold, pooling them pins Γ_c better than any one sweep, and the
    likelihood-ratio test says whether sharing is consistent with the runs. Arguments as
    :func:`fit_melting_time`, plus ``group`` (n,): any hashable label per run.
    """
    g, tau, cens = _runs(gamma_f, tau_s, censored)
    names, codes = _groups(group, g.size)
    if len(names) < 2:
        raise FitError(f"only one group ({names[0]!r}): use fit_melting_time, or give two or more groups")
    melted = ~cens
    empty = [n for k, n in enumerate(names) if not np.any(melted & (codes == k))]
    if empty:
        raise FitError(f"groups {empty} have no melted run, so nothing fixes their time scale A: "
                       "run them longer or at larger Γ_f")
    if np.unique(g[melted]).size < 3:
        raise FitError("runs melted at fewer than 3 distinct Γ_f: Γ_c and ν need 3 or more")
    _check_ci_level(ci_level)
    g_top = _gamma_c_top(g, melted, gamma_c_min)
    K = len(names)
    y = np.log(tau)
    span = g_top - gamma_c_min
    prob = _Problem(_GroupedPowerLaw(codes, K), g, y, cens,
                    [(gamma_c_min, g_top - 1e-6 * span), (1e-3, 50.0)] + [(-60.0, 60.0)] * K)

    def start_at(gc):
        _, b, s = _ols_start(np.log(g[melted] - gc), y[melted])
        nu = max(-b, 1e-2)
        ln_a = [float(np.mean(y[melted & (codes == k)] + nu * np.log(g[melted & (codes == k)] - gc)))
                for k in range(K)]
        return np.array([gc, nu, *ln_a, math.log(s)])

    nll_min, p_hat = _fit_from_gamma_c_grid(prob, g_top, span, start_at)
    crit = float(stats.chi2.ppf(ci_level, 1))
    profile_grid = g_top - span * np.geomspace(1e-3, 1.0, 10)
    ci = {}
    for name, i in (("gamma_c", 0), ("nu", 1)):
        lo_b, hi_b = prob.bounds[i]
        ci[name] = _profile_interval(prob, p_hat, nll_min, i, 0.05 * (hi_b - lo_b) if i == 0 else 0.3,
                                     crit, lo_b, hi_b, None if i == 0 else profile_grid)
    separate = _separate_log_likelihood(g, tau, cens, codes, K, gamma_c_min)
    lr_p = None
    if separate is not None:
        stat = max(2 * (separate + nll_min), 0.0)
        lr_p = float(stats.chi2.sf(stat, 3 * (K - 1)))
    return CommonThresholdFit(
        gamma_c=float(p_hat[0]), nu=float(p_hat[1]), sigma=math.exp(p_hat[-1]),
        A={n: math.exp(p_hat[2 + k]) for k, n in enumerate(names)},
        ci=ci, ci_level=ci_level, log_likelihood=-nll_min, separate_log_likelihood=separate,
        lr_p_value=lr_p, n_runs={n: int(np.sum(codes == k)) for k, n in enumerate(names)},
        gamma_c_range=(float(gamma_c_min), g_top),
    )


class _ShiftedPowerLaw:
    """μ = ln A_k − ν ln(Γ − Γ_c,k) for a run of group k, with Γ_c,1 = Γ_c,0 + δ (δ held) and every
    further group its own Γ_c,k; parameters (Γ_c,0, Γ_c,2 … Γ_c,K−1, ν, ln A_0 … ln A_K−1)."""

    def __init__(self, codes: np.ndarray, n_groups: int, shift: float):
        self.codes, self.shift = codes, shift
        # the Γ_c parameter of each group: group 1 reads group 0's (shifted)
        self.gc_param = np.array([0, 0] + list(range(1, n_groups - 1)))[codes]
        self.n_gc = n_groups - 1
        self.onehot = np.eye(n_groups)[codes]
        self.gc_onehot = np.eye(self.n_gc)[self.gc_param]

    def mu(self, p, g):
        gc = p[:self.n_gc][self.gc_param] + self.shift * (self.codes == 1)
        nu = p[self.n_gc]
        active = g > gc
        dist = np.where(active, g - gc, 1.0)
        x = np.log(dist)
        mu = self.onehot @ p[self.n_gc + 1:] - nu * x
        d_gc = np.where(active, nu / dist, 0.0)[:, None] * self.gc_onehot
        return mu, np.column_stack([d_gc, -x, self.onehot]), active


class _FreeShiftPowerLaw:
    """:class:`_ShiftedPowerLaw` with the shift δ a parameter: (Γ_c,0, δ, Γ_c of the helpers, ν, ln A_k)."""

    def __init__(self, codes: np.ndarray, n_groups: int):
        self.held = _ShiftedPowerLaw(codes, n_groups, 0.0)
        self.changed = codes == 1

    def mu(self, p, g):
        self.held.shift = p[1]
        mu, jac, active = self.held.mu(np.delete(p, 1), g)
        # δ moves the changed sweep's threshold as Γ_c,0 does, and only that one
        return mu, np.column_stack([jac[:, :1], jac[:, 0] * self.changed, jac[:, 1:]]), active


@dataclass
class ThresholdShiftFit:
    """τ = A_k (Γ_f − Γ_c,k)^(−ν) over a base sweep and a changed one (halved friction, say) — and any
    further sweeps that only help pin ν — that share the exponent ν and the scatter σ, each with its
    own threshold and time scale A_k (s).

    groups           the base, the changed sweep, then the helpers
    gamma_c, A       {group: value}
    gamma_c_ci       {base, changed: (lo, hi)} profile-likelihood intervals of each one's own Γ_c
                     with ν shared (the shift free); None on a side that stays open
    A_ci             {base, changed: (lo, hi)} the same for their time scales A, s
    shift            Γ_c,changed − Γ_c,base, maximum likelihood
    shift_ci         (lo, hi) profile-likelihood interval of the shift at ``ci_level``; None on a side
                     that stays open within the range the runs allow
    p_no_shift       likelihood ratio of shift = 0 (χ²₁): small means the thresholds differ
    p_same_nu        likelihood ratio of the shared ν and σ against each group's own
                     :func:`fit_melting_time` (χ² with 2 (K − 1) degrees of freedom): small means the
                     exponents (or scatters) differ; None where a group cannot be fitted alone. Both are
                     asymptotic and reject too often with ten runs a group: tools/threshold_shift_size.py,
                     40 data sets from one law, 5 Γ_f × 2 runs a sweep, gives p of no shift < 0.05 in
                     10 % (the interval misses 0 as often) and p of a shared ν < 0.05 in 20 %, < 0.01 in 8 %
    """

    groups: tuple
    gamma_c: dict
    gamma_c_ci: dict
    A: dict
    A_ci: dict
    nu: float
    sigma: float
    shift: float
    shift_ci: tuple
    ci_level: float
    p_no_shift: float
    p_same_nu: float | None
    log_likelihood: float
    n_runs: dict


def fit_threshold_shift(gamma_f, tau_s, censored, group, *, gamma_c_min: float = 1.0,
                        ci_level: float = 0.95) -> ThresholdShiftFit:
    """How far a changed parameter moves Γ_c, with ν held common (the study: halving the cube–cube
    friction shifts Γ_c down and leaves ν unchanged). Arguments as :func:`fit_common_threshold`;
    in ``group`` the first label met is the base, the second the changed sweep; further labels are
    helpers: sweeps with their own Γ_c and A that share ν and σ, so that they pin ν (the base twin's
    curve, when the shift is measured between two sweeps that each reach only part of theirs).

    The shift δ is profiled: at each δ the rest is fitted with Γ_c,base searched on a grid (the
    likelihood has several valleys in Γ_c), each helper's Γ_c started from its own fit. Raises
    FitError when a group has no melted run or the runs melted at fewer than 3 distinct Γ_f.
    """
    g, tau, cens = _runs(gamma_f, tau_s, censored)
    names, codes = _groups(group, g.size)
    if len(names) < 2:
        raise FitError(f"1 group ({names[0]!r}): give two or more, the base and the changed sweep first")
    _check_ci_level(ci_level)
    K = len(names)
    melted = ~cens
    tops = []
    for k, name in enumerate(names):
        if not np.any(melted & (codes == k)):
            raise FitError(f"group {name!r} has no melted run, so nothing fixes its Γ_c and A: run it "
                           "longer or at larger Γ_f")
        tops.append(_gamma_c_top(g[codes == k], melted[codes == k], gamma_c_min))
    if np.unique(g[melted]).size < 3:
        raise FitError("runs melted at fewer than 3 distinct Γ_f: Γ_c and ν need 3 or more")
    helpers = range(2, K)
    helper_start = []
    for k in helpers:  # where each helper's threshold lies, from the helper alone
        sel = codes == k
        try:
            helper_start.append(fit_melting_time(g[sel], tau[sel], cens[sel], gamma_c_min=gamma_c_min,
                                                 compute_ci=()).gamma_c)
        except FitError:  # too few Γ_f of its own: start it where the base's fit would
            helper_start.append(0.5 * (gamma_c_min + tops[k]))
    y = np.log(tau)
    eps = 1e-6 * (max(tops) - gamma_c_min)
    shift_lo, shift_hi = gamma_c_min - tops[0] + eps, tops[1] - gamma_c_min - eps

    def problem(shift):
        """The likelihood with the shift held, and the range Γ_c,base may take then."""
        lo, hi = max(gamma_c_min, gamma_c_min - shift), min(tops[0], tops[1] - shift) - eps
        law = _ShiftedPowerLaw(codes, K, shift)
        prob = _Problem(law, g, y, cens, [(lo, hi)] + [(gamma_c_min, tops[k] - eps) for k in helpers]
                        + [(1e-3, 50.0)] + [(-60.0, 60.0)] * K)
        return prob, law, lo, hi

    def profile(shift):
        """(NLL minimum with the shift held, parameters (Γ_c,base, Γ_c of the helpers, ν, ln A_k, ln σ))."""
        prob, law, lo, hi = problem(shift)

        def start_at(gc):
            gcs = np.array([gc, *helper_start])
            run_gc = gcs[law.gc_param] + shift * (codes == 1)
            x = np.log(np.maximum(g[melted] - run_gc[melted], 1e-9))
            _, b, s = _ols_start(x, y[melted])
            nu = max(-b, 1e-2)
            ln_a = [float(np.mean((y[melted] + nu * x)[codes[melted] == k])) for k in range(K)]
            return np.array([*gcs, nu, *ln_a, math.log(s)])

        return _fit_from_gamma_c_grid(prob, hi, hi - lo, start_at)

    # the range's ends leave Γ_c,base no room, so the grid stops short of them
    grid = np.linspace(shift_lo, shift_hi, 27)[1:-1]
    values = np.array([profile(s)[0] for s in grid])
    i = int(np.argmin(values))
    res = optimize.minimize_scalar(lambda s: profile(s)[0], bounds=(grid[max(i - 1, 0)],
                                   grid[min(i + 1, grid.size - 1)]), method="bounded",
                                   options={"xatol": 1e-5})
    shift = float(res.x) if res.fun < values[i] else float(grid[i])
    nll_min, p = profile(shift)
    crit = float(stats.chi2.ppf(ci_level, 1))

    def excess(s):
        return profile(s)[0] - nll_min - crit / 2

    ci = []
    for outward in (np.flatnonzero(grid < shift)[::-1], np.flatnonzero(grid > shift)):
        inner, end = shift, None
        for j in outward:  # the grid's profile values are known: only the bracketing step is refined
            if values[j] - nll_min - crit / 2 > 0:
                end = float(optimize.brentq(excess, *sorted((inner, grid[j])), xtol=1e-6))
                break
            inner = grid[j]
        ci.append(end)
    def threshold_profile(k, c):
        """NLL minimum with Γ_c of group k (0 the base, 1 the changed sweep) held at c, the shift free:
        with both thresholds held the rest is a well-behaved censored regression, started from the
        best fit; the shift is searched on a grid (its profile may have several valleys) and refined."""
        if k == 0:  # the changed sweep's Γ_c = c + δ must stay in its range, and the other way round
            d_lo, d_hi = gamma_c_min - c, tops[1] - c
        else:
            d_lo, d_hi = c - tops[0], c - gamma_c_min

        def at(d):
            prob = problem(d)[0]
            gc0 = c if k == 0 else c - d
            start = p.copy()
            start[0] = gc0
            return prob.minimise(start, {0: gc0})[0]

        deltas = np.linspace(d_lo, d_hi, 19)[1:-1]
        vals = [at(d) for d in deltas]
        j = int(np.argmin(vals))
        res = optimize.minimize_scalar(at, bounds=(deltas[max(j - 1, 0)], deltas[min(j + 1, len(vals) - 1)]),
                                       method="bounded", options={"xatol": 1e-5})
        return min(float(res.fun), vals[j])

    def threshold_ci(k, c_hat):
        def excess(c):
            return threshold_profile(k, c) - nll_min - crit / 2

        out = []
        for direction, bound in ((-1, gamma_c_min), (1, tops[k])):
            inner, step, end = c_hat, 0.02, None
            for _ in range(40):
                c = inner + direction * step
                last = (c - bound) * direction >= 0
                if last:
                    c = bound - direction * eps
                if excess(c) > 0:
                    end = float(optimize.brentq(excess, *sorted((inner, c)), xtol=1e-5))
                    break
                if last:
                    break
                inner, step = c, step * 1.6
            out.append(end)
        return tuple(out)

    gc0 = float(p[0])
    gamma_c_ci = {names[0]: threshold_ci(0, gc0), names[1]: threshold_ci(1, gc0 + shift)}
    # the time scales' intervals: the shift a parameter like the others, Γ_c,base searched globally
    free = _Problem(_FreeShiftPowerLaw(codes, K), g, y, cens,
                    [(gamma_c_min, tops[0] - eps), (shift_lo, shift_hi)]
                    + [(gamma_c_min, tops[k] - eps) for k in helpers] + [(1e-3, 50.0)] + [(-60.0, 60.0)] * K)
    p_free = np.insert(p, 1, shift)
    gc_grid = tops[0] - (tops[0] - gamma_c_min) * np.geomspace(1e-3, 1.0, 10)
    A_ci = {}
    for k in (0, 1):
        i = K + 1 + k
        lo, hi = _profile_interval(free, p_free, nll_min, i, 0.3, crit, -60.0, 60.0, gc_grid)
        A_ci[names[k]] = tuple(None if v is None else math.exp(v) for v in (lo, hi))
    p_no_shift = float(stats.chi2.sf(max(2 * (profile(0.0)[0] - nll_min), 0.0), 1))
    separate = _separate_log_likelihood(g, tau, cens, codes, K, gamma_c_min)
    p_same_nu = (None if separate is None
                 else float(stats.chi2.sf(max(2 * (separate + nll_min), 0.0), 2 * (K - 1))))
    n_gc = K - 1
    gcs = [gc0, gc0 + shift, *map(float, p[1:n_gc])]
    return ThresholdShiftFit(
        groups=names, gamma_c=dict(zip(names, gcs, strict=True)), gamma_c_ci=gamma_c_ci, A_ci=A_ci,
        A={n: math.exp(p[n_gc + 1 + k]) for k, n in enumerate(names)}, nu=float(p[n_gc]),
        sigma=math.exp(p[-1]), shift=shift, shift_ci=tuple(ci), ci_level=ci_level, p_no_shift=p_no_shift,
        p_same_nu=p_same_nu, log_likelihood=-nll_min,
        n_runs={n: int(np.sum(codes == k)) for k, n in enumerate(names)},
    )


@dataclass(frozen=True)
class PairedSignTest:
    """Which of two sweeps melts sooner, run by run, with no law assumed (:func:`paired_sign_test`).

    n_pairs          pairs given
    sooner_changed   pairs whose changed run melted before its base run (or the base run's bound)
    sooner_base      pairs whose base run melted first
    undecided        pairs that cannot be ordered: both runs bounds, or one melted after the other's bound
    p_value          exact two-sided binomial p of the decided pairs, each sooner with probability 1/2
    """

    n_pairs: int
    sooner_changed: int
    sooner_base: int
    p_value: float

    @property
    def undecided(self) -> int:
        return self.n_pairs - self.sooner_changed - self.sooner_base


def paired_sign_test(tau_base_s, censored_base, tau_changed_s, censored_changed) -> PairedSignTest:
    """Sign test of pairs of runs at one Γ_f (a base run and a changed one, e.g. halved friction, paired
    beforehand — by seed — not by outcome): under "the change does nothing" each decided pair's changed
    run melts first with probability 1/2. A censored run (τ a lower bound, s) still orders a pair when
    the other run melted before its bound; the test stays exact when the runs were stopped for reasons
    that do not depend on how they would have gone on. It assumes the two runs of a pair independent: a
    shared seed shares only the small initial velocities, and we expect (not measured) the layer's
    chaotic impacts to erase them long before it melts."""
    a, ca, b, cb = (np.atleast_1d(np.asarray(x)) for x in (tau_base_s, censored_base, tau_changed_s,
                                                            censored_changed))
    if not (a.shape == ca.shape == b.shape == cb.shape) or a.ndim != 1:
        raise FitError(f"paired_sign_test: the four arrays must be one entry per pair, equally long; got "
                       f"shapes {a.shape}, {ca.shape}, {b.shape}, {cb.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(a > 0) and np.all(b > 0)):
        raise FitError("paired_sign_test: melting times and bounds must be finite and > 0 s")
    ca, cb = ca.astype(bool), cb.astype(bool)
    changed_first = ~cb & (b < a)  # b melted before a melted, or before a's bound
    base_first = ~ca & (a < b)
    k, m = int(changed_first.sum()), int(base_first.sum())
    p = float(stats.binomtest(k, k + m, 0.5).pvalue) if k + m else 1.0
    return PairedSignTest(n_pairs=int(a.size), sooner_changed=k, sooner_base=m, p_value=p)


def simulate_melting_times(rng, gamma_f, A, gamma_c, nu, sigma, t_max_s):
    """Synthetic runs from the model of :func:`fit_melting_time`, for tests and worked examples.

    rng       numpy Generator; gamma_f (n,) Γ_f of each run; A (s), gamma_c, nu the law;
    sigma     log-normal scatter; t_max_s run duration, s (one for all, or (n,) one per run): runs not
              melted by then are censored
    Returns (gamma_f, tau_s, censored): tau_s is the melting time, or the run's t_max_s where censored.
    """
    g = np.asarray(gamma_f, dtype=float)
    t_max = np.broadcast_to(np.asarray(t_max_s, dtype=float), g.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        median = np.where(g > gamma_c, A * np.abs(g - gamma_c) ** (-nu), np.inf)
    tau = median * np.exp(sigma * rng.standard_normal(g.size))
    censored = tau > t_max
    return g, np.where(censored, t_max, tau), censored


# ------------------------------------------------------------ JMAK ------------------------------------


@dataclass
class JMAKFit:
    """Φ_s(t) = 1 for t < t0, exp(−(k (t − t0))^γ) after.

    k (1/s), t0 (s), gamma (Avrami exponent; 1 when fixed), stderr {k, t0, gamma} (gamma's is 0 when
    fixed, t0's when the onset was held), rms residual of Φ_s, n points.
    """

    k: float
    t0: float
    gamma: float
    stderr: dict
    rms: float
    n: int
    gamma_free: bool

    def __call__(self, t_s) -> np.ndarray:
        return _jmak(np.asarray(t_s, dtype=float), self.k, self.t0, self.gamma)

    def to_dict(self) -> dict:
        return {"k": self.k, "t0": self.t0, "gamma": self.gamma, "stderr": dict(self.stderr), "rms": self.rms,
                "n": self.n, "gamma_free": self.gamma_free}


def _jmak(t, k, t0, gamma):
    s = np.maximum(t - t0, 0.0)
    return np.exp(-((k * s) ** gamma))


def fit_jmak(t_s, phi_s, gamma_free: bool = True, *, t0_s: float | None = None,
             min_decay: float = 0.2) -> JMAKFit:
    """Least-squares fit of the JMAK law to a solid-fraction series.

    t_s        (n,) times, s, strictly increasing
    phi_s      (n,) solid fraction, in [0, 1]
    gamma_free fit the Avrami exponent γ (True) or fix γ = 1 (False)
    t0_s       hold the onset at this time (s) instead of fitting it (its stderr is then 0): t0_s = 0 is
               the general JMAK law counted from the quench, φ = 1 − exp(−(k t)^γ) — which fixes γ where
               a decay with no plateau before it lets a free onset and γ trade off
    min_decay  Φ_s must fall below 1 − min_decay somewhere, or there is no decay to fit
    """
    t = np.asarray(t_s, dtype=float)
    phi = np.asarray(phi_s, dtype=float)
    if t.ndim != 1 or phi.ndim != 1 or t.size != phi.size:
        raise FitError(f"t_s and phi_s must be 1-D arrays of equal length; got shapes {t.shape}, {phi.shape}")
    # the free parameters in order: k, then t0 unless held, then γ when free
    names = ["k"] + (["t0"] if t0_s is None else []) + (["gamma"] if gamma_free else [])
    n_par = len(names)
    if t.size < n_par + 2:
        raise FitError(f"{t.size} samples: the JMAK fit needs at least {n_par + 2}; record Φ_s more often")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(phi))):
        raise FitError("t_s or phi_s holds NaN or infinite values; drop those samples")
    if np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise FitError(f"t_s must increase strictly; t_s[{i + 1}]={t[i + 1]} follows t_s[{i}]={t[i]}")
    if np.any((phi < -1e-9) | (phi > 1 + 1e-9)):
        raise FitError("phi_s must lie in [0, 1] (a solid fraction)")
    if phi.min() > 1 - min_decay:
        raise FitError(
            f"Φ_s never decays: its lowest value is {phi.min():.3g}, above {1 - min_decay:g}; the crystal "
            "has not started to melt in this series — run longer or at larger Γ_f"
        )
    decayed = np.flatnonzero(phi < 1 - min_decay / 2)
    if decayed.size < 2:
        raise FitError("Φ_s has fewer than 2 samples inside its decay; record Φ_s more often during melting")

    def unpack(p):
        v = dict(zip(names, p, strict=True))
        return v["k"], v.get("t0", t0_s), v.get("gamma", 1.0)

    def residual(p):
        return _jmak(t, *unpack(p)) - phi

    span = t[-1] - t[0]
    t_half = t[int(np.flatnonzero(phi <= 0.5 * (1 + phi.min()))[0])]
    if t0_s is not None and not (math.isfinite(t0_s) and t0_s < t_half):
        raise FitError(f"t0_s={t0_s!r}: the onset held must come before Φ_s has fallen halfway "
                       f"(at t = {t_half:.4g} s)")
    lower, upper = {"t0": t[0] - span, "gamma": 0.05}, {"t0": t[-1], "gamma": 20.0}
    best = None
    for t0 in (np.linspace(t[0], t_half, 8)[:-1] if t0_s is None else [t0_s]):
        k0 = 1.0 / max(t_half - t0, 1e-9 * max(span, 1.0)) * 0.7
        p0 = [{"k": k0, "t0": t0, "gamma": 1.0}[n] for n in names]
        lo = [0.0] + [lower[n] for n in names[1:]]
        hi = [np.inf] + [upper[n] for n in names[1:]]
        res = optimize.least_squares(residual, p0, bounds=(lo, hi), method="trf", x_scale="jac")
        if best is None or res.cost < best.cost:
            best = res
    k, t0, gamma = unpack(best.x)
    dof = max(t.size - n_par, 1)
    s2 = 2 * best.cost / dof
    jtj = best.jac.T @ best.jac
    try:
        cov = np.linalg.inv(jtj) * s2
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(jtj) * s2
    err = dict(zip(names, np.sqrt(np.abs(np.diag(cov))), strict=True))
    return JMAKFit(
        k=float(k),
        t0=float(t0),
        gamma=float(gamma),
        stderr={n: float(err.get(n, 0.0)) for n in ("k", "t0", "gamma")},
        rms=float(math.sqrt(2 * best.cost / t.size)),
        n=int(t.size),
        gamma_free=gamma_free,
    )
