"""Restitution of a cube landing flat, on an edge and on a vertex, on the floor and on another cube,
under each contact law, at the recommended step and at 1/8 of it.

    .venv/bin/python benchmarks/contact_restitution.py

Each case is measured at 8 impact phases (where in a step the contact begins, twin.contact_scenes):
rows give the mean, the smallest and the largest restitution and the value set (ε_w 0.8 for the
floor, ε_cube 0.6 for a cube). Writes benchmarks/results/contact_restitution.json.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from twin.contact_scenes import LANDINGS, TARGETS, recommended_dt, restitution  # noqa: E402
from twin.scene import Materials  # noqa: E402

PHASES = 8
OUT = ROOT / "benchmarks" / "results" / "contact_restitution.json"


def main() -> int:
    rows = []
    for shared in (False, True):
        mat = Materials(shared_contacts=shared)
        dt0 = recommended_dt(mat)
        for step, dt in (("recommended", dt0), ("recommended/8", dt0 / 8)):
            for target in TARGETS:
                set_value = mat.restitution_wall if target == "floor" else mat.restitution_cube
                for landing in LANDINGS:
                    eps = [restitution(target, landing, mat, dt, k / PHASES) for k in range(PHASES)]
                    row = {"shared_contacts": shared, "step": step, "dt": dt, "on": target,
                           "landing": landing, "set": set_value, "mean": sum(eps) / len(eps),
                           "min": min(eps), "max": max(eps), "phases": PHASES}
                    rows.append(row)
                    print(f"shared {shared!s:5} {step:14} {target:5} {landing:6}: mean {row['mean']:.3f} "
                          f"[{row['min']:.3f}, {row['max']:.3f}] (set {set_value})", flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    result = {"measured_at": time.strftime("%Y-%m-%d %H:%M"), "rows": rows}
    OUT.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
