"""How often twin.fits.fit_threshold_shift's asymptotic tests reject a true null at the design of the
halved-friction sweeps: 5 Γ_f (3.3 … 4.2) × 2 runs per sweep, censored at 220 s, both sweeps drawn from
one law (A 6.5 s, Γ_c 3.09, ν 3.1, σ 0.3: the (0.004, 0.98) base fit), so no shift and the same ν.

    .venv/bin/python tools/threshold_shift_size.py 40     # data sets; ~6 s each on one core

Prints the fraction of p < 0.05 and < 0.01 for each test and how often the shift's 95 % interval holds 0.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from twin.fits import FitError, fit_threshold_shift, simulate_melting_times  # noqa: E402

LEVELS = np.repeat([3.3, 3.45, 3.6, 3.9, 4.2], 2)
LAW = dict(A=6.5, gamma_c=3.09, nu=3.1, sigma=0.3, t_max_s=220.0)


def main(args: list[str]) -> int:
    n = int(args[0]) if args else 40
    p_shift, p_nu, covers = [], [], []
    for i in range(n):
        rng = np.random.default_rng(1000 + i)
        g, tau, cens = (np.concatenate(c) for c in zip(*(simulate_melting_times(rng, LEVELS, **LAW)
                                                          for _ in range(2)), strict=True))
        try:
            fit = fit_threshold_shift(g, tau, cens, ["base"] * LEVELS.size + ["changed"] * LEVELS.size)
        except FitError as exc:
            print(f"data set {i}: no fit ({exc})")
            continue
        lo, hi = fit.shift_ci
        p_shift.append(fit.p_no_shift)
        p_nu.append(np.nan if fit.p_same_nu is None else fit.p_same_nu)
        covers.append((lo is None or lo < 0) and (hi is None or hi > 0))
    p_shift, p_nu = np.array(p_shift), np.array(p_nu)
    print(f"{p_shift.size} data sets: p of no shift < 0.05 in {np.mean(p_shift < 0.05):.0%}, < 0.01 in "
          f"{np.mean(p_shift < 0.01):.0%}; the shift's 95 % interval holds 0 in {np.mean(covers):.0%}; "
          f"p of a shared ν < 0.05 in {np.nanmean(p_nu < 0.05):.0%}, < 0.01 in {np.nanmean(p_nu < 0.01):.0%}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
