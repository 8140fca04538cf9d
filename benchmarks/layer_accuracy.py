"""Scene 4 of the speed-against-accuracy study: a 10 × 10 crystal at Γ = 2 for 5 s, per preset.

    .venv/bin/python benchmarks/layer_accuracy.py                  # draft, standard, reference; seeds 0 1
    .venv/bin/python benchmarks/layer_accuracy.py --duration 1 --seeds 0

For each preset (twin.presets) and seed: the study's lattice quenched straight to Γ = 2 (60 Hz), frames
every 1/29 s (not commensurate with the shaking), and over the frames after the first 0.5 s:

- ``rattle_rms_d``: RMS in-plane distance of the cube centres from their own mean position, / d;
- ``g_d``, ``g_sqrt2d``, ``g_2d``: heights of the time-averaged g(r) peaks near d, √2 d and 2 d;
- ``phi_s``: mean solid fraction; ``max_overlap_d``: the largest overlap of the run, / d.

The crystal is chaotic: two seeds of one preset differ as much as two presets may. So the table gives,
per observable, each preset's relative difference from the reference preset (same seed), next to the
reference's own seed-to-seed difference — a preset error below that scatter is not resolved.

Writes benchmarks/results/layer_accuracy.json.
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
from twin.observables import LayerObservables  # noqa: E402
from twin.presets import apply_preset  # noqa: E402
from twin.scene import Scene  # noqa: E402

GAMMA = 2.0
F_HZ = 60.0
FRAME_S = 1.0 / 29.0
SKIP_S = 0.5
PEAKS = {"g_d": (0.9, 1.1), "g_sqrt2d": (1.3, 1.5), "g_2d": (1.9, 2.1)}
OBSERVABLES = ("rattle_rms_d", *PEAKS, "phi_s")


def one(preset: str, seed: int, duration_s: float) -> dict:
    applied = apply_preset(preset, Scene(lattice=(10, 10)))
    scene = applied.scene
    d = scene.materials.side_m
    obs = LayerObservables(side=d, box=scene.box, r_max=3 * d)
    xy, g, phi = [], [], []

    def on_frame(f):
        if f.t < SKIP_S:
            return
        r = obs.compute(f)
        xy.append(np.asarray(f.positions)[:, :2].copy())
        g.append(r.rdf_g)
        phi.append(r.phi_s)
        on_frame.r = r.rdf_r

    proto = QuenchProtocol.quench(0.0, GAMMA, prep_s=0, f_hz=F_HZ, duration_s=duration_s)
    sim = Simulation(scene, proto, seed=seed, dt=applied.dt, threads=2, frame_interval_s=FRAME_S,
                     on_frame=on_frame)
    w0 = time.perf_counter()
    summ = sim.run()
    wall = time.perf_counter() - w0
    xy = np.array(xy)
    rattle = np.sqrt(((xy - xy.mean(axis=0)) ** 2).sum(axis=2).mean()) / d
    g_mean = np.mean(g, axis=0)
    r_d = on_frame.r / d
    out = {"preset": preset, "seed": seed, "dt": applied.dt, "duration_s": duration_s,
           "frames": len(phi), "rattle_rms_d": float(rattle), "phi_s": float(np.mean(phi)),
           "max_overlap_d": summ.max_overlap_m / d, "wall_s": wall,
           "cube_steps_per_s": scene.n * summ.steps / wall}
    for name, (lo, hi) in PEAKS.items():
        out[name] = float(g_mean[(r_d >= lo) & (r_d <= hi)].max())
    return out


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b) if b else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", nargs="+", default=["draft", "standard", "reference"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--duration", type=float, default=5.0, help="simulated s per run")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "layer_accuracy.json")
    args = ap.parse_args(argv)
    runs = []
    for seed in args.seeds:
        for p in args.presets:
            r = one(p, seed, args.duration)
            runs.append(r)
            print(json.dumps({k: (round(v, 5) if isinstance(v, float) else v) for k, v in r.items()}),
                  flush=True)
    by = {(r["preset"], r["seed"]): r for r in runs}
    table = {}
    ref_seeds = [s for s in args.seeds if ("reference", s) in by]
    for p in args.presets:
        row = {}
        for o in OBSERVABLES:
            errs = [rel(by[(p, s)][o], by[("reference", s)][o]) for s in ref_seeds if (p, s) in by]
            row[o] = float(np.median(errs)) if errs else None
        table[p] = row
    scatter = None
    if len(ref_seeds) >= 2:
        a, b = by[("reference", ref_seeds[0])], by[("reference", ref_seeds[1])]
        scatter = {o: rel(a[o], b[o]) for o in OBSERVABLES}
    print("relative difference from the reference preset (median over seeds):")
    for p, row in table.items():
        print(f"  {p:10s} " + "  ".join(f"{o}={v:.3g}" for o, v in row.items() if v is not None))
    if scatter:
        print("  reference seed-to-seed: " + "  ".join(f"{o}={v:.3g}" for o, v in scatter.items()))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = "benchmarks/layer_accuracy.py " + " ".join(argv or sys.argv[1:])
    args.out.write_text(json.dumps({"command": command, "gamma": GAMMA, "lattice": 10, "runs": runs,
                                    "relative_to_reference": table, "reference_seed_scatter": scatter},
                                   indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
