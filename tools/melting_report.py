"""The report of a lab's own twin sweep, with its figures, from what a shakelab store holds.

    SHAKELAB_DATA_DIR=data/melting .venv/bin/python tools/melting_report.py --sweep melting-6x6 \
        --out reports/melting-6x6.md [--friction-sweep NAME] [--figures reports/figures]

Everything in the report is computed here from what the store holds (runs, Φ_s and N_c series, escape
events, g(r) snapshots); nothing is typed in by hand except the bench's numbers it compares with
(docs/physics.md). The reference twin runs shipped with the package have their reports from
``shakelab reference report``. Needs matplotlib (the ``docs`` extra).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

EXPERIMENT = {"gamma_c": 3.225, "nu": 1.8, "A": 2.5}
EXPERIMENT_NC = {1: {"a": 1.4, "gamma": 3.245, "nu": 1.35}, 6: {"a": 1.8, "gamma": 3.24, "nu": 1.6}}


def load(store, name: str) -> tuple[dict, list[dict]]:
    """The sweep's spec and one dict per run with everything the report uses."""
    from server.sweep import RESUMED_NOTE, STOPPED_NOTE, sweep_runs

    runs = sweep_runs(store, name)
    if not runs:
        raise SystemExit(f"melting_report: no sweep named {name!r} in the database")
    spec = runs[0][1]["spec"]
    out = []
    for run, detail in runs:
        phi = store.read_series(run.id, "phi_s")
        events = store.read_events(run.id)
        esc = sorted(e.t_s for e in events if e.kind == "cube_escaped" and e.t_s is not None)
        wall = None
        if run.started_at is not None and run.ended_at is not None:
            wall = (run.ended_at - run.started_at).total_seconds()
        covered = (run.progress or {}).get("t_s")
        # a run resumed from its checkpoint records its last part's start and end; the parts before
        # it, where they stopped and after how much wall time, are notes
        notes = [e.detail["text"] for e in events if e.kind == "note" and (e.detail or {}).get("text")]
        resumed = [float(n.removeprefix(RESUMED_NOTE).split()[0]) for n in notes
                   if n.startswith(RESUMED_NOTE)]
        earlier = [float(n.split(" after ")[1].split()[0]) for n in notes if n.startswith(STOPPED_NOTE)]
        parts = 1
        if wall is not None and earlier and len(earlier) >= len(resumed):  # every part's wall is known
            wall = sum(earlier) + (wall if run.status != "interrupted" else 0.0)
            parts = len(earlier) + (run.status != "interrupted")
        out.append({"id": run.id, "gamma_f": run.gamma_f, "realization": detail["realization"],
                    "seed": run.seed, "status": run.status, "lattice": run.lattice, "preset": run.preset,
                    "duration": run.duration, "tau_m": run.tau_m_s,
                    "tau_lower": run.tau_m_lower_s, "escapes": esc, "t": phi.t, "phi": phi.v,
                    "rdf": store.read_rdf(run.id), "wall_s": wall, "covered_s": covered,
                    "resumed_from_s": resumed[-1] if resumed else None, "parts": parts,
                    "rtf": (run.progress or {}).get("rtf"), "counts": run.status == "completed"})
    return spec, out


def melting_points(runs: list[dict], n_c: int | None, *, horizons: bool = False):
    """(Γ_f, τ, censored) over the runs that count (``counts``): τ_m, or the time of the n_c-th escape;
    with ``horizons``, also the time up to which each run was watched (its duration, or where it stopped)."""
    g, tau, cens, seen = [], [], [], []
    for r in runs:
        if not r["counts"]:
            continue
        if n_c is None:
            if r["tau_m"] is not None:
                g.append(r["gamma_f"]), tau.append(r["tau_m"]), cens.append(False)
            elif r["tau_lower"] is not None:
                g.append(r["gamma_f"]), tau.append(r["tau_lower"]), cens.append(True)
            else:
                continue
        elif len(r["escapes"]) >= n_c:
            g.append(r["gamma_f"]), tau.append(r["escapes"][n_c - 1]), cens.append(False)
        else:
            g.append(r["gamma_f"]), tau.append(r["covered_s"] or r["duration"]), cens.append(True)
        seen.append(r["covered_s"] if r["status"] != "completed" else r["duration"])
    pts = np.array(g), np.array(tau), np.array(cens, dtype=bool)
    return (*pts, np.array(seen)) if horizons else pts


