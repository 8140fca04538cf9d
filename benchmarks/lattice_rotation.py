"""The twin issue's lattice check over seeds and steps: the 10 × 10 lattice quenched to Γ = 2 (60 Hz)
for 2 s — largest rotation of any cube from its start (degrees), highest centre above the floor (/ d),
largest overlap (/ d) — for each box margin, seed and time step. The box is N d + λ wide: λ = 0.1 d
gives a 10 × 10 layer the study's filling fraction (0.98, as 30 × 30 at λ = 0.3 d); at λ = 0.3 d it is
0.943, and the looser layer's cubes rock further while they hop. The test (tests/test_twin_dynamics.py)
runs one seed at the recommended step; this shows how far from the 10° bar the other seeds and steps land.

    .venv/bin/python benchmarks/lattice_rotation.py     # λ 0.1 and 0.3 d, dt 10 and 2.5 µs, seeds 0-3

Writes benchmarks/results/lattice_rotation.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))

import numpy as np  # noqa: E402

from drivers.protocol import QuenchProtocol  # noqa: E402
from twin.engine import Simulation  # noqa: E402
from twin.scene import Scene  # noqa: E402


def one(margin: float, dt: float, seed: int) -> dict:
    scene = Scene(lattice=(10, 10), margin=margin)
    d = scene.materials.side_m
    proto = QuenchProtocol.quench(1.68, 2.0, prep_s=0, f_hz=60, duration_s=2.0)
    sim = Simulation(scene, proto, seed=seed, frame_interval_s=0.05, dt=dt)
    frames = []
    sim.on_frame = frames.append
    sim.run()
    rotation = max(float(np.degrees(2 * np.arccos(np.clip(np.abs(f.orientations[:, 0]), 0, 1))).max())
                   for f in frames)
    height = max(float((f.positions[:, 2] - f.floor_z).max()) for f in frames) / d
    return {"margin_d": margin, "filling_fraction": scene.n * d * d / (scene.box[0] * scene.box[1]),
            "dt": dt, "seed": seed, "max_rotation_deg": rotation, "max_height_d": height,
            "max_overlap_d": sim.max_overlap_m / d}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--margins", type=float, nargs="+", default=[0.1, 0.3], help="λ / d")
    ap.add_argument("--dts", type=float, nargs="+", default=[1e-5, 2.5e-6], help="time steps, s")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "lattice_rotation.json")
    args = ap.parse_args(argv)
    rows = []
    for margin in args.margins:
        for dt in args.dts:
            for seed in args.seeds:
                r = one(margin, dt, seed)
                rows.append(r)
                print(f"λ {margin:g} d (φ {r['filling_fraction']:.3f}), dt {dt:.3g} s, seed {seed}: "
                      f"rotation {r['max_rotation_deg']:.2f}°, height "
                      f"{r['max_height_d']:.3f} d, overlap {r['max_overlap_d']:.4f} d", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = "benchmarks/lattice_rotation.py " + " ".join(argv or sys.argv[1:])
    args.out.write_text(json.dumps({"command": command, "rows": rows}, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
