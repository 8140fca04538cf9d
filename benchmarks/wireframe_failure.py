"""Where the study's wireframe cube fails geometrically, and what the spherocube does instead.

    .venv/bin/python benchmarks/wireframe_failure.py

Scene: a cube resting flat on the floor and a second one laid flat on top of it, shifted by (d/4, d/4):
its centre of mass is over the lower cube, but only one of its vertex spheres is, and that one is
above the lower cube's face opening (0.6 d wide; the sphere is 0.2 d across). The spherocube's flat top
face carries the upper cube at one side d above the lower one. The wireframe has no face there: the
vertex sphere passes into the lower cube, and the upper cube sinks into it. Printed and saved
(benchmarks/results/wireframe_failure.json): the upper cube's height above the lower one after 0.1 s,
in d, for both models.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from twin.stacked import stacked_height  # noqa: E402


def main() -> int:
    out = {model: stacked_height(model) for model in ("spherocube", "wireframe")}
    for model, h in out.items():
        print(f"{model:10s}: upper cube {h['height_d']:.3f} d above the lower one after {h['t_s']} s, "
              f"lowest {h['min_height_d']:.3f} d")
    path = ROOT / "benchmarks" / "results" / "wireframe_failure.json"
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
