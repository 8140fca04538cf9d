"""How far a changed parameter (halved cube–cube friction) moves the twin's Γ_c, with ν shared
(twin.fits.fit_threshold_shift), from the run tables of generated melting reports, so that it works
after a sweep's store is gone. Either two reports, the base sweep's and the changed one's (their run
tables; reports joined by "+" are pooled, as in bench_shape_from_reports.py) and optionally further
reports, helpers that share ν and σ with them but keep their own Γ_c and A (to pin ν when the two
reach only part of their curves), or one report with a halved-friction section (its run-by-run table,
both μ_m):

    .venv/bin/python docs/threshold_shift_from_reports.py docs/melting_kt0004_e098_m016.md \
        docs/melting_kt0004_e098_m016_mu0235.md
    .venv/bin/python docs/threshold_shift_from_reports.py docs/melting_e093.md
    .venv/bin/python docs/threshold_shift_from_reports.py docs/melting_kn96k_30x30.md \
        docs/melting_kn96k_30x30_mu0235.md docs/melting_kt0004_e099_30x30.md   # a helper

Prints each report's own fit and the shared-ν fit as Markdown, for docs/calibration.md; given two
reports, also the sign test of their runs with the same Γ_f and seed (twin.fits.paired_sign_test).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_shape_from_reports import pooled_runs  # noqa: E402  (puts the repo on sys.path)
from melting_report import fmt_ci  # noqa: E402

from twin.fits import FitError, fit_melting_time, fit_threshold_shift, paired_sign_test  # noqa: E402

FRICTION_HEADER = "| Γ_f | μ_m | run | real. |"


def friction_table_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a report's halved-friction table, each {column header: cell}
    (| Γ_f | μ_m | run | real. | [seed |] τ_{N_c=1}, s | τ_{N_c=6}, s | N_c at end | τ_m, s |)."""
    lines = path.read_text().splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.startswith(FRICTION_HEADER))
    except StopIteration:
        raise ValueError(f"{path}: no halved-friction run table ({FRICTION_HEADER} …)") from None
    header = [c.strip() for c in lines[start].strip("|").split("|")]
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append(dict(zip(header, (c.strip() for c in line.strip("|").split("|")), strict=True)))
    return rows


def friction_table_runs(path: Path) -> dict:
    """{μ_m: (Γ_f, τ_m or its lower bound in s, censored)} from a report's halved-friction table."""
    out = {}
    for row in friction_table_rows(path):
        tau = row["τ_m, s"]
        out.setdefault(f"μ_m {row['μ_m']}", []).append((float(row["Γ_f"]), float(tau.lstrip("> ")),
                                                        tau.startswith(">")))
    return {k: tuple(np.array(c) for c in zip(*v, strict=True)) for k, v in out.items()}


def same_seed_signs(base, changed) -> str:
    """The sign test (twin.fits.paired_sign_test) of the runs of two sweeps (``pooled_runs`` of each) with
    the same Γ_f and seed: the sweeps share their seeds, so the pairs are fixed before any run, not chosen
    by outcome."""
    g0, t0, c0, _, s0 = base
    g1, t1, c1, _, s1 = changed
    index = {(round(g, 9), s): i for i, (g, s) in enumerate(zip(g0, s0, strict=True))}
    pairs = [(index[(round(g, 9), s)], j) for j, (g, s) in enumerate(zip(g1, s1, strict=True))
             if (round(g, 9), s) in index]
    if not pairs:
        return "- same-seed pairs: none (the two sweeps share no Γ_f and seed)"
    i, j = (np.array(c) for c in zip(*pairs, strict=True))
    t = paired_sign_test(t0[i], c0[i], t1[j], c1[j])
    listed = ", ".join(f"{g0[a]:g}: {_fmt(t0[a], c0[a])} → {_fmt(t1[b], c1[b])}" for a, b in pairs)
    return (f"- same Γ_f and seed, no law assumed: {t.n_pairs} pairs, the changed run melted first in "
            f"{t.sooner_changed}, the base run in {t.sooner_base}, {t.undecided} undecided; exact sign-test "
            f"p {t.p_value:.2g} ({listed}; s)")


def _fmt(tau: float, censored: bool) -> str:
    return f"> {tau:.4g}" if censored else f"{tau:.4g}"


def main(paths: list[str]) -> int:
    reports = [pooled_runs(p) for p in paths] if len(paths) >= 2 else None
    if reports:
        runs = {p: r[:3] for p, r in zip(paths, reports, strict=True)}
    elif len(paths) == 1:
        runs = friction_table_runs(Path(paths[0]))
    else:
        print(__doc__)
        return 2
    paths, runs = list(runs), list(runs.values())
    for p, (g, tau, cens) in zip(paths, runs, strict=True):
        try:
            f = fit_melting_time(g, tau, cens, compute_ci=("gamma_c", "nu"))
        except FitError as exc:
            print(f"- {p} ({g.size} runs): no fit: {exc}")
            continue
        print(f"- {p} ({g.size} runs, {cens.sum()} censored), alone: Γ_c = {f.gamma_c:.3g} "
              f"{fmt_ci(f.ci['gamma_c'])}, ν = {f.nu:.2g} {fmt_ci(f.ci['nu'], 2)}, A = {f.A:.3g} s")
    g, tau, cens = (np.concatenate(c) for c in zip(*runs, strict=True))
    group = np.repeat(paths, [r[0].size for r in runs])
    try:
        s = fit_threshold_shift(g, tau, cens, group)
    except FitError as exc:
        print(f"- shared ν: no fit: {exc}")
        return 1
    base, changed, *helpers = s.groups
    same_nu = "—" if s.p_same_nu is None else f"{s.p_same_nu:.2g}"
    print(f"- ν and σ shared: ν = {s.nu:.2g}, σ = {s.sigma:.2g}; Γ_c {s.gamma_c[base]:.3g} "
          f"{fmt_ci(s.gamma_c_ci[base])} (base) → {s.gamma_c[changed]:.3g} {fmt_ci(s.gamma_c_ci[changed])}, "
          f"shift {s.shift:+.3g} {fmt_ci(s.shift_ci)} ({s.ci_level:.0%} profile intervals); "
          f"A {s.A[base]:.3g} {fmt_ci(s.A_ci[base])} s → {s.A[changed]:.3g} {fmt_ci(s.A_ci[changed])} s; "
          f"likelihood ratio p of no shift {s.p_no_shift:.2g}, of a shared ν and σ against the "
          f"{len(s.groups)} own fits {same_nu} (both asymptotic χ²)")
    for h in helpers:
        print(f"- helper {h}: Γ_c {s.gamma_c[h]:.3g}, A {s.A[h]:.3g} s (ν and σ shared)")
    if reports:
        print(same_seed_signs(*reports[:2]))  # the base's and the changed sweep's runs
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
