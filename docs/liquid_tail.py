"""What Φ_s does after τ_m: whether the layer is already a stationary liquid when the twin's criterion
(twin.observables.MeltingDetector: Φ_s ≤ 0.2, held 2 s) fires, or still melting. The study times τ_m
"until the system reaches a stationary liquid"; this measures how much later the twin's Φ_s settles, on
runs that went on past τ_m (a sweep without --stop-when-melted).

    SHAKELAB_DATA_DIR=data/tail-s38 .venv/bin/python docs/liquid_tail.py --sweep NAME [NAME …] \
        [--figure docs/figures/liquid_tail.png]

Prints, per run, τ_m, the time Φ_s first reaches 0.1 and 0.05 held as τ_m's criterion is (recovering
above the level + 0.2 undoes it), the liquid's level (mean Φ_s over the run's last 2 s) and when the
1 s running mean of Φ_s settles within ±0.05 of that level for good.

``--after-melted S`` reads every run only up to where ``shakelab sweep --after-melted S`` would have ended
it: the liquid's level, and so the settled time, depends on how long a run went on past τ_m.

``--pool @NAME`` (a pool of docs/pools.json, as in bench_shape_from_reports.py) then fits the settled
times instead of τ_m: each of the pool's runs that a run in the store repeats (same Γ_f and seed, and the
same τ_m: the same trajectory) counts with its settled time; every other melted run counts as censored
at its τ_m, for its layer settles no sooner than it melts.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_shape_from_reports import N_BOOTSTRAP, fit_row, pooled_runs  # noqa: E402  (puts the repo on sys.path)
from melting_report import load  # noqa: E402

from twin.observables import MeltingDetector  # noqa: E402

FINAL_S = 2.0  # the liquid's level: Φ_s averaged over the run's last FINAL_S seconds
WINDOW_S = 1.0  # running mean over 30 frames, wider than the liquid's frame-to-frame noise
BAND = 0.05


def settling(t_s: np.ndarray, phi: np.ndarray, *, window_s: float = WINDOW_S, band: float = BAND,
             final_s: float = FINAL_S) -> tuple[float, float | None]:
    """(level, t_settle): the mean Φ_s over the last ``final_s`` seconds of the series (times in s), and
    the first time from which every ``window_s`` running mean of Φ_s stays within ±``band`` of that
    level — None when the series is still moving at its end (its last two ``final_s`` / 2 halves differ
    by more than ``band`` / 2), since then the end is not a level to settle to."""
    t_s, phi = np.asarray(t_s, float), np.asarray(phi, float)
    if t_s.shape != phi.shape or t_s.size < 2 or t_s[-1] - t_s[0] < final_s + window_s:
        raise ValueError(f"need matching Φ_s samples spanning more than {final_s + window_s} s "
                         f"(got {t_s.size} samples over {t_s[-1] - t_s[0] if t_s.size else 0:.3g} s)")
    end = t_s[-1]
    tail = t_s >= end - final_s
    level = float(phi[tail].mean())
    halves = phi[tail & (t_s < end - final_s / 2)].mean(), phi[t_s >= end - final_s / 2].mean()
    if abs(halves[0] - halves[1]) > band / 2:
        return level, None
    csum = np.concatenate([[0.0], np.cumsum(phi)])
    starts = np.flatnonzero(t_s <= end - window_s)
    stops = np.searchsorted(t_s, t_s[starts] + window_s, side="right")
    means = (csum[stops] - csum[starts]) / (stops - starts)
    off = np.abs(means - level) > band
    last_off = np.flatnonzero(off)
    i = 0 if last_off.size == 0 else last_off[-1] + 1
    return level, float(t_s[starts[i]]) if i < starts.size else None


def first_held(t_s: np.ndarray, phi: np.ndarray, level: float) -> float | None:
    """τ_m's criterion at another level: Φ_s ≤ ``level`` held 2 s, undone above ``level`` + 0.2."""
    det = MeltingDetector(phi_liquid=level, phi_recover=min(level + 0.2, 1.0))
    for t, p in zip(t_s, phi, strict=True):
        det.update(float(t), float(p))
    return det.value_s


