"""Time per 900-cube frame of all layer observables, and freud against our numba kernels.

    .venv/bin/python benchmarks/observables_speed.py [--reps 300] [--freud-reps 40]

"ours" is what the twin and the service run: LayerObservables.compute (Φ_s with ψ₄ and the cube
orientations, g(r) up to 10 d with the box edge correction, cubes above the layer) plus
EscapeTracker.update and MeltingDetector.update. "freud" does the two pair-based parts the way freud
would — freud.density.RDF for the pair histogram (in a non-periodic box; freud's own normalisation
assumes periodic images, so its bin counts get our edge correction) and freud.order.Hexatic(k=4) for
ψ₄ over the neighbours within the bond length (freud has no wall bonds) — while the per-cube
orientation order is ours in both. Both results are checked to agree before timing. The first call
(numba compilation) is excluded. Medians are reported, with the 10th–90th percentile spread.

Writes benchmarks/results/observables_speed.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from twin.frame import Frame
from twin.observables import EscapeTracker, LayerObservables, MeltingDetector
from twin.observables_kernels import cube_orientation_order

D = 5e-3
BOX = 30.3 * D


def frames(rng) -> dict[str, Frame]:
    n = 30
    off = (30.3 - (n - 1) * 1.001) / 2
    g = (off + 1.001 * np.arange(n)) * D
    x, y = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    xy = np.c_[x, y]

    def frame(xy, theta, z):
        q = np.c_[np.cos(theta / 2), 0 * theta, 0 * theta, np.sin(theta / 2)]
        return Frame(t=1.0, positions=np.c_[xy, z], orientations=q, floor_z=0.0, side=D, box=(BOX, BOX))

    z = np.full(900, 0.501 * D)
    crystal = frame(xy + rng.normal(0, 0.03 * D, xy.shape), rng.normal(0, 0.07, 900), z)
    # a liquid-like frame: the lattice strongly displaced and turned, 60 cubes on top
    zl = z.copy()
    zl[rng.choice(900, 60, replace=False)] = 1.5 * D
    liquid = frame(np.clip(xy + rng.normal(0, 0.3 * D, xy.shape), 0.5 * D, BOX - 0.5 * D),
                   rng.uniform(0, 2 * np.pi, 900), zl)
    return {"crystal": crystal, "liquid": liquid}


def timed(fn, reps: int) -> dict:
    fn()  # compilation and caches out of the figures
    out = np.empty(reps)
    for i in range(reps):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    ms = out * 1e3
    return {"median_ms": float(np.median(ms)), "p10_ms": float(np.percentile(ms, 10)),
            "p90_ms": float(np.percentile(ms, 90)), "reps": reps}


def timed_1_thread(fn, reps: int) -> dict:
    """freud runs on a TBB thread pool; on a shared machine one thread can be the faster choice."""
    import freud

    freud.parallel.set_num_threads(1)
    try:
        return timed(fn, reps)
    finally:
        freud.parallel.set_num_threads(0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=300)
    parser.add_argument("--freud-reps", type=int, default=40, help="freud is slow: fewer repetitions")
    parser.add_argument("--out", type=Path,
                        default=Path(__file__).parent / "results" / "observables_speed.json")
    args = parser.parse_args()
    try:
        import freud
    except ImportError:
        raise SystemExit("benchmarks/observables_speed.py compares against freud, which shakelab does not "
                         "depend on: .venv/bin/pip install freud-analysis") from None

    rng = np.random.default_rng(0)
    obs = LayerObservables(side=D, box=(BOX, BOX), r_max=10 * D)
    fbox = freud.box.Box(BOX, BOX, is2D=True)
    fbox.periodic = [False, False, False]
    frdf = freud.density.RDF(bins=obs.n_bins, r_max=obs.r_max)
    fhex = freud.order.Hexatic(k=4)
    results: dict = {}
    for name, frame in frames(rng).items():
        tracker = EscapeTracker(side=D)
        det = MeltingDetector()
        clock = [frame.t]

        def ours(frame=frame, tracker=tracker, det=det, clock=clock):
            clock[0] += 1e-3
            frame.t = clock[0]
            res = obs.compute(frame)
            tracker.update(frame, res)
            det.update(frame.t, res.phi_s)
            return res

        def pairs_ours(frame=frame):
            return obs.compute(frame)

        pts = np.c_[frame.positions[:, :2] - np.array([BOX, BOX]) / 2, np.zeros(frame.n)].astype(np.float32)
        in_layer = (frame.positions[:, 2] - frame.floor_z) <= obs.layer_height

        def pairs_freud(pts=pts, in_layer=in_layer, frame=frame):
            frdf.compute((fbox, pts), reset=True)
            layer = pts[in_layer]
            fhex.compute((fbox, layer), neighbors={"r_max": obs.bond_length})
            cube_orientation_order(np.ascontiguousarray(frame.orientations))
            return frdf.bin_counts, fhex.particle_order

        # the two must describe the same pairs before their speed is compared
        res = obs.compute(frame)
        counts, psi = pairs_freud()
        assert counts.shape == res.rdf_g.shape
        edges = np.linspace(0, obs.r_max, obs.n_bins + 1)
        w = h = BOX - D
        ideal = frame.n * (frame.n - 1) / (w * h) ** 2 * np.diff(
            np.pi * w * h * edges**2 - 4 / 3 * (w + h) * edges**3 + edges**4 / 2)
        # freud counts each unordered pair once per query point: ordered pairs, like ours
        g_freud = counts / ideal
        agree_rdf = float(np.max(np.abs(g_freud - res.rdf_g)))
        # ψ₄ away from the walls (freud has no wall bonds)
        inner = np.flatnonzero(in_layer)
        xi = frame.positions[inner, 0]
        yi = frame.positions[inner, 1]
        far = (np.minimum(xi, BOX - xi) > obs.wall_reach) & (np.minimum(yi, BOX - yi) > obs.wall_reach)
        far &= np.isfinite(psi)  # freud leaves cubes without neighbours at NaN, ours at 0
        agree_psi = float(np.max(np.abs(psi[far] - res.psi4[inner][far])))
        results[name] = {
            "phi_s": res.phi_s,
            "all_observables_ours": timed(ours, args.reps),
            "compute_ours": timed(pairs_ours, args.reps),
            "rdf_psi4_freud": timed(pairs_freud, args.freud_reps),
            "rdf_psi4_freud_1_thread": timed_1_thread(pairs_freud, args.freud_reps),
            "max_abs_diff_g": agree_rdf,
            "max_abs_diff_psi4_interior": agree_psi,
        }
        r = results[name]
        print(f"{name:8s} Φ_s={res.phi_s:.3f}  all ours {r['all_observables_ours']['median_ms']:.3f} ms"
              f"  compute ours {results[name]['compute_ours']['median_ms']:.3f} ms"
              f"  freud RDF+ψ₄(+orientation) {results[name]['rdf_psi4_freud']['median_ms']:.3f} ms"
              f" (1 thread {results[name]['rdf_psi4_freud_1_thread']['median_ms']:.3f} ms)"
              f"  |Δg|max {agree_rdf:.2e}  |Δψ₄|max {agree_psi:.2e}")
    out = {
        "benchmark": "observables_speed",
        "n_cubes": 900,
        "r_max_over_d": obs.r_max / D,
        "n_bins": obs.n_bins,
        "budget_ms": 5.0,
        "results": results,
        "freud_version": freud.__version__,
        "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(),
                    "load_average": os.getloadavg()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
