"""The bench-shape test (twin.fits.fit_time_scale: Γ_c = 3.225 and ν = 1.8 held, A free) and the
calibration test (twin.fits.fit_exponent: Γ_c = 3.225 and A = 2.5 s held, ν free — issue 9 calibrates
Γ_c and A, ν is the prediction) on the run tables of generated melting reports — for sweeps whose store
is gone (each report lists its runs).

    .venv/bin/python docs/bench_shape_from_reports.py docs/melting_e096_m016.md docs/melting_m016.md

Prints, per report, the free fit (95 % profile intervals) and the two held ones as a Markdown table row.
Reports joined by "+" (a.md+b.md) are pooled into one fit: one sweep whose runs sit in two stores;
"@NAME" is a named pool of docs/pools.json (`… @e099-kn96k @e099-kn96k-mu0235`).

``--later S`` first adds S seconds to every τ_m and bound: how the fits would read if the bench timed
melting S s after the twin's criterion does (docs/liquid_tail.py measures how much later the twin's Φ_s
settles at its liquid level).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from melting_report import EXPERIMENT, fmt_ci, fmt_p_bootstrap  # noqa: E402  (puts the repo on sys.path)

from twin.fits import FitError, fit_exponent, fit_melting_time, fit_time_scale  # noqa: E402

# | run | Γ_f | real. | seed | lattice | preset | duration | status | τ_m (or "> bound (censored)") | …
# A run stopped before its end shows "interrupted at t s" and, where the report counted it
# (--count-stopped), its bound.
ROW = re.compile(r"^\| \d+ \| ([\d.]+) \| \d+ \| (\d+) \| \d+ \| \w+ \| ([\d.]+)[^|]* \| "
                 r"(?:completed|interrupted at [\d.]+ s) \| (> )?([\d.]+)")
N_BOOTSTRAP = 199
POOLS = Path(__file__).resolve().parent / "pools.json"


def report_runs(path: Path):
    """(Γ_f, τ_m or its lower bound in s, censored, horizon in s, seed) of the runs in a report's run
    table that count: the completed ones and those stopped and counted as censored. The horizon is where
    the bootstrap censors a run: a censored run at its bound, a melted one at its duration."""
    rows = [m for m in map(ROW.match, path.read_text().splitlines()) if m]
    if not rows:
        raise ValueError(f"{path}: no completed (or counted stopped) runs in a melting_report.py run table")
    tau = np.array([float(m[5]) for m in rows])
    cens = np.array([m[4] is not None for m in rows])
    return (np.array([float(m[1]) for m in rows]), tau, cens,
            np.where(cens, tau, [float(m[3]) for m in rows]), np.array([int(m[2]) for m in rows]))


def named_pools() -> dict[str, list[Path]]:
    """docs/pools.json's pools: name → the reports fitted as one (keys starting with "_" are notes)."""
    pools = json.loads(POOLS.read_text())
    return {name: [POOLS.parent / r for r in reports] for name, reports in pools.items()
            if not name.startswith("_")}


def pool_reports(arg: str) -> list[Path]:
    """The reports ``arg`` names: "a.md", "a.md+b.md", or "@NAME", a pool of docs/pools.json."""
    if arg.startswith("@"):
        pools = named_pools()
        if arg[1:] not in pools:
            raise SystemExit(f"no pool {arg} in {POOLS}; its pools: {', '.join(f'@{k}' for k in pools)}")
        return pools[arg[1:]]
    return [Path(p) for p in arg.split("+")]


def pooled_runs(arg: str):
    """report_runs of the reports in ``arg`` (see pool_reports), concatenated."""
    parts = [report_runs(p) for p in pool_reports(arg)]
    return tuple(np.concatenate(c) for c in zip(*parts, strict=True))


def fit_row(label: str, g, tau, cens, horizon_s) -> str:
    """The free fit and the two held ones of runs (Γ_f, τ_m or bound in s, censored, the bootstrap's
    horizon in s) as one Markdown table row."""
    try:
        fit = fit_melting_time(g, tau, cens, compute_ci=("gamma_c", "nu", "A"))
        shape = fit_time_scale(fit, EXPERIMENT["gamma_c"], EXPERIMENT["nu"], n_bootstrap=N_BOOTSTRAP,
                               t_max_s=horizon_s)
        target = fit_exponent(fit, EXPERIMENT["gamma_c"], EXPERIMENT["A"], n_bootstrap=N_BOOTSTRAP,
                              t_max_s=horizon_s)
    except FitError as exc:
        return f"| {label} | {g.size} ({cens.sum()}) | no fit: {exc} | | |"
    return (f"| {label} | {g.size} ({cens.sum()}) | {fit.gamma_c:.3g} {fmt_ci(fit.ci['gamma_c'])}, "
            f"{fit.nu:.2g} {fmt_ci(fit.ci['nu'], 2)}, {fit.A:.3g} s {fmt_ci(fit.ci['A'])} | "
            f"{shape.A:.3g} s, {shape.sigma:.2g}; {shape.p_value:.2g}, {fmt_p_bootstrap(shape)} | "
            f"{target.nu:.3g} {fmt_ci(target.nu_ci, 3)}, {target.sigma:.2g}; {target.p_value:.2g}, "
            f"{fmt_p_bootstrap(target)} |")


def main(argv: list[str]) -> int:
    later_s = 0.0
    if argv[:1] == ["--later"]:
        try:
            later_s = float(argv[1])
        except (IndexError, ValueError):
            raise SystemExit("--later S: S must be a number of seconds, e.g. --later 1.5") from None
        if not 0.0 <= later_s < 1e3:
            raise SystemExit(f"--later {argv[1]}: allowed 0 ≤ S < 1000 s")
        argv = argv[2:]
    paths = argv
    if not paths:
        print(__doc__)
        return 2
    if later_s:
        print(f"(every τ_m and bound {later_s:g} s later)")
    print("| report | runs (censored) | free fit: Γ_c, ν, A | bench's Γ_c, ν held: A, σ; p χ², "
          f"bootstrap of {N_BOOTSTRAP} | bench's Γ_c, A held: ν, σ; p χ², bootstrap of {N_BOOTSTRAP} |")
    print("|---|---|---|---|---|")
    for p in paths:
        g, tau, cens, horizon_s, _ = pooled_runs(p)
        tau, horizon_s = tau + later_s, horizon_s + later_s
        print(fit_row(p, g, tau, cens, horizon_s))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