def series(run: dict, after_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A run's Φ_s series (t in s), cut where ``--after-melted after_s`` would have ended it (τ_m + 2 s +
    after_s), so that runs that went on for different times settle against levels read alike."""
    t, phi = np.asarray(run["t"], float), np.asarray(run["phi"], float)
    if after_s is None or run["tau_m"] is None:
        return t, phi
    keep = t <= run["tau_m"] + MeltingDetector.hold_s + after_s
    return t[keep], phi[keep]


def settled_pool(pool: str, runs: list[dict], after_s: float | None = None):
    """(Γ_f, τ, censored, horizon s, repeated) of ``pool``'s runs with τ the settled time where a run of
    ``runs`` repeats it, else a bound at its τ_m (see the module's doc)."""
    g, tau, cens, horizon, seeds = pooled_runs(pool)
    tau, cens, horizon = tau.copy(), cens.copy(), horizon.copy()
    by_run = {(round(r["gamma_f"], 9), r["seed"]): r for r in runs}
    repeated = np.zeros(g.size, bool)
    for i in np.flatnonzero(~cens):
        r = by_run.get((round(g[i], 9), int(seeds[i])))
        settle = None
        if r is not None:
            if r["tau_m"] is None or abs(r["tau_m"] - tau[i]) > 0.02:
                raise SystemExit(f"run {r['id']} (Γ_f {g[i]:g}, seed {seeds[i]}) melted at {r['tau_m']} s, "
                                 f"the pool's run at {tau[i]:g} s: not the same trajectory")
            settle = settling(*series(r, after_s))[1]
        if settle is None:
            cens[i], horizon[i] = True, tau[i]
        else:
            tau[i], repeated[i] = max(settle, tau[i]), True
    return g, tau, cens, horizon, repeated


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", nargs="+", required=True)
    ap.add_argument("--figure", type=Path)
    ap.add_argument("--pool", help="fit this pool's settled times (see above), e.g. @e099-kn24k")
    ap.add_argument("--after-melted", type=float, metavar="S",
                    help="read every run only up to τ_m + 2 + S s, as if run with --after-melted S")
    args = ap.parse_args(argv)

    from server.database import make_engine
    from server.settings import load_settings
    from server.store import Store

    store = Store(make_engine(load_settings().resolved_database_url))
    runs = [r for name in args.sweep for r in load(store, name)[1] if r["status"] == "completed"]
    runs.sort(key=lambda r: (r["gamma_f"], r["realization"]))
    print("| run | Γ_f | real. | seed | ran to, s | τ_m, s | Φ_s ≤ 0.1 held, s | Φ_s ≤ 0.05 held, s | "
          "liquid's Φ_s (last 2 s) | settled (±0.05, 1 s mean), s | settled − τ_m, s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")

    def fmt(x):
        return "—" if x is None else f"{x:.2f}"

    read = [(r, *series(r, args.after_melted)) for r in runs]
    settled = [settling(t, phi) for _, t, phi in read]
    for (r, t, phi), (level, settle) in zip(read, settled, strict=True):
        delay = None if settle is None or r["tau_m"] is None else settle - r["tau_m"]
        print(f"| {r['id']} | {r['gamma_f']:g} | {r['realization']} | {r['seed']} | {t[-1]:.1f} | "
              f"{fmt(r['tau_m'])} | {fmt(first_held(t, phi, 0.1))} | {fmt(first_held(t, phi, 0.05))} | "
              f"{level:.3f} | {'not settled' if settle is None else fmt(settle)} | {fmt(delay)} |")
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        cols = min(4, len(runs))
        rows = -(-len(runs) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
        for ax in axes.flat[len(runs):]:
            ax.set_visible(False)
        for ax, (r, t, phi), (level, settle) in zip(axes.flat, read, settled, strict=False):
            ax.plot(t, phi, ".", ms=2, color="0.4", label="twin Φ_s")
            if r["tau_m"] is not None:
                ax.axvline(r["tau_m"], color="C0", label=f"τ_m {r['tau_m']:.2f} s (Φ_s ≤ 0.2)")
            if settle is not None:
                ax.axvline(settle, color="C3", ls="--", label=f"settled {settle:.2f} s")
            ax.axhline(level, color="C3", lw=0.8, ls=":")
            ax.set(title=f"Γ_f = {r['gamma_f']:g} (run {r['id']}, seed {r['seed']})", xlabel="t, s",
                   ylabel="Φ_s", ylim=(0, 1.05))
            ax.legend(fontsize=7)
        fig.tight_layout()
        args.figure.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.figure, dpi=110)
        print(f"\nfigure: {args.figure}")
    if args.pool:
        g, tau, cens, horizon, repeated = settled_pool(args.pool, runs, args.after_melted)
        print(f"\n{args.pool}: {repeated.sum()} of {g.size} runs repeated here count with their settled "
              f"time; bootstrap of {N_BOOTSTRAP}\n")
        print("| pool | runs (censored) | free fit: Γ_c, ν, A | bench's Γ_c, ν held: A, σ; p χ², bootstrap | "
              "bench's Γ_c, A held: ν, σ; p χ², bootstrap |")
        print("|---|---|---|---|---|")
        print(fit_row(f"{args.pool}, settled", g, tau, cens, horizon))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
