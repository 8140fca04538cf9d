"""Top views of a quenched layer, each cube coloured by what the solid fraction Φ_s makes of it.

    .venv/bin/python tools/layer_snapshot.py --friction 0.05 --lattice 30 --gamma-f 4.25 \
        --times 0.5 1.5 3.9 --out docs/figures/layer_mu005.png

Runs one twin quench (standard preset, straight from the study's lattice to Γ_f at 60 Hz, seed 0 unless
``--seed``) and draws, at each requested time, every cube's outline seen from above. Colours: solid
(counted in Φ_s); slipped — in the layer, upright and aligned with the lattice but with bonds that are
no longer square (ψ₄ below its bar: a row displaced along its neighbours); other liquid (tilted, turned
or with too few bonds); off the layer in place (jumping above its own site); escaped (on top of the
layer). Needs matplotlib (the ``docs`` extra).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from drivers.protocol import QuenchProtocol  # noqa: E402
from twin.engine import Simulation  # noqa: E402
from twin.observables import LayerObservables  # noqa: E402
from twin.presets import apply_preset  # noqa: E402
from twin.scene import Materials, Scene  # noqa: E402

COLOURS = {"solid": "#4c78a8", "slipped": "#f2b701", "liquid": "#e45756", "off the layer": "#b279a2",
           "escaped": "#222222"}
CORNERS = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)])


def classify(layer) -> np.ndarray:
    """Per cube one of COLOURS' keys."""
    kind = np.where(layer.solid_mask, "solid", "liquid").astype(object)
    kind[layer.slipped_mask] = "slipped"
    kind[~layer.in_layer_mask] = "off the layer"
    kind[layer.escaped_mask] = "escaped"
    return kind


def outline(centre, rot, d):
    """Convex outline (k, 2) of a cube seen from above, in units of d."""
    from scipy.spatial import ConvexHull

    pts = (CORNERS * d) @ rot.T + centre
    hull = ConvexHull(pts[:, :2])
    return pts[hull.vertices, :2] / d


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--restitution", type=float, default=Materials.restitution_cube, help="cube–cube ε")
    ap.add_argument("--friction", type=float, default=Materials.friction_cube, help="cube–cube μ_m")
    ap.add_argument("--lattice", type=int, default=30)
    ap.add_argument("--gamma-f", type=float, default=4.25)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--times", type=float, nargs="+", required=True, help="frame times, s after the quench")
    ap.add_argument("--out", type=Path, required=True, help="PNG file")
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Polygon

    mat = Materials(restitution_cube=args.restitution, friction_cube=args.friction)
    applied = apply_preset("standard", Scene(lattice=(args.lattice, args.lattice), materials=mat))
    scene = applied.scene
    d = scene.materials.side_m
    obs = LayerObservables(side=d, box=scene.box, r_max=3 * d)
    wanted = sorted(args.times)
    shots = []

    def on_frame(f):
        if len(shots) < len(wanted) and f.t >= wanted[len(shots)] - 1e-9:
            shots.append((f, obs.compute(f)))

    protocol = QuenchProtocol.quench(0.0, args.gamma_f, prep_s=0, f_hz=60.0, duration_s=wanted[-1] + 0.01)
    Simulation(scene, protocol, seed=args.seed, dt=applied.dt, threads=2, frame_interval_s=0.01,
               on_frame=on_frame).run()
    fig, axes = plt.subplots(1, len(shots), figsize=(5.2 * len(shots), 5.6), squeeze=False)
    for ax, (f, layer) in zip(axes[0], shots, strict=True):
        kind = classify(layer)
        rot = Rotation.from_quat(f.orientations[:, [1, 2, 3, 0]]).as_matrix()  # scipy's order: x, y, z, w
        order = np.argsort(f.positions[:, 2])  # higher cubes drawn over lower ones
        for i in order:
            ax.add_patch(Polygon(outline(f.positions[i], rot[i], d), closed=True, fc=COLOURS[kind[i]],
                                 ec="k", lw=0.3))
        ax.set_xlim(0, scene.box[0] / d)
        ax.set_ylim(0, scene.box[1] / d)
        ax.set_aspect("equal")
        counts = {k: int((kind == k).sum()) for k in COLOURS}
        ax.set_title(f"t = {f.t:.2f} s   Φ_s = {layer.phi_s:.2f}\n"
                     + ", ".join(f"{k} {v}" for k, v in counts.items() if k != "solid"), fontsize=9)
        ax.set_xlabel("x / d")
    axes[0][0].set_ylabel("y / d")
    fig.legend(handles=[Patch(fc=c, ec="k", label=k) for k, c in COLOURS.items()], loc="lower center",
               ncol=len(COLOURS), frameon=False)
    fig.suptitle(f"{args.lattice} × {args.lattice} at Γ_f = {args.gamma_f:g}, ε = {args.restitution:g}, "
                 f"μ_m = {args.friction:g}, seed {args.seed}")
    fig.tight_layout(rect=(0, 0.07, 1, 0.93))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")
    for f, layer in shots:
        kind = classify(layer)
        print(f"t {f.t:.2f} s: Φ_s {layer.phi_s:.3f}; "
              + ", ".join(f"{k} {int((kind == k).sum())}" for k in COLOURS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
