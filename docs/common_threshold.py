"""One Γ_c and ν over several stored sweeps, each with its own time scale A (twin.fits.fit_common_threshold).

    SHAKELAB_DATA_DIR=data/melt-s8 .venv/bin/python docs/common_threshold.py \
        kt0003-e09-w27+kt0003-e09-w27-below kt0003-e093-w27 kt0003-e095-w27-probe+kt0003-e095-w27-more

Each argument is one group: a sweep name, or several joined by "+" (sweeps of one parameter set that
differ only in Γ_f or duration). Prints the pooled fit as a Markdown list item, with each group's own
fit beside it, for docs/calibration.md.

``--velocity`` pools sweeps run at different frequencies by the peak plate velocity V = Γ g / (2π f)
instead of Γ: each run's Γ_f is replaced by Γ_60 = Γ_f · 60 Hz / f, the Γ of the same V at the study's
60 Hz, and the pooled threshold is printed as Γ_60 and as V_c in m/s.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from melting_report import EXPERIMENT, fmt_ci, load, melting_points  # noqa: E402  (puts the repo on sys.path)

from drivers.protocol import G  # noqa: E402

F_REF_HZ = 60.0
BENCH_F_HZ = 78.0  # the bench's quench frequency near Γ_c (physics.md: Γ_f = 3.36 at 78 Hz)


def plate_velocity(gamma_60: float) -> float:
    """Peak plate velocity at Γ = gamma_60 and 60 Hz, m/s."""
    return gamma_60 * G / (2 * math.pi * F_REF_HZ)


def main(args: list[str]) -> int:
    from server.database import make_engine
    from server.settings import load_settings
    from server.store import Store
    from twin.fits import FitError, fit_common_threshold, fit_melting_time

    velocity = "--velocity" in args
    groups = [a for a in args if a != "--velocity"]
    axis = "Γ_60" if velocity else "Γ_c"
    if len(groups) < 2:
        raise SystemExit("common_threshold: give two or more groups (sweep names; '+' joins the sweeps of "
                         "one group)")
    store = Store(make_engine(load_settings().resolved_database_url))
    g, tau, cens, label = [], [], [], []
    for group in groups:
        gg, tt, cc = [], [], []
        for name in group.split("+"):
            spec, runs = load(store, name)
            g1, t1, c1 = melting_points(runs, None)
            gg += [gf * F_REF_HZ / spec["f_hz"] if velocity else gf for gf in g1]
            tt += list(t1)
            cc += list(c1)
        g += list(gg)
        tau += list(tt)
        cens += list(cc)
        label += [group] * len(gg)
        try:
            own = fit_melting_time(gg, tt, cc, compute_ci=("gamma_c",))
            print(f"- {group} alone ({len(gg)} runs): {axis} = {own.gamma_c:.2f} "
                  f"{fmt_ci(own.ci['gamma_c'])}, ν = {own.nu:.2f}, A = {own.A:.2f} s, σ = {own.sigma:.2f}")
        except FitError as exc:
            print(f"- {group} alone ({len(gg)} runs): no fit: {exc}")
    store.close()
    fit = fit_common_threshold(g, tau, cens, label)
    lr = "not computed" if fit.lr_p_value is None else f"{fit.lr_p_value:.3g}"
    v = (f" (V_c = {plate_velocity(fit.gamma_c):.4f} m/s "
         f"{fmt_ci(tuple(None if b is None else plate_velocity(b) for b in fit.ci['gamma_c']))})"
         if velocity else "")
    print(f"- **pooled** ({len(g)} runs, shared {axis}, ν, σ): {axis} = {fit.gamma_c:.2f} "
          f"{fmt_ci(fit.ci['gamma_c'])}{v}, ν = {fit.nu:.2f} {fmt_ci(fit.ci['nu'])}, "
          f"σ = {fit.sigma:.2f}; A = "
          + ", ".join(f"{a:.2f} s ({name})" for name, a in fit.A.items())
          + f"; sharing against the groups' own fits: likelihood-ratio p = {lr} (asymptotic: see "
            "twin.fits.CommonThresholdFit)"
          + f" (experiment: Γ_c = {EXPERIMENT['gamma_c']}"
          + (f" at {BENCH_F_HZ:g} Hz, Γ_60 = {EXPERIMENT['gamma_c'] * F_REF_HZ / BENCH_F_HZ:.2f}"
             if velocity else "")
          + f", ν = {EXPERIMENT['nu']})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
