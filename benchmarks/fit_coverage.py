"""Coverage and bias of the censored power-law fit of τ_m(Γ_f), on synthetic runs of known law.

Each repetition draws one "campaign" like the study's (defaults): 5 realizations at each of 9 Γ_f (one
of them below Γ_c), τ log-normal around A (Γ_f − Γ_c)^(−ν) with scatter σ = 0.3, runs stopped at t_max = 220 s
(so the runs near Γ_c are censored). It is fitted three ways:

* censored   — the fit as shipped (censored runs as lower bounds);
* dropped    — the censored runs thrown away;
* as_melted  — the censored runs treated as if they had melted at t_max.

Reported: how often the 95 % profile-likelihood intervals of Γ_c and ν hold the truth (with the
binomial uncertainty of that fraction), and the bias of ν and Γ_c for each way, against the median
standard error of the shipped fit.

    .venv/bin/python benchmarks/fit_coverage.py            # 400 repetitions, 2 worker processes
    .venv/bin/python benchmarks/fit_coverage.py --reps 200 --workers 1
    .venv/bin/python benchmarks/fit_coverage.py --reps 200 --sigma 0.5 --realizations 3 \
        --out benchmarks/results/fit_coverage_sparse.json      # a harder, sparser campaign

Writes benchmarks/results/fit_coverage.json.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import platform
import time
from pathlib import Path

import numpy as np

TRUE = {"A": 2.5, "gamma_c": 3.225, "nu": 1.8}
SIGMA = 0.3
T_MAX = 220.0
LEVELS = [3.20, 3.26, 3.28, 3.30, 3.33, 3.36, 3.40, 3.45, 3.50]
REALIZATIONS = 5


def one(job: tuple[int, float, int]) -> dict:
    from twin.fits import FitError, fit_melting_time, simulate_melting_times

    seed, sigma, realizations = job
    rng = np.random.default_rng(seed)
    g, tau, cens = simulate_melting_times(rng, np.repeat(LEVELS, realizations), TRUE["A"], TRUE["gamma_c"],
                                          TRUE["nu"], sigma, T_MAX)
    out = {"seed": seed, "n_censored": int(cens.sum())}
    t0 = time.perf_counter()
    try:
        fit = fit_melting_time(g, tau, cens, compute_ci=("gamma_c", "nu"))
    except FitError as exc:
        out["error"] = str(exc)
        return out
    out["seconds"] = time.perf_counter() - t0
    out["censored"] = {"gamma_c": fit.gamma_c, "nu": fit.nu, "A": fit.A, "sigma": fit.sigma,
                       "se_gamma_c": fit.stderr["gamma_c"], "se_nu": fit.stderr["nu"],
                       "ci_gamma_c": list(fit.ci["gamma_c"]), "ci_nu": list(fit.ci["nu"])}
    for name, (gg, tt, cc) in (("dropped", (g[~cens], tau[~cens], cens[~cens])),
                               ("as_melted", (g, tau, np.zeros_like(cens)))):
        try:
            f = fit_melting_time(gg, tt, cc, compute_ci=())
            out[name] = {"gamma_c": f.gamma_c, "nu": f.nu}
        except FitError as exc:
            out[name] = {"error": str(exc)}
    return out


def covers(ci, value) -> bool:
    lo, hi = ci
    return (lo is None or lo <= value) and (hi is None or value <= hi)


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return c - h, c + h


def summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if "censored" in r]
    n = len(ok)
    summary = {"repetitions": len(rows), "fitted": n, "refused": len(rows) - n}
    for name in ("gamma_c", "nu"):
        k = sum(covers(r["censored"][f"ci_{name}"], TRUE[name]) for r in ok)
        lo, hi = wilson(k, n)
        summary[f"coverage_{name}"] = {"fraction": k / n, "hits": k, "wilson95": [lo, hi],
                                       "within_90_98": 0.90 <= k / n <= 0.98}
    se_nu = float(np.median([r["censored"]["se_nu"] for r in ok]))
    se_gc = float(np.median([r["censored"]["se_gamma_c"] for r in ok]))
    summary["median_se"] = {"nu": se_nu, "gamma_c": se_gc}
    for way in ("censored", "dropped", "as_melted"):
        vals = [r[way] for r in ok if "error" not in r[way]]
        nu = np.array([v["nu"] for v in vals])
        gc = np.array([v["gamma_c"] for v in vals])
        summary[way] = {
            "n": len(vals),
            "bias_nu": float(nu.mean() - TRUE["nu"]),
            "bias_nu_sem": float(nu.std(ddof=1) / math.sqrt(nu.size)),
            "median_bias_nu": float(np.median(nu) - TRUE["nu"]),
            "bias_gamma_c": float(gc.mean() - TRUE["gamma_c"]),
            "median_bias_gamma_c": float(np.median(gc) - TRUE["gamma_c"]),
            "nu_bias_within_median_se": bool(abs(nu.mean() - TRUE["nu"]) < se_nu),
        }
    summary["median_fit_seconds"] = float(np.median([r["seconds"] for r in ok]))
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=400)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=20261213)
    parser.add_argument("--sigma", type=float, default=SIGMA, help="log-normal scatter of τ")
    parser.add_argument("--realizations", type=int, default=REALIZATIONS, help="runs per Γ_f")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "fit_coverage.json")
    args = parser.parse_args()
    seeds = [(args.seed + i, args.sigma, args.realizations) for i in range(args.reps)]
    t0 = time.perf_counter()
    if args.workers > 1:
        with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
            rows = pool.map(one, seeds, chunksize=4)
    else:
        rows = [one(s) for s in seeds]
    summary = summarise(rows)
    result = {
        "benchmark": "fit_coverage",
        "design": {"true": TRUE, "sigma": args.sigma, "t_max_s": T_MAX, "gamma_f_levels": LEVELS,
                   "realizations_per_level": args.realizations, "ci_level": 0.95, "seed0": args.seed},
        "summary": summary,
        "wall_seconds": time.perf_counter() - t0,
        "machine": {"python": platform.python_version(), "cpu_count": multiprocessing.cpu_count(),
                    "workers": args.workers},
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(json.dumps(summary, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
