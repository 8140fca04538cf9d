"""One Γ_c and ν over several stored sweeps, each with its own time scale A (twin.fits.fit_common_threshold).

    SHAKELAB_DATA_DIR=data/melt-s8 .venv/bin/python docs/common_threshold.py \
        kt0003-e09-w27+kt0003-e09-w27-below kt0003-e093-w27 kt0003-e095-w27-probe+kt0003-e095-w27-more

Each argument is one group: a sweep name, or several joined by "+" (sweeps of one parameter set that
differ only in Γ_f or duration). Prints the pooled fit as a Markdown list item, with each group's own
fit beside it, for docs/calibration.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from melting_report import EXPERIMENT, fmt_ci, load, melting_points  # noqa: E402  (puts the repo on sys.path)


def main(groups: list[str]) -> int:
    from server.database import make_engine
    from server.settings import load_settings
    from server.store import Store
    from twin.fits import FitError, fit_common_threshold, fit_melting_time

    if len(groups) < 2:
        raise SystemExit("common_threshold: give two or more groups (sweep names; '+' joins the sweeps of "
                         "one group)")
    store = Store(make_engine(load_settings().resolved_database_url))
    g, tau, cens, label = [], [], [], []
    for group in groups:
        runs = [r for name in group.split("+") for r in load(store, name)[1]]
        gg, tt, cc = melting_points(runs, None)
        g += list(gg)
        tau += list(tt)
        cens += list(cc)
        label += [group] * len(gg)
        try:
            own = fit_melting_time(gg, tt, cc, compute_ci=("gamma_c",))
            print(f"- {group} alone ({len(gg)} runs): Γ_c = {own.gamma_c:.2f} "
                  f"{fmt_ci(own.ci['gamma_c'])}, ν = {own.nu:.2f}, A = {own.A:.2f} s, σ = {own.sigma:.2f}")
        except FitError as exc:
            print(f"- {group} alone ({len(gg)} runs): no fit: {exc}")
    store.close()
    fit = fit_common_threshold(g, tau, cens, label)
    lr = "not computed" if fit.lr_p_value is None else f"{fit.lr_p_value:.3g}"
    print(f"- **pooled** ({len(g)} runs, shared Γ_c, ν, σ): Γ_c = {fit.gamma_c:.2f} "
          f"{fmt_ci(fit.ci['gamma_c'])}, ν = {fit.nu:.2f} {fmt_ci(fit.ci['nu'])}, "
          f"σ = {fit.sigma:.2f}; A = "
          + ", ".join(f"{a:.2f} s ({name})" for name, a in fit.A.items())
          + f"; sharing against the groups' own fits: likelihood-ratio p = {lr} (asymptotic: see "
            "twin.fits.CommonThresholdFit)"
          + f" (experiment: Γ_c = {EXPERIMENT['gamma_c']}, ν = {EXPERIMENT['nu']})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