def ended_once_melted(run: dict) -> bool:
    """A completed run that ended before its duration: a ``--stop-when-melted`` sweep's."""
    covered = run["covered_s"]
    return run["status"] == "completed" and bool(covered) and covered < run["duration"] - 0.1


def count_stopped(runs: list[dict]) -> int:
    """Let the runs stopped before their end (status ``interrupted``) count as censored where they
    stopped: τ_m > the last Φ_s sample, or ≥ the start of a liquid stretch the stop cut short — the
    rule twin.observables.MeltingDetector gives a run that ends early. Sound because a stop (to free
    a core, or at a session's end) does not depend on how the run would have gone on. A run stopped
    at t = 0 s (before its first step) was watched for no time and bounds nothing; it stays out.
    Returns how many runs it added."""
    from twin.observables import MeltingDetector

    added = 0
    for r in runs:
        if r["status"] != "interrupted" or len(r["t"]) == 0 or r["t"][-1] <= 0.0:
            continue
        det = MeltingDetector()
        for t, phi in zip(r["t"], r["phi"], strict=True):
            det.update(float(t), float(phi))
        end = float(r["t"][-1])
        res = det.result(end)
        r.update(counts=True, tau_m=res.value_s, tau_lower=res.lower_bound_s, covered_s=end,
                 escapes=[t for t in r["escapes"] if t <= end])
        added += 1
    return added


def try_fit(g, tau, cens):
    from twin.fits import FitError, fit_melting_time

    if g.size == 0:
        return None, "no finished runs"
    try:
        return fit_melting_time(g, tau, cens), None
    except FitError as exc:
        return None, str(exc)


def fmt_ci(ci, digits=3):
    lo, hi = ci
    f = f"{{:.{digits}g}}"
    return f"[{'open' if lo is None else f.format(lo)}, {'open' if hi is None else f.format(hi)}]"


def plot_tau(plt, path, runs, fits_by_nc, title):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, n_c in zip(axes, (None, "nc"), strict=True):
        if n_c is None:
            g, tau, cens = melting_points(runs, None)
            series = [(None, g, tau, cens, "k")]
            ax.set_title("τ_m(Γ_f)")
        else:
            colors = plt.cm.viridis(np.linspace(0, 0.9, 6))
            series = [(k, *melting_points(runs, k), colors[k - 1]) for k in range(1, 7)]
            ax.set_title("τ_{N_c}(Γ_f), N_c = 1 … 6")
        for k, g, tau, cens, color in series:
            jitter = 0.0 if k is None else (k - 3.5) * 0.012
            label = "τ_m" if k is None else f"N_c = {k}"
            ax.plot(g[~cens] + jitter, tau[~cens], "o", color=color, label=label)
            ax.plot(g[cens] + jitter, tau[cens], "^", color=color, mfc="none",
                    label="censored: τ > bound" if k in (None, 1) else None)
            fit = fits_by_nc.get(k)
            if fit is not None:
                # a Γ_c far below the data would stretch the axes over the law's empty divergence
                start = max(fit.gamma_c + 0.01, g.min() - 0.4)  # a fit has points
                grid = np.linspace(start, max(g.max(), start + 0.1), 200)
                med, lo, hi = fit.curve(grid)
                ax.plot(grid, med, "-", color=color)
                if k is None:
                    ax.fill_between(grid, lo, np.where(np.isfinite(hi), hi, np.nan), color=color,
                                    alpha=0.15, label="95 % band")
        lo_g = min(min((ser[1].min() for ser in series if ser[1].size), default=3.3), 3.3)
        hi_g = max(max((ser[1].max() for ser in series if ser[1].size), default=4.5), 3.4)
        grid = np.linspace(max(lo_g, 3.26), hi_g, 200)
        if n_c is None:
            e = EXPERIMENT
            ax.plot(grid, e["A"] * (grid - e["gamma_c"]) ** -e["nu"], ":", color="0.5",
                    label="experiment: 2.5 (Γ_f − 3.225)^−1.8")
        else:
            for k, e in EXPERIMENT_NC.items():
                ax.plot(grid, e["a"] * (grid - e["gamma"]) ** -e["nu"], ":", color=colors[k - 1],
                        label=f"experiment N_c = {k}")
        ax.set_yscale("log")
        times = np.concatenate([ser[2] for ser in series])
        times = times[np.isfinite(times) & (times > 0)]
        if times.size:  # the measured times set the scale, the fitted curves run off it near Γ_c
            ax.set_ylim(times.min() / 3, times.max() * 30)
        ax.set_xlabel("Γ_f")
        ax.set_ylabel("time, s")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


