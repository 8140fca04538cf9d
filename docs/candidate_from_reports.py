"""τ_m(Γ_f) of the calibration candidate, one figure for several pooled sets of runs (e.g. full against
halved cube–cube friction), from the run tables of generated melting reports — for sweeps whose stores
are gone, each set's runs spread over many reports (joined by "+", as in bench_shape_from_reports.py).

    .venv/bin/python docs/candidate_from_reports.py --out docs/figures/candidate_kn96k_30x30.png \
        "full friction, μ_m 0.47=<reports joined by +>" "halved friction, μ_m 0.235=<reports joined by +>"

Draws each set's runs (melted: dots; not melted: ▲ at the bound), its censored fit with its 95 % band and
the bench's law; prints per set its own fit (95 % profile intervals) and, with the bench's Γ_c and A held
(twin.fits.fit_exponent — issue 9 calibrates Γ_c and A, ν is the prediction), its ν, as Markdown.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_shape_from_reports import pooled_runs  # noqa: E402  (puts the repo on sys.path)
from melting_report import EXPERIMENT, fmt_ci  # noqa: E402

from twin.fits import FitError, fit_exponent, fit_melting_time  # noqa: E402

COLORS = ("tab:blue", "tab:green", "tab:purple", "tab:brown")


def parse_set(text: str) -> tuple[str, str]:
    label, sep, reports = text.rpartition("=")
    if not sep or not label or not reports:
        raise argparse.ArgumentTypeError(f"{text!r}: give LABEL=REPORT[+REPORT…]")
    return label, reports


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sets", nargs="+", type=parse_set, help="LABEL=REPORT[+REPORT…], one per set of runs")
    ap.add_argument("--out", type=Path, required=True, help="the figure (PNG)")
    ap.add_argument("--title", default="", help="a line above the figure")
    args = ap.parse_args(argv)
    if len(args.sets) > len(COLORS):
        ap.error(f"at most {len(COLORS)} sets")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    e = EXPERIMENT
    print("| set | runs (censored) | Γ_f | own fit: Γ_c | ν | A, s | bench's Γ_c, A held: ν; p χ² |")
    print("|---|---|---|---|---|---|---|")
    g_all, tau_all = [], []
    for (label, reports), color in zip(args.sets, COLORS, strict=False):
        g, tau, cens, _, _ = pooled_runs(reports)
        g_all.append(g)
        tau_all.append(tau)
        ax.plot(g[~cens], tau[~cens], "o", color=color, alpha=0.8, label=f"{label}: melted ({(~cens).sum()})")
        ax.plot(g[cens], tau[cens], "^", color=color, mfc="none", ms=8,
                label=f"{label}: not melted, τ > bound ({cens.sum()})")
        grid_f = ", ".join(f"{x:g}" for x in np.unique(g))
        try:
            fit = fit_melting_time(g, tau, cens, compute_ci=("gamma_c", "nu", "A"))
            held = fit_exponent(fit, e["gamma_c"], e["A"])
        except FitError as exc:
            print(f"| {label} | {g.size} ({cens.sum()}) | {grid_f} | no fit: {exc} | | | |")
            continue
        start = max(fit.gamma_c + 0.01, g.min() - 0.1)
        grid = np.linspace(start, g.max() + 0.05, 200)
        med, lo, hi = fit.curve(grid)
        ax.plot(grid, med, "-", color=color,
                label=f"{label}: fit {fit.A:.3g} (Γ_f − {fit.gamma_c:.3g})^−{fit.nu:.2g}")
        ax.fill_between(grid, lo, np.where(np.isfinite(hi), hi, np.nan), color=color, alpha=0.12)
        print(f"| {label} | {g.size} ({cens.sum()}) | {grid_f} | "
              f"{fit.gamma_c:.3g} {fmt_ci(fit.ci['gamma_c'])} | {fit.nu:.2g} {fmt_ci(fit.ci['nu'], 2)} | "
              f"{fit.A:.3g} {fmt_ci(fit.ci['A'])} | "
              f"{held.nu:.3g} {fmt_ci(held.nu_ci)}; {held.p_value:.2g} |")
    g_all = np.concatenate(g_all)
    grid = np.linspace(max(g_all.min() - 0.1, e["gamma_c"] + 0.02), g_all.max() + 0.05, 200)
    ax.plot(grid, e["A"] * (grid - e["gamma_c"]) ** -e["nu"], ":", color="0.4",
            label=f"bench: {e['A']:g} (Γ_f − {e['gamma_c']:g})^−{e['nu']:g}")
    ax.set_yscale("log")
    # a band whose Γ_c interval is open below runs to τ → ∞ near the threshold: keep the runs in view
    tau_all = np.concatenate(tau_all)
    ax.set_ylim(tau_all.min() / 3, tau_all.max() * 10)
    ax.set_xlabel("Γ_f")
    ax.set_ylabel("τ_m, s")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6.5, loc="upper right")
    if args.title:
        ax.set_title(args.title, fontsize=9)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    plt.close(fig)
    print(f"\nfigure: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
