"""How high one free cube hops on the twin's plate: the cheapest test of whether a contact setting can
lose cubes from the layer at all.

    .venv/bin/python benchmarks/single_cube_hop.py [--duration 10] [--seeds 3]

A cube leaves the layer when it rises above the escape height, 1.2 d over another cube (its centre;
resting on the plate it is at 0.5 d), and climbs onto a neighbour when its underside clears the
neighbour's top (1.5 d, upright). Two places, shaken at Γ_f from the start:

- **free**: one cube alone on a floor without walls. No neighbour takes energy from it: how high it
  gets is what the plate and the contact law alone allow.
- **cell**: one cube in a box of 1 d + λ (the study's λ = 0.3 d), walls of the floor's material: a
  cube among neighbours that it rubs and wedges against when it tilts (the study's layer is tighter
  still: its 0.3 d of slack is shared by 30 cubes a row).

Each setting runs ``--seeds`` initial velocities (the scene's random v0, ω0) for ``--duration`` s,
frames every 1 ms; the rows give the highest centre height (max over seeds), the median over seeds of
each seed's highest, and the fraction of the time above 1.0 d and 1.2 d.

The plate's own scale: a cube leaving the plate at its top speed V = Γ g / (2π f) rises V² / 2g, which
is printed beside (0.04 d at 78 Hz and Γ 4.2); a hop of 0.7 d (to 1.2 d) needs a take-off speed
about 4 V there, from impacts phased with the plate.

Writes benchmarks/results/single_cube_hop.json. Units: heights in d (the cube's side), times in s.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drivers.protocol import QuenchProtocol  # noqa: E402
from twin.engine import Simulation  # noqa: E402
from twin.observables import ESCAPE_HEIGHT_D  # noqa: E402
from twin.scene import G, Materials, Scene  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "single_cube_hop.json"

# the engine's defaults, the contact-law study's corner with the highest peaks (examples/
# contact_law_space.toml: ε_w and k_t/k_n at their top, ε_c, μ_w and the rounding at their bottom), the
# same with each law, and two settings outside the study's space: a perfectly elastic floor, and the
# setting tuned at 60 Hz (k_t/k_n 0.004: nearly frictionless impacts)
CORNER = {"restitution_cube": 0.5, "restitution_wall": 0.9, "kt_over_kn": 1.0, "friction_wall": 0.2,
          "rounding": 0.1}
SETTINGS = {
    "defaults": {},
    "study corner, shared": {"shared_contacts": True, **CORNER},
    "study corner, fixed": {"shared_contacts": False, **CORNER},
    "ε_w 0.9, k_t/k_n 2/7, rounding 0.2": {"restitution_wall": 0.9, "rounding": 0.2},
    "ε_w 1.0 (outside the space)": {"restitution_wall": 1.0},
    "tuned at 60 Hz: k_t/k_n 0.004 (outside)": {"kt_over_kn": 0.004, "restitution_cube": 0.99},
}
# in the cell, the walls' friction against none (μ_w sets the floor's and the walls' alike)
CELL_SETTINGS = {
    "defaults": {},
    "study corner, fixed": SETTINGS["study corner, fixed"],
    "μ_w 0 (floor and walls)": {"friction_wall": 0.0},
    "μ_w 0.35": {"friction_wall": 0.35},
    "tuned at 60 Hz: k_t/k_n 0.004 (outside)": SETTINGS["tuned at 60 Hz: k_t/k_n 0.004 (outside)"],
}
CASES = ([("free", f, g, name) for f, g in ((78.0, 4.2), (78.0, 3.9), (60.0, 4.2)) for name in SETTINGS]
         + [("cell", 78.0, 4.2, name) for name in CELL_SETTINGS])


def hop(materials: dict, f_hz: float, gamma: float, seed: int, duration_s: float,
        walls: bool = False) -> np.ndarray:
    """Centre heights over the plate, in d, every 1 ms of one cube shaken at Γ from the start: on a
    floor without walls, or (``walls``) in a box 1 d + 0.3 d wide."""
    scene = Scene(lattice=(1, 1), walls=walls, materials=Materials(**materials))
    protocol = QuenchProtocol.quench(1.68, gamma, prep_s=0.0, f_hz=f_hz, duration_s=duration_s)
    heights: list[float] = []
    side = scene.materials.side_m

    def on_frame(frame):
        heights.append((float(frame.positions[0][2]) - float(frame.floor_z)) / side)

    Simulation(scene, protocol, seed=seed, frame_interval_s=1e-3, on_frame=on_frame, threads=1).run()
    return np.asarray(heights)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="s of shaking per seed (default 10)")
    ap.add_argument("--seeds", type=int, default=3, help="initial velocities per setting (default 3)")
    args = ap.parse_args()
    hop({}, 78.0, 4.2, 0, 0.01)  # compile (or load) the kernels outside the figures
    rows = []
    t0 = time.perf_counter()
    for place, f_hz, gamma, name in CASES:
        materials = (SETTINGS if place == "free" else CELL_SETTINGS)[name]
        v_plate = gamma * G / (2 * math.pi * f_hz)
        plate_rise_d = v_plate ** 2 / (2 * G) / Materials().side_m
        peaks, above_1, above_12 = [], [], []
        for seed in range(args.seeds):
            h = hop(materials, f_hz, gamma, seed, args.duration, walls=place == "cell")
            peaks.append(float(h.max()))
            above_1.append(float((h > 1.0).mean()))
            above_12.append(float((h > ESCAPE_HEIGHT_D).mean()))
        row = {"place": place, "f_hz": f_hz, "gamma": gamma, "setting": name, "materials": materials,
               "seeds": args.seeds, "duration_s": args.duration,
               "highest_d": round(max(peaks), 4), "median_highest_d": round(float(np.median(peaks)), 4),
               "time_above_1d": round(float(np.mean(above_1)), 5),
               "time_above_1.2d": round(float(np.mean(above_12)), 5),
               "plate_top_speed_m_s": round(v_plate, 4), "plate_rise_d": round(plate_rise_d, 4)}
        rows.append(row)
        print(f"{place:4} {f_hz:g} Hz, Γ {gamma:g}, {name:42}: highest {row['highest_d']:.3f} d (median "
              f"{row['median_highest_d']:.3f}), time above 1.0 d {row['time_above_1d']:.4f}, above "
              f"1.2 d {row['time_above_1.2d']:.4f}", flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"command": "benchmarks/single_cube_hop.py " + " ".join(sys.argv[1:]),
                               "measured_at": time.strftime("%Y-%m-%d %H:%M"), "wall_s": round(
                                   time.perf_counter() - t0, 1), "loadavg_1_5_15": list(os.getloadavg()),
                               "escape_height_d": ESCAPE_HEIGHT_D, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