JMAK_FITS = {"γ free": dict(gamma_free=True),
             "γ free, t0 = 0 (from the quench)": dict(gamma_free=True, t0_s=0.0),
             "γ = 1": dict(gamma_free=False)}
"""The JMAK fits of each Φ_s(t) shown: onset and γ free (the onset can trade off against γ when the
decay has no plateau before it), the general law counted from the quench, and physics.md's γ = 1."""


def jmak_fits(r):
    from twin.fits import FitError, fit_jmak

    out = {}
    for name, how in JMAK_FITS.items():
        try:
            out[name] = fit_jmak(r["t"], r["phi"], **how)
        except FitError as exc:
            out[name] = str(exc)
    return out


def plot_phi(plt, path, chosen, title):
    fig, axes = plt.subplots(1, len(chosen), figsize=(4 * len(chosen), 3.6), squeeze=False)
    for ax, (r, fits) in zip(axes[0], chosen, strict=True):
        ax.plot(r["t"], r["phi"], ".", ms=2, color="0.4", label="twin Φ_s")
        for fit, style in zip(fits.values(), ("-", ":", "--"), strict=True):
            if not isinstance(fit, str):
                lab = f"JMAK γ={fit.gamma:.2f}" if fit.gamma_free else "JMAK γ=1"
                ax.plot(r["t"], fit(r["t"]), style, label=f"{lab}, k={fit.k:.3g}/s, t0={fit.t0:.2f} s")
        ax.set_title(f"Γ_f = {r['gamma_f']:g} (run {r['id']}, seed {r['seed']})", fontsize=9)
        ax.set_xlabel("t, s")
        ax.set_ylabel("Φ_s")
        ax.set_ylim(-0.02, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_rdf(plt, path, chosen, side, title):
    fig, axes = plt.subplots(1, len(chosen), figsize=(4 * len(chosen), 3.6), squeeze=False)
    for ax, r in zip(axes[0], chosen, strict=True):
        snaps = r["rdf"]
        picks = sorted({0, len(snaps) // 2, len(snaps) - 1}) if snaps else []
        for i in picks:
            s = snaps[i]
            rr = np.frombuffer(s.r, dtype="<f8") / side
            gg = np.frombuffer(s.g, dtype="<f8")
            ax.plot(rr, gg, label=f"t = {s.t_s:.1f} s")
        for x in (1, math.sqrt(2), 2):
            ax.axvline(x, color="0.8", lw=0.8)
        ax.set_title(f"Γ_f = {r['gamma_f']:g} (run {r['id']})", fontsize=9)
        ax.set_xlabel("r / d")
        ax.set_ylabel("g(r)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _at_bound(fit, t) -> bool:
    """A JMAK fit whose t0 or γ ended on the bounds of fit_jmak's search: the data did not fix it."""
    span = float(t[-1] - t[0])
    return (fit.t0 <= t[0] - 0.99 * span or fit.t0 >= t[-1] - 1e-9
            or (fit.gamma_free and (fit.gamma <= 0.051 or fit.gamma >= 19.9)))


def fit_lines(fit, err, what, ref=None) -> list[str]:
    if fit is None:
        return [f"- {what}: **no fit** — {err}"]
    line = (f"- {what}: Γ_c = {fit.gamma_c:.4g} {fmt_ci(fit.ci['gamma_c'], 4)}, ν = {fit.nu:.3g} "
            f"{fmt_ci(fit.ci['nu'])}, A = {fit.A:.3g} s {fmt_ci(fit.ci['A'])}, σ = {fit.sigma:.2g}; "
            f"{fit.n_melted} of {fit.gamma_f.size} runs uncensored; ΔAIC (power − {fit.alternative.name}) = "
            f"{fit.delta_aic:.2f}")
    if ref:
        line += f" (experiment: {', '.join(f'{k} = {v}' for k, v in ref.items())})"
    if fit.gamma_c <= fit.gamma_c_range[0] + 1e-3 * (fit.gamma_c_range[1] - fit.gamma_c_range[0]):
        line += (f". **Not a divergence:** Γ_c ran to the lower end of its search range "
                 f"({fit.gamma_c_range[0]:g}); the data are as well described without a Γ_c above it")
    return [line]


def fmt_p_bootstrap(held) -> str:
    """A bootstrap p; "≤ 1/(n+1)" where no bootstrap set was as far from the held law as the runs."""
    floor = 1 / (1 + held.n_bootstrap)
    return f"≤ {floor:.2g}" if held.p_bootstrap <= floor * (1 + 1e-9) else f"{held.p_bootstrap:.2g}"


def bench_held_lines(fit, t_max_s, n_bootstrap: int = 199) -> list[str]:
    """τ_m refitted with two of the bench's parameters held: Γ_c and ν (A fitted: is the twin's curve
    the bench's, rescaled?) and Γ_c and A (ν fitted: issue 9's calibration target, ν the prediction).
    t_max_s: (n,) where each fitted run stopped being watched, s — where the bootstrap censors it."""
    from twin.fits import FitError, fit_exponent, fit_time_scale

    if fit is None:
        return []
    e = EXPERIMENT
    tests = (
        (f"- τ_m with the bench's Γ_c = {e['gamma_c']} and ν = {e['nu']} held, A free",
         lambda: fit_time_scale(fit, e["gamma_c"], e["nu"], n_bootstrap=n_bootstrap, t_max_s=t_max_s),
         lambda h: f"A = {h.A:.3g} s (experiment: {e['A']})",
         "the runs do not have the bench's shape at any time scale"),
        (f"- τ_m with the bench's Γ_c = {e['gamma_c']} and A = {e['A']} s held, ν free",
         lambda: fit_exponent(fit, e["gamma_c"], e["A"], n_bootstrap=n_bootstrap, t_max_s=t_max_s),
         lambda h: f"ν = {h.nu:.3g} {fmt_ci(h.nu_ci)} (experiment: {e['nu']})",
         "the runs cannot have the bench's threshold and time scale"),
    )
    lines = []
    for head, refit, fitted, small in tests:
        try:
            held = refit()
        except FitError as exc:
            lines.append(f"{head}: **impossible** — {exc}")
            continue
        boot = ("" if held.p_bootstrap is None else
                f", {fmt_p_bootstrap(held)} by a parametric bootstrap of {held.n_bootstrap} data sets")
        lines.append(f"{head}: {fitted(held)}, σ = {held.sigma:.2g}; likelihood ratio against the free fit "
                     f"p = {held.p_value:.2g} (asymptotic χ²){boot} (small: {small})")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", required=True, nargs="+",
                    help="the sweep the report is about; several: one curve from sweeps that differ only "
                         "in their Γ_f and duration")
    ap.add_argument("--friction-sweep", help="the same sweep with halved μ_m (friction_cube), if run")
    ap.add_argument("--database-url", help="default: the service's SHAKELAB_DATABASE_URL / data dir")
    ap.add_argument("--out", required=True, help="the report (Markdown)")
    ap.add_argument("--figures", default=None, help="its figures' folder (default: figures/ beside --out)")
    ap.add_argument("--command", default=None, help="the command line to print as how to reproduce")
    ap.add_argument("--count-stopped", action="store_true",
                    help="fit the runs stopped before their end too, censored where they stopped")
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from server.database import make_engine
    from server.schemas import MARGIN_DEFAULT
    from server.settings import load_settings
    from server.store import Store
    from twin.presets import get as get_preset
    from twin.scene import Materials
    from twin.stability import step_bound

    url = args.database_url or load_settings().resolved_database_url
    store = Store(make_engine(url))
    loaded = [load(store, name) for name in args.sweep]
    spec = loaded[0][0]
    same = ("lattice", "model", "preset", "materials", "f_hz", "prep_s", "gamma0", "f0_hz")
    for name, (other, _) in zip(args.sweep[1:], loaded[1:], strict=True):
        differ = [k for k in same if other.get(k) != spec.get(k)]
        if differ:
            raise SystemExit(f"melting_report: sweep {name!r} differs from {args.sweep[0]!r} in "
                             f"{', '.join(differ)}; one curve needs sweeps that differ only in Γ_f and "
                             "duration")
    runs = [r for _, rs in loaded for r in rs]
    n_stopped = count_stopped(runs) if args.count_stopped else 0
    names = ", ".join(args.sweep)
    durations = " / ".join(f"{d:g}" for d in sorted({s["duration_s"] for s, _ in loaded}))
    figs = Path(args.figures) if args.figures else Path(args.out).parent / "figures"
    # image links relative to the report, wherever --out and --figures put them
    link = Path(os.path.relpath(figs.resolve(), Path(args.out).resolve().parent)).as_posix()
    figs.mkdir(parents=True, exist_ok=True)
    mat = Materials(**spec["materials"])
    settings = get_preset(spec["preset"]).settings
    run_mat = settings.materials(mat)  # what the runs' contacts were: the preset may scale k_n
    bound = step_bound(run_mat)
    dt = settings.dt_for(run_mat)
    margin = spec.get("margin", MARGIN_DEFAULT)  # sweeps at the study's λ do not store it
    fill = (spec["lattice"] / (spec["lattice"] + margin)) ** 2
    title = (f"twin sweep {names}: {spec['lattice']}×{spec['lattice']} {spec['model']}, preset "
             f"{spec['preset']}, {durations} s per run, f = {spec['f_hz']:g} Hz")
    gam = sorted({r["gamma_f"] for r in runs})
    done = [r for r in runs if r["status"] == "completed"]
    lines = [
        "# Melting time of the twin: τ_m(Γ_f), τ_{N_c}, Φ_s(t), g(r; t)",
        "",
        f"Generated by `tools/melting_report.py` on {datetime.now(UTC):%Y-%m-%d %H:%M} UTC from the runs of "
        f"sweep{'s' if len(args.sweep) > 1 else ''} `{names}` in the store. Reproduce:",
        "",
        "```bash",
        args.command or f"python tools/melting_report.py --sweep {' '.join(args.sweep)} --out {args.out}",
        "```",
        "",
        "## What was run",
        "",
        f"- Lattice **{spec['lattice']} × {spec['lattice']}** ({spec['lattice'] ** 2} cubes; the "
        f"study: 30 × 30) in a box λ = {margin:g} d wider ({fill:.1%} of its floor filled; the study: "
        f"98 %), model `{spec['model']}`, preset `{spec['preset']}` (twin.presets: time step dt = "
        f"{dt:.3g} s, "
        + ("the recommended step of twin.stability" if settings.dt_fraction is None else
           f"{settings.dt_fraction:g} of the stability bound")
        + (f", k_n × {settings.k_scale:g}" if settings.k_scale != 1.0 else "")
        + f"; stability bound {bound.dt_bound:.3g} s).",
        f"- Every run: Γ_f held for **{durations} s** of simulated time from the quench "
        f"(prep_s = {spec['prep_s']:g}: the run starts at Γ_f from the study's lattice, as its simulations), "
        f"f = {spec['f_hz']:g} Hz, frames at 30 /s. The study ran up to 220 s.",
        f"- Γ_f = {', '.join(f'{g:g}' for g in gam)}; {len(runs)} runs, {len(done)} completed.",
        f"- Materials: {', '.join(f'{k} = {v:g}' for k, v in mat.to_dict().items() if v is not None)} "
        f"({'overrides: ' + str(spec['materials']) if spec['materials'] else 'the twin defaults'}).",
        "",
        "Every point of every figure below is one of these runs:",
        "",
        "| run | Γ_f | real. | seed | lattice | preset | duration, s | status | τ_m, s | N_c at end "
        "| wall, s | rtf |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(runs, key=lambda r: (r["gamma_f"], r["realization"])):
        tau = ("—" if not r["counts"] else
               f"{r['tau_m']:.2f}" if r["tau_m"] is not None else f"> {r['tau_lower']:.2f} (censored)")
        wall = "—" if r["wall_s"] is None else f"{r['wall_s']:.0f}"
        if r["wall_s"] is not None and r["parts"] > 1:
            wall += f" ({r['parts']} parts)"
        elif r["wall_s"] is not None and r["resumed_from_s"] is not None:
            wall += f" (from t = {r['resumed_from_s']:.1f} s)"  # the earlier parts' wall is not known
        rtf = "—" if r["rtf"] is None else f"{r['rtf']:.3f}"
        span = f"{r['duration']:g}"
        if ended_once_melted(r):
            span += f" (ended at {r['covered_s']:.1f}, melted)"
        status, n_c = r["status"], len(r["escapes"])
        if status != "completed":
            status = (f"{status} at {r['covered_s']:.1f} s" if r["covered_s"] else
                      "not started" if status in ("interrupted", "queued") else status)
            if status == "not started":
                wall = rtf = "—"
            if r["t"].size == 0:
                n_c = "—"  # nothing stored (a run stopped before its data was stored as it went)
        lines.append(f"| {r['id']} | {r['gamma_f']:g} | {r['realization']} | {r['seed']} | {r['lattice']} | "
                     f"{r['preset']} | {span} | {status} | {tau} | {n_c} | {wall} | {rtf} |")
    walls = [r["wall_s"] for r in done if r["wall_s"] and (r["resumed_from_s"] is None or r["parts"] > 1)]
    rtfs = [r["rtf"] for r in done if r["rtf"]]
    if walls:
        simulated = f"{durations} s simulated"
        if any(ended_once_melted(r) for r in done):
            simulated = f"up to {simulated}, ended once melted"
        lines += ["", f"Time per run: median {np.median(walls):.0f} s of wall time for "
                      f"{simulated} (real-time factor median "
                      f"{np.median(rtfs):.3f} per worker, one numba thread, on the 2 shared cores of the "
                      "development machine while other work ran)."
                  + (f" A 30 × 30 run does about {900 / spec['lattice'] ** 2:.2g}× the work per "
                     "simulated second." if spec["lattice"] < 30 else "")]

    # -- τ_m and τ_Nc
    fits = {}
    errs = {}
    for k in (None, 1, 2, 3, 4, 5, 6):
        fits[k], errs[k] = try_fit(*melting_points(runs, k))
    plot_tau(plt, figs / "melting_tau.png", runs, fits, title)
    lines += ["", "## τ_m(Γ_f) and τ_{N_c}(Γ_f)", "", f"![τ_m and τ_Nc]({link}/melting_tau.png)", "",
              "Censored maximum likelihood (`twin.fits.fit_melting_time`: log-normal scatter, a run that "
              "ended before melting counts as τ > its duration), 95 % profile-likelihood intervals"
              + (f"; the {n_stopped} run(s) stopped before the end count as censored where they stopped "
                 "(`--count-stopped`)" if n_stopped else "") + ":", ""]
    lines += fit_lines(fits[None], errs[None], "τ_m", EXPERIMENT)
    lines += bench_held_lines(fits[None], melting_points(runs, None, horizons=True)[3])
    for k in range(1, 7):
        ref = EXPERIMENT_NC.get(k)
        lines += fit_lines(fits[k], errs[k], f"τ_{{N_c={k}}}",
                           {"γ": ref["gamma"], "ν": ref["nu"], "a": ref["a"]} if ref else None)
    n_melt = sum(1 for r in done if r["tau_m"] is not None)
    lines += ["", f"{n_melt} of {len(done)} completed runs reached the melting criterion (Φ_s ≤ 0.2 held "
                  "for 2 s, `twin.observables.MeltingDetector`)."]

    # -- Φ_s with JMAK
    by_g = {}
    for r in done:
        by_g.setdefault(r["gamma_f"], []).append(r)
    picks_g = [gam[0], gam[len(gam) // 2], gam[-1]] if len(gam) >= 3 else gam
    chosen = []
    for g in picks_g:
        if g in by_g:
            r = min(by_g[g], key=lambda r: r["realization"])
            chosen.append((r, jmak_fits(r)))
    lines += ["", "## Φ_s(t) with JMAK fits", ""]
    if chosen:
        plot_phi(plt, figs / "melting_phi.png", chosen, title)
        lines += [f"![Φ_s]({link}/melting_phi.png)", "",
                  "| Γ_f | run | fit | k, 1/s | t0, s | γ | rms |", "|---|---|---|---|---|---|---|"]
        for r, f in chosen:
            for name, fit in f.items():
                if isinstance(fit, str):
                    lines.append(f"| {r['gamma_f']:g} | {r['id']} | {name} | no fit: {fit} | | | |")
                elif _at_bound(fit, r["t"]):
                    lines.append(f"| {r['gamma_f']:g} | {r['id']} | {name} | not identified: t0 = "
                                 f"{fit.t0:.3g} s or γ = {fit.gamma:.3g} sits on its search bound (the "
                                 "decay's shape does not fix t0 and γ apart) | | | |")
                else:
                    held = "t0_s" in JMAK_FITS[name]
                    t0 = f"{fit.t0:.3g} (held)" if held else f"{fit.t0:.3g} ± {fit.stderr['t0']:.2g}"
                    gamma = f"{fit.gamma:.3g}" + (f" ± {fit.stderr['gamma']:.2g}" if fit.gamma_free else "")
                    lines.append(f"| {r['gamma_f']:g} | {r['id']} | {name} | {fit.k:.3g} ± "
                                 f"{fit.stderr['k']:.2g} | {t0} | {gamma} | {fit.rms:.3f} |")
    # -- g(r; t)
    gc = fits[None].gamma_c if fits[None] is not None else EXPERIMENT["gamma_c"]
    below = [g for g in gam if g < gc and g in by_g]
    above = [g for g in gam if g > gc and g in by_g]
    rdf_g = (below[-1:] + above[:1] + above[-1:]) if above else below[-1:]
    rdf_runs = [min(by_g[g], key=lambda r: r["realization"]) for g in dict.fromkeys(rdf_g)]
    lines += ["", "## g(r; t)", ""]
    if rdf_runs:
        plot_rdf(plt, figs / "melting_rdf.png", rdf_runs, mat.side_m, title)
        src = ("the twin's fitted Γ_c" if fits[None] is not None
               else "the experiment's Γ_c = 3.225 (no twin fit)")
        lines += [f"![g(r;t)]({link}/melting_rdf.png)", "",
                  f"Γ_f relative to {src} = {gc:.4g}: below {below[-1:] or 'none run'}, above "
                  f"{above[:1] + above[-1:]}. Curves at the first, middle and last stored snapshot; the "
                  f"range is limited to the box (box − d) by the exact edge correction."]

    # -- halved friction
    lines += ["", "## Halved cube–cube friction", ""]
    if args.friction_sweep:
        fspec, fruns = load(store, args.friction_sweep)
        ffit, ferr = try_fit(*melting_points(fruns, None))
        lines += [f"Sweep `{args.friction_sweep}`: friction_cube = "
                  f"{Materials(**fspec['materials']).friction_cube:g} (base {mat.friction_cube:g}), lattice "
                  f"{fspec['lattice']}, preset {fspec['preset']}, {fspec['duration_s']:g} s per run; runs "
                  + ", ".join(f"{r['id']} (Γ_f {r['gamma_f']:g}, wall {r['wall_s']:.0f} s, "
                              f"rtf {r['rtf']:.3f})" for r in fruns if r["wall_s"] and r["rtf"]) + "."]
        lines += fit_lines(ffit, ferr, "τ_m, halved μ_m")
        for k in (1, 6):
            f1, e1 = try_fit(*melting_points(fruns, k))
            lines += fit_lines(f1, e1, f"τ_{{N_c={k}}}, halved μ_m")
        common = sorted({r["gamma_f"] for r in fruns if r["status"] == "completed"}
                        & {r["gamma_f"] for r in done})
        seeds = {(r["gamma_f"], r["realization"]): r["seed"] for r in done}
        shared = sum(seeds.get((r["gamma_f"], r["realization"])) == r["seed"] for r in fruns
                     if r["gamma_f"] in common and r["status"] == "completed")
        lines += ["", f"Run by run at the Γ_f both sweeps ran ({shared} of the halved sweep's runs there "
                  "start from the same seed as the base run of their Γ_f and realization):", "",
                  "| Γ_f | μ_m | run | real. | seed | τ_{N_c=1}, s | τ_{N_c=6}, s | N_c at end | τ_m, s |",
                  "|---|---|---|---|---|---|---|---|---|"]
        pairs = []
        for g in common:
            for mu, rs in ((mat.friction_cube, by_g.get(g, [])),
                           (Materials(**fspec["materials"]).friction_cube,
                            [r for r in fruns if r["gamma_f"] == g and r["status"] == "completed"])):
                for r in sorted(rs, key=lambda r: r["realization"]):
                    e = r["escapes"]
                    bound = f"> {r['duration']:g}"
                    t1 = f"{e[0]:.2f}" if e else bound
                    t6 = f"{e[5]:.2f}" if len(e) >= 6 else bound
                    tm = f"{r['tau_m']:.2f}" if r["tau_m"] is not None else f"> {r['tau_lower']:.2f}"
                    lines.append(f"| {g:g} | {mu:g} | {r['id']} | {r['realization']} | {r['seed']} | {t1} | "
                                 f"{t6} | {len(e)} | {tm} |")
                    pairs.append((g, mu, r))
        if pairs:
            fig, axes = plt.subplots(1, len(common), figsize=(4.5 * len(common), 3.6), squeeze=False)
            for ax, g in zip(axes[0], common, strict=True):
                for gg, mu, r in pairs:
                    if gg != g:
                        continue
                    nc = store.read_series(r["id"], "n_c")
                    style = "-" if mu == mat.friction_cube else "--"
                    ax.step(nc.t, nc.v, style, where="post", label=f"μ_m = {mu:g}, run {r['id']}")
                ax.set_title(f"N_c(t) at Γ_f = {g:g}", fontsize=9)
                ax.set_xlabel("t, s")
                ax.set_ylabel("N_c")
                ax.grid(alpha=0.3)
                ax.legend(fontsize=7)
            fig.suptitle(title, fontsize=9)
            fig.tight_layout()
            fig.savefig(figs / "melting_friction.png", dpi=110)
            plt.close(fig)
            lines += ["", f"![N_c(t), base and halved friction]({link}/melting_friction.png)"]
    else:
        lines += ["Not run (see the report's last section)."]
    out = Path(args.out)
    out.write_text("\n".join(lines) + "\n" + _tail(out))
    print(f"melting_report: wrote {out} and figures in {figs}")
    store.close()
    return 0


def _tail(out: Path) -> str:
    """The hand-written discussion that follows the generated part (kept across regenerations)."""
    marker = "<!-- discussion: written by hand, kept by melting_report.py -->"
    if out.exists() and marker in out.read_text():
        return "\n" + marker + out.read_text().split(marker, 1)[1]
    return "\n" + marker + "\n\n## Discussion\n\n(to be written)\n"


if __name__ == "__main__":
    sys.exit(main())
