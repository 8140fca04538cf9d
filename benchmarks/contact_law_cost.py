"""What the shared contacts cost: the engine with Materials.shared_contacts off and on, beside the
engine of another commit (the one before the contact law changed), side by side in one run.

    .venv/bin/python benchmarks/contact_law_cost.py --before /path/to/worktree/of/parent
    .venv/bin/python benchmarks/contact_law_cost.py --lattice 30 --repeats 5

Each engine runs in its own process (its own numba cache, ``<tree>/.cache/numba``), from the same hot
state: the lattice after ``--warm-s`` at Γ = 4.25 (60 Hz, seed 0), cubes hopping and colliding. Every
repeat times ``--steps`` steps of each engine in turn (interleaved, so that the machine's other load
falls on all of them alike) with 2 threads; the medians and their ratios to the engine before are
reported, per second of wall time and per second of CPU time. With the sharing off the trajectory must
be the one before, bit for bit: the largest position difference after the timed steps is reported.

Writes benchmarks/results/contact_law_cost.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.side_by_side import run_worker  # noqa: E402

WORKER = r"""
import json, os, sys, time
import numpy as np
from drivers.protocol import QuenchProtocol
from twin.engine import Simulation
from twin.scene import Materials, Scene
lattice, warm_s, steps, shared = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
extra = {} if shared == "absent" else {"shared_contacts": shared == "on"}
scene = Scene(lattice=(lattice, lattice), materials=Materials(**extra))
proto = QuenchProtocol.quench(1.68, 4.25, prep_s=0, f_hz=60, duration_s=1e3)
sim = Simulation(scene, proto, seed=0, frame_interval_s=1.0, threads=2)
sim.run(until=warm_s)
t_end = sim.t + steps * sim.dt
w0, c0 = time.perf_counter(), time.process_time()
sim.run(until=t_end)
wall, cpu = time.perf_counter() - w0, time.process_time() - c0
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "steps": steps, "n": lattice * lattice,
                  "pos": sim.pos.tolist()}))
"""


def one(tree: Path, args, shared: str) -> dict:
    return run_worker(tree, WORKER, [args.lattice, args.warm_s, args.steps, shared])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", type=Path, required=True, help="a git worktree of the engine before")
    ap.add_argument("--lattice", type=int, default=20)
    ap.add_argument("--warm-s", type=float, default=0.2)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "contact_law_cost.json")
    args = ap.parse_args(argv)
    engines = {"before": (args.before, "absent"), "off": (ROOT, "off"), "on": (ROOT, "on")}
    for name, (tree, shared) in engines.items():  # compile (or load the cache) before any timing
        print(f"warming {name} ({tree})", flush=True)
        one(tree, argparse.Namespace(**{**vars(args), "steps": 10}), shared)
    load0 = os.getloadavg()
    runs = {name: [] for name in engines}
    for k in range(args.repeats):
        for name, (tree, shared) in engines.items():
            runs[name].append(one(tree, args, shared))
            r = runs[name][-1]
            print(f"repeat {k} {name}: {r['n'] * r['steps'] / r['wall_s']:.3g} cube-steps/s", flush=True)
    rows = {}
    for name, rs in runs.items():
        n, steps = rs[0]["n"], rs[0]["steps"]
        rows[name] = {"cube_steps_per_s": statistics.median(n * steps / r["wall_s"] for r in rs),
                      "cube_steps_per_cpu_s": statistics.median(n * steps / r["cpu_s"] for r in rs)}
    for name in ("off", "on"):
        for key in ("cube_steps_per_s", "cube_steps_per_cpu_s"):
            rows[name][f"{key}_ratio_to_before"] = rows[name][key] / rows["before"][key]
    import numpy as np

    diff = float(np.abs(np.array(runs["off"][0]["pos"]) - np.array(runs["before"][0]["pos"])).max())
    result = {"lattice": args.lattice, "warm_s": args.warm_s, "steps": args.steps, "repeats": args.repeats,
              "threads": 2, "state": "hot (Γ 4.25, 60 Hz)", "before": str(args.before),
              "loadavg_start": load0, "loadavg_end": os.getloadavg(), "engines": rows,
              "off_vs_before_max_position_difference_m": diff, "measured_at": time.strftime("%Y-%m-%d %H:%M")}
    print(json.dumps(result, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
