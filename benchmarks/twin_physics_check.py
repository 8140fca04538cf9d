"""Is the physics unchanged? The first escape τ_1 and Φ_s(t) of this tree's engine against another's
(a git worktree of the commit before a change), over many seeds: for changes to the engine that are
not the same bit for bit (a different rounding makes the two trajectories part within milliseconds,
so only their statistics can agree).

    .venv/bin/python benchmarks/twin_physics_check.py --before /path/to/worktree/of/parent
    .venv/bin/python benchmarks/twin_physics_check.py --before ../wt-before --seeds 12 --lattice 16

Each run: a lattice × lattice layer quenched at t = 0 to Γ_f (default 4.2) at ``--f-hz`` (default 60)
with no preparation, for ``--duration`` s (default 3), frames every 10 ms, the
materials of twin_speed's melting state (k_t/k_n 0.004, ε_c 0.99, the planes' k_t/k_n 2/7), in which
cubes leave the layer within a second; the default materials lose none at 78 Hz, which would leave
τ_1 censored for every seed. The same seeds for both engines, ``--workers`` runs at a time, each
engine's runs in processes of its own tree (benchmarks/side_by_side.py).

Reported, this engine against the one before:
- τ_1 (twin.observables.EscapeTracker, escape height 1.2 d; a run with no escape counts as its
  duration and is flagged): the medians with 95 % bootstrap intervals, and the two-sample
  Kolmogorov–Smirnov test's statistic and p-value;
- Φ_s (twin.observables.LayerObservables) averaged over windows of ``--window`` s (default 0.25)
  centred on 0.5, 1, …: per window the medians, their intervals and the KS p-value;
- the smallest p-value over all tests, with the number of tests (with many tests, one small p-value
  is expected by chance: at 5 %, one in twenty).

Writes benchmarks/results/twin_physics_check.json (the runs and the tests).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from benchmarks.side_by_side import run_worker  # noqa: E402
from benchmarks.twin_speed import MELTING_MATERIALS  # noqa: E402

FRAME_S = 0.01
"""Frames every 10 ms: τ_1 of a layer melting within seconds is a tenth of a second, a few camera frames."""

RUN = r"""
import json, sys, time
from drivers.protocol import QuenchProtocol
from twin.engine import Simulation
from twin.observables import EscapeTracker, LayerObservables
from twin.scene import Materials, Scene
n, gamma_f, f_hz, duration, seed, frame_s, materials = (int(sys.argv[1]), float(sys.argv[2]),
    float(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5]), float(sys.argv[6]), json.loads(sys.argv[7]))
scene = Scene(lattice=(n, n), materials=Materials(**materials))
d = scene.materials.side_m
obs = LayerObservables(side=d, box=scene.box, r_max=min(3 * d, 0.999 * (min(scene.box) - d)))
esc = EscapeTracker(side=d)
t, phi = [], []
def on_frame(f):
    r = obs.compute(f)
    esc.update(f, r)
    t.append(float(f.t))
    phi.append(float(r.phi_s))
sim = Simulation(scene, QuenchProtocol.quench(0.0, gamma_f, prep_s=0, f_hz=f_hz, duration_s=duration),
                 seed=seed, frame_interval_s=frame_s, on_frame=on_frame, threads=1)
w0 = time.perf_counter()
sim.run()
print(json.dumps({"seed": seed, "t": t, "phi_s": phi, "tau_1": esc.tau_nc(1), "n_c": esc.n_c,
                  "steps": int(sim.step), "wall_s": time.perf_counter() - w0,
                  "max_overlap_d": sim.max_overlap_m / d}))
"""


def bootstrap_median(x: np.ndarray, rng: np.random.Generator, n: int = 4000) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the median."""
    meds = np.median(rng.choice(x, size=(n, x.size), replace=True), axis=1)
    return float(np.percentile(meds, 2.5)), float(np.percentile(meds, 97.5))


def compare(a: np.ndarray, b: np.ndarray, rng: np.random.Generator) -> dict:
    from scipy.stats import ks_2samp

    ks = ks_2samp(a, b)
    return {"this_median": float(np.median(a)), "this_ci95": bootstrap_median(a, rng),
            "before_median": float(np.median(b)), "before_ci95": bootstrap_median(b, rng),
            "ks_statistic": float(ks.statistic), "ks_p": float(ks.pvalue)}


def window_means(run: dict, centres: list[float], half: float) -> list[float]:
    t, phi = np.asarray(run["t"]), np.asarray(run["phi_s"])
    return [float(phi[(t >= c - half) & (t < c + half)].mean()) for c in centres]


