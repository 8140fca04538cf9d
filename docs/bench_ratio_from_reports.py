"""Where along Γ_f a twin setting departs from the bench's law τ_m = A (Γ_f − Γ_c)^−ν (Γ_c 3.225,
ν 1.8, A 2.5 s): per Γ_f, the median τ_m of a pool of report run tables, the law's τ_m, their ratio,
and the exponent the bench's Γ_c and A would need to pass through that median. A fit (see
bench_shape_from_reports.py) says whether a law holds; this says which Γ_f pull it away.

    .venv/bin/python docs/bench_ratio_from_reports.py @e099-kn24k @e099-kn96k

Arguments as bench_shape_from_reports.py's ("a.md", "a.md+b.md", "@NAME" of docs/pools.json). Prints a
Markdown table. Near Γ_f = Γ_c + 1 the law gives A whatever ν is, so no exponent is printed there: that
row's ratio is the test of A alone.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_shape_from_reports import pooled_runs  # noqa: E402  (puts the repo on sys.path)
from melting_report import EXPERIMENT  # noqa: E402

# |ln(Γ_f − Γ_c)| below this: the law's τ_m is within e^(±0.15·ν) of A for any ν, so an exponent from
# that point says nothing.
MIN_LOG_DISTANCE = 0.15


def censored_median(tau_s: np.ndarray, censored: np.ndarray) -> tuple[float, bool]:
    """The median of τ_m (s) over runs some of which only bound it from below, and whether that median
    is itself only a lower bound: it is, when a bound lies at or below the upper of the middle values
    (the middle one for an odd count), for that run's τ_m may lie anywhere above and move the median up;
    bounds above it cannot move it."""
    tau_s, censored = np.asarray(tau_s, float), np.asarray(censored, bool)
    if tau_s.size == 0 or tau_s.shape != censored.shape:
        raise ValueError(f"need one censored flag per τ_m and at least one run (got {tau_s.shape}, "
                         f"{censored.shape})")
    upper_middle = np.sort(tau_s)[tau_s.size // 2]
    return float(np.median(tau_s)), bool(np.any(censored & (tau_s <= upper_middle)))


def bench_law_s(gamma_f: float) -> float:
    """The bench's τ_m at ``gamma_f`` in s (infinite at and below its Γ_c)."""
    d = gamma_f - EXPERIMENT["gamma_c"]
    return math.inf if d <= 0 else EXPERIMENT["A"] * d ** -EXPERIMENT["nu"]


def exponent_through(gamma_f: float, tau_s: float) -> float | None:
    """ν with which A (Γ_f − Γ_c)^−ν, the bench's Γ_c and A held, passes through τ_m = ``tau_s`` (s);
    None where Γ_f is at or below Γ_c or too near Γ_c + 1 to tell (MIN_LOG_DISTANCE)."""
    d = gamma_f - EXPERIMENT["gamma_c"]
    if d <= 0 or abs(math.log(d)) < MIN_LOG_DISTANCE:
        return None
    return math.log(tau_s / EXPERIMENT["A"]) / -math.log(d)


def rows(arg: str) -> list[str]:
    g, tau, cens, _, _ = pooled_runs(arg)
    out = []
    for gamma_f in np.unique(g):
        at = g == gamma_f
        median, bound = censored_median(tau[at], cens[at])
        law = bench_law_s(gamma_f)
        nu = exponent_through(gamma_f, median)
        ge = "≥ " if bound else ""
        # beyond Γ_c + 1 a longer τ_m needs a smaller ν: a bound on τ_m bounds ν from above there
        nu_ge = "" if not bound else "≥ " if gamma_f < EXPERIMENT["gamma_c"] + 1 else "≤ "
        out.append(f"| {arg} | {gamma_f:g} | {at.sum()} ({cens[at].sum()}) | {ge}{median:.3g} | {law:.3g} | "
                   f"{ge}{median / law:.2f} | {'—' if nu is None else nu_ge + f'{nu:.2f}'} |")
    return out


def main(paths: list[str]) -> int:
    if not paths:
        print(__doc__)
        return 2
    print("| pool | Γ_f | runs (censored) | median τ_m, s | bench's law, s | twin / bench | ν through it, "
          "bench's Γ_c and A held |")
    print("|---|---|---|---|---|---|---|")
    for p in paths:
        print("\n".join(rows(p)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
