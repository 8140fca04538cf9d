"""Scenes 4 and 5 of the speed-against-accuracy study: a 10 × 10 layer at Γ = 2 (crystal) or 4.25
(melting scene) for 5 s, per preset.

    .venv/bin/python benchmarks/layer_accuracy.py                  # draft, standard, reference; seeds 0 1
    .venv/bin/python benchmarks/layer_accuracy.py --duration 1 --seeds 0
    .venv/bin/python benchmarks/layer_accuracy.py --gamma 4.25 --seeds 0 1 2 3    # scene 5

For each preset (twin.presets) and seed: the study's lattice quenched straight to Γ = 2 (60 Hz), frames
every 1/29 s (not commensurate with the shaking), and over the frames after the first 0.5 s:

- ``rattle_rms_d``: RMS in-plane distance of the cube centres from their own mean position, / d;
- ``g_d``, ``g_sqrt2d``, ``g_2d``: heights of the time-averaged g(r) peaks near d, √2 d and 2 d;
- ``phi_s``: mean solid fraction; ``max_overlap_d``: the largest overlap of the run, / d;
- ``n_c``: cubes out of the layer at the end, ``tau_1`` the first escape (None: none), ``tau_m`` the
  melting time (censored at the run's end when it did not melt), ``phi_s_t`` Φ_s at whole seconds.

Scene 5 is compared as distributions over seeds: per preset the mean and its standard error of each
observable (``per_preset``), since single runs of a melting layer are not comparable seed by seed. Where
the layer melts, ``per_preset[p]["tau_m"]`` holds the melting times (censored ones as lower bounds),
their mean and standard error, and against the reference's: the difference of the means over their
combined standard error and the two-sample Kolmogorov–Smirnov p-value (both only when no run of either
is censored). The defaults do not melt at Γ_f = 4.25 (docs/calibration.md); they do at 8,

    .venv/bin/python benchmarks/layer_accuracy.py --gamma 8 --seeds 0 1 2 3 4 5 6 7 8 9 10 11 --duration 6

The crystal is chaotic: two seeds of one preset differ as much as two presets may. So the table gives,
per observable, each preset's relative difference from the reference preset (same seed), next to the
reference's own seed-to-seed difference — a preset error below that scatter is not resolved.

Writes benchmarks/results/layer_accuracy.json (Γ = 2) or layer_accuracy_g<Γ>.json; runs of the same Γ and
duration already there are kept, so more seeds can be added later.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))

import numpy as np  # noqa: E402

from drivers.protocol import QuenchProtocol  # noqa: E402
from twin.engine import Simulation  # noqa: E402
from twin.observables import EscapeTracker, LayerObservables, MeltingDetector  # noqa: E402
from twin.presets import apply_preset  # noqa: E402
from twin.scene import Scene  # noqa: E402

GAMMA = 2.0
F_HZ = 60.0
FRAME_S = 1.0 / 29.0
SKIP_S = 0.5
PEAKS = {"g_d": (0.9, 1.1), "g_sqrt2d": (1.3, 1.5), "g_2d": (1.9, 2.1)}
OBSERVABLES = ("rattle_rms_d", *PEAKS, "phi_s", "n_c")


def one(preset: str, seed: int, duration_s: float, gamma: float = GAMMA) -> dict:
    applied = apply_preset(preset, Scene(lattice=(10, 10)))
    scene = applied.scene
    d = scene.materials.side_m
    obs = LayerObservables(side=d, box=scene.box, r_max=3 * d)
    xy, g, phi = [], [], []
    tracker, melt, phi_t = EscapeTracker(side=d), MeltingDetector(), {}

    def on_frame(f):
        r = obs.compute(f)
        tracker.update(f, r)
        melt.update(float(f.t), float(r.phi_s))
        if str(int(f.t)) not in phi_t:  # str: the keys the results file gives back
            phi_t[str(int(f.t))] = float(r.phi_s)  # the first frame of each whole second
        if f.t < SKIP_S:
            return
        xy.append(np.asarray(f.positions)[:, :2].copy())
        g.append(r.rdf_g)
        phi.append(r.phi_s)
        on_frame.r = r.rdf_r

    proto = QuenchProtocol.quench(0.0, gamma, prep_s=0, f_hz=F_HZ, duration_s=duration_s)
    sim = Simulation(scene, proto, seed=seed, dt=applied.dt, threads=2, frame_interval_s=FRAME_S,
                     on_frame=on_frame)
    w0 = time.perf_counter()
    summ = sim.run()
    wall = time.perf_counter() - w0
    xy = np.array(xy)
    rattle = np.sqrt(((xy - xy.mean(axis=0)) ** 2).sum(axis=2).mean()) / d
    g_mean = np.mean(g, axis=0)
    r_d = on_frame.r / d
    out = {"preset": preset, "seed": seed, "gamma": gamma, "dt": applied.dt, "duration_s": duration_s,
           "frames": len(phi), "rattle_rms_d": float(rattle), "phi_s": float(np.mean(phi)),
           "n_c": int(tracker.n_c), "tau_1": tracker.tau_nc(1), "tau_m": melt.result(sim.t).to_dict(),
           "phi_s_t": phi_t, "max_overlap_d": summ.max_overlap_m / d, "wall_s": wall,
           "cube_steps_per_s": scene.n * summ.steps / wall}
    for name, (lo, hi) in PEAKS.items():
        out[name] = float(g_mean[(r_d >= lo) & (r_d <= hi)].max())
    return out


def mean_and_error(values) -> tuple[float, float]:
    """Mean and its standard error (0 for a single value)."""
    v = np.asarray(values, float)
    return float(v.mean()), float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else 0.0


def melting_times(mine: list[dict], ref: list[dict] | None) -> dict:
    """τ_m of one preset's runs, and how its distribution compares with the reference preset's runs
    (``ref``; None for the reference itself)."""
    from scipy.stats import ks_2samp

    def values(rs):
        return [r["tau_m"]["value_s"] for r in rs if not r["tau_m"]["censored"]]

    out = {"values_s": values(mine), "censored_above_s": [r["tau_m"]["lower_bound_s"] for r in mine
                                                          if r["tau_m"]["censored"]]}
    if out["values_s"]:
        out["mean_s"], out["standard_error_s"] = mean_and_error(out["values_s"])
    v, w = values(mine), values(ref or [])
    if ref and len(v) == len(mine) >= 2 and len(w) == len(ref) >= 2:
        (mv, ev), (mw, ew) = mean_and_error(v), mean_and_error(w)
        out["vs_reference"] = {"mean_difference_over_se": (mv - mw) / np.hypot(ev, ew) if ev or ew else None,
                               "ks_p": float(ks_2samp(v, w).pvalue)}
    return out


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b) if b else float("nan")


def save(args, runs: list[dict], **summary) -> None:
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": args.command, "gamma": args.gamma, "lattice": 10, "runs": runs,
                                    **summary}, indent=1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", nargs="+", default=["draft", "standard", "reference"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--duration", type=float, default=5.0, help="simulated s per run")
    ap.add_argument("--gamma", type=float, default=GAMMA, help="Γ_f: 2 is scene 4, 4.25 scene 5")
    ap.add_argument("--out", type=Path, default=None,
                    help="default: benchmarks/results/layer_accuracy[_g<Γ>].json")
    args = ap.parse_args(argv)
    args.command = "benchmarks/layer_accuracy.py " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.out is None:
        name = "layer_accuracy.json" if args.gamma == GAMMA else f"layer_accuracy_g{args.gamma:g}.json"
        args.out = ROOT / "benchmarks" / "results" / name
    # resumable: runs of the same Γ and duration already in the results file are kept, not re-run
    old = json.loads(args.out.read_text())["runs"] if args.out.exists() else []
    kept = {(r["preset"], r["seed"]): r for r in old
            if r["gamma"] == args.gamma and r["duration_s"] == args.duration}
    runs = []
    for seed in args.seeds:
        for p in args.presets:
            if (p, seed) in kept:
                runs.append(kept[(p, seed)])
                continue
            r = one(p, seed, args.duration, args.gamma)
            runs.append(r)
            save(args, runs)  # nothing measured is lost if a later run fails
            print(json.dumps({k: (round(v, 5) if isinstance(v, float) else v) for k, v in r.items()}),
                  flush=True)
    by = {(r["preset"], r["seed"]): r for r in runs}
    table = {}
    ref_seeds = [s for s in args.seeds if ("reference", s) in by]
    for p in args.presets:
        row = {}
        for o in OBSERVABLES:
            errs = [rel(by[(p, s)][o], by[("reference", s)][o]) for s in ref_seeds if (p, s) in by]
            errs = [e for e in errs if np.isfinite(e)]  # none where the reference's value is 0
            row[o] = float(np.median(errs)) if errs else None
        table[p] = row
    per_preset = {}
    for p in args.presets:
        mine = [r for r in runs if r["preset"] == p]
        per_preset[p] = {o: mean_and_error([r[o] for r in mine]) for o in (*OBSERVABLES, "max_overlap_d")}
        per_preset[p]["melted"] = f"{sum(not r['tau_m']['censored'] for r in mine)}/{len(mine)}"
        per_preset[p]["tau_m"] = melting_times(
            mine, None if p == "reference" else [r for r in runs if r["preset"] == "reference"])
        per_preset[p]["tau_1"] = [r["tau_1"] for r in mine]
        per_preset[p]["phi_s_t"] = {t: mean_and_error([r["phi_s_t"][t] for r in mine if t in r["phi_s_t"]])
                                    for t in sorted({t for r in mine for t in r["phi_s_t"]}, key=int)}
    print("per preset, mean ± standard error over seeds:")
    for p, row in per_preset.items():
        print(f"  {p:10s} " + "  ".join(f"{o}={row[o][0]:.4g}±{row[o][1]:.2g}" for o in ("phi_s", "n_c",
                                                                                        "rattle_rms_d"))
              + f"  melted {row['melted']}  τ_1 {row['tau_1']}")
        tau = row["tau_m"]
        if "mean_s" in tau:
            line = (f"  {'':10s} τ_m = {tau['mean_s']:.3g} ± {tau['standard_error_s']:.2g} s over "
                    f"{len(tau['values_s'])} runs")
            vs = tau.get("vs_reference")
            if vs:
                z = vs["mean_difference_over_se"]
                line += f"; against reference: Δ/SE {'-' if z is None else f'{z:.2g}'}, KS p {vs['ks_p']:.2g}"
            print(line)
    scatter = None
    if len(ref_seeds) >= 2:
        a, b = by[("reference", ref_seeds[0])], by[("reference", ref_seeds[1])]
        scatter = {o: rel(a[o], b[o]) if np.isfinite(rel(a[o], b[o])) else None for o in OBSERVABLES}
    print("relative difference from the reference preset (median over seeds):")
    for p, row in table.items():
        print(f"  {p:10s} " + "  ".join(f"{o}={v:.3g}" for o, v in row.items() if v is not None))
    if scatter:
        print("  reference seed-to-seed: " + "  ".join(f"{o}={v:.3g}" for o, v in scatter.items()
                                                        if v is not None))
    save(args, runs, relative_to_reference=table, reference_seed_scatter=scatter, per_preset=per_preset)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