def tests(runs: dict[str, list[dict]], duration: float, window: float) -> dict:
    rng = np.random.default_rng(0)
    out = {}
    tau = {k: np.array([r["tau_1"] if r["tau_1"] is not None else duration for r in rs])
           for k, rs in runs.items()}
    out["tau_1"] = compare(tau["this"], tau["before"], rng)
    out["tau_1"]["censored"] = {k: sum(r["tau_1"] is None for r in rs) for k, rs in runs.items()}
    centres = [c for c in np.arange(0.5, duration + 1e-9, 0.5) if c + window / 2 <= duration + 1e-9]
    means = {k: np.array([window_means(r, centres, window / 2) for r in rs]) for k, rs in runs.items()}
    out["phi_s"] = [dict(t_s=float(c), **compare(means["this"][:, i], means["before"][:, i], rng))
                    for i, c in enumerate(centres)]
    ps = [out["tau_1"]["ks_p"]] + [w["ks_p"] for w in out["phi_s"]]
    out["min_ks_p"], out["n_tests"] = float(min(ps)), len(ps)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, required=True,
                    help="a source tree (git worktree) of the engine to compare with")
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--lattice", type=int, default=16)
    ap.add_argument("--gamma-f", type=float, default=4.2)
    ap.add_argument("--f-hz", type=float, default=60.0)
    ap.add_argument("--duration", type=float, default=3.0, help="s after the quench")
    ap.add_argument("--window", type=float, default=0.25, help="Φ_s averaging window, s")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "twin_physics_check.json")
    args = ap.parse_args(argv)
    for name in ("seeds", "lattice", "workers"):
        if getattr(args, name) < (2 if name != "workers" else 1):
            ap.error(f"--{name} {getattr(args, name)}: too small (seeds and lattice ≥ 2, workers ≥ 1)")
    if not 0 < args.window <= args.duration:
        ap.error(f"--window {args.window}: must lie in (0, --duration]")

    engines = {"this": ROOT, "before": args.before.resolve()}
    jobs = [(k, s) for s in range(args.seeds) for k in engines]  # the two engines in turn
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    for tree in engines.values():  # compile (or load the cache) once per tree, untimed
        run_worker(tree, RUN, [4, args.gamma_f, args.f_hz, 0.01, 0, FRAME_S, json.dumps(MELTING_MATERIALS)])

    def one(job):
        k, seed = job
        r = run_worker(engines[k], RUN, [args.lattice, args.gamma_f, args.f_hz, args.duration, seed, FRAME_S,
                                         json.dumps(MELTING_MATERIALS)])
        tau = "none" if r["tau_1"] is None else f"{r['tau_1']:.3f} s"
        print(f"{k:6s} seed {seed:2d}: τ_1 {tau}, N_c {r['n_c']}, Φ_s end {r['phi_s'][-1]:.2f}, "
              f"{r['wall_s']:.0f} s", flush=True)
        return k, r

    runs: dict[str, list[dict]] = {k: [] for k in engines}
    with ThreadPoolExecutor(args.workers) as pool:
        for k, r in pool.map(one, jobs):
            runs[k].append(r)
    result = tests(runs, args.duration, args.window)
    tt = result["tau_1"]
    print(f"\nτ_1: this {tt['this_median']:.3f} s [{tt['this_ci95'][0]:.3f}, {tt['this_ci95'][1]:.3f}], "
          f"before {tt['before_median']:.3f} s [{tt['before_ci95'][0]:.3f}, {tt['before_ci95'][1]:.3f}], "
          f"KS D {tt['ks_statistic']:.2f} p {tt['ks_p']:.2f}; censored {tt['censored']}")
    for w in result["phi_s"]:
        print(f"Φ_s at {w['t_s']:.1f} s: this {w['this_median']:.3f}, before {w['before_median']:.3f}, "
              f"KS D {w['ks_statistic']:.2f} p {w['ks_p']:.2f}")
    print(f"smallest KS p {result['min_ks_p']:.3f} of {result['n_tests']} tests")
    doc = {"command": " ".join([Path(sys.argv[0]).as_posix()] + (argv or sys.argv[1:])),
           "before": str(engines["before"]), "lattice": args.lattice, "gamma_f": args.gamma_f,
           "f_hz": args.f_hz, "duration_s": args.duration, "seeds": args.seeds, "frame_s": FRAME_S,
           "window_s": args.window, "materials": MELTING_MATERIALS, "wall_s": time.perf_counter() - t0,
           "loadavg_before_after": [load0, os.getloadavg()], **result,
           "runs": runs}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
