"""Speed of the twin: cube-steps per second, real-time factor and memory, with the accuracy settings.

    .venv/bin/python benchmarks/twin_speed.py                  # 10 × 10 and 30 × 30, 1 and 2 threads
    .venv/bin/python benchmarks/twin_speed.py --lattices 30 --hot-warm-s 0.3 --repeats 3

For each lattice: the *crystal* is the study's initial lattice after ``--crystal-warm-s`` at Γ = 2; the
*hot* state is the lattice after ``--hot-warm-s`` at Γ = 4.25 (60 Hz), cubes hopping and colliding.
From a checkpoint of each state, ``--steps`` steps are timed ``--repeats`` times with 1 and with 2
numba threads (wall clock; the median is reported). Compilation (or loading numba's cache) happens
before any timing and is reported separately. Rows carry n_cubes, gamma, state, threads, dt,
cube_steps_per_s (median), real_time_factor, k_n, max_overlap_d (largest overlap during the timed
steps / d), peak_rss_mb (process peak) and state_mb (the engine's arrays), and
cube_steps_per_cpu_s (per second of CPU time of all threads: less sensitive to other load).

Prints a table and writes benchmarks/results/twin_speed.json. The figures depend on what else runs on
the machine: the load average at start and end is recorded with them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))

import numba  # noqa: E402
import numpy as np  # noqa: E402

from drivers.protocol import QuenchProtocol  # noqa: E402
from twin.engine import Simulation  # noqa: E402
from twin.scene import Scene  # noqa: E402


def state_mb(sim: Simulation) -> float:
    return sum(v.nbytes for v in vars(sim).values() if isinstance(v, np.ndarray)) / 1e6


def prepare(n: int, gamma: float, warm_s: float, path: Path) -> tuple[Simulation, float]:
    proto = QuenchProtocol.quench(1.68, gamma, prep_s=0, f_hz=60, duration_s=1e3)
    sim = Simulation(Scene(lattice=(n, n)), proto, seed=0, frame_interval_s=1.0)
    t0 = time.perf_counter()
    sim.run(until=warm_s)
    sim.save_checkpoint(path)
    return sim, time.perf_counter() - t0


def timed(path: Path, threads: int, steps: int) -> tuple[float, float, Simulation]:
    sim = Simulation.resume(path, threads=threads)
    if threads > 1:
        sim.parallel = True
    sim.pov[:] = 0.0
    sim.wov[:] = 0.0
    sim.ov_past[:] = 0.0
    sim._with_threads(sim._advance, 20)  # warm: first touch of the arrays, thread start-up
    t0 = time.perf_counter()
    c0 = time.process_time()
    sim._with_threads(sim._advance, steps)
    wall = time.perf_counter() - t0
    sim.cpu_s = time.process_time() - c0
    return wall, sim.max_overlap_m, sim


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lattices", type=int, nargs="+", default=[10, 30])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=2000, help="timed steps per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--crystal-warm-s", type=float, default=0.05)
    ap.add_argument("--hot-warm-s", type=float, default=0.3)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "twin_speed.json")
    args = ap.parse_args()

    load0 = os.getloadavg()
    t0 = time.perf_counter()
    tiny = Simulation(Scene(lattice=(8, 8)), QuenchProtocol.quench(1.68, 2.0, prep_s=0, f_hz=60,
                                                                   duration_s=1.0))
    tiny.run(until=0.001)
    tiny2 = Simulation(Scene(lattice=(8, 8)), QuenchProtocol.quench(1.68, 2.0, prep_s=0, f_hz=60,
                                                                    duration_s=1.0), threads=1)
    tiny2.run(until=0.001)
    compile_s = time.perf_counter() - t0
    print(f"compile (or load from numba's cache): {compile_s:.1f} s")

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.lattices:
            for state, gamma, warm in (("crystal", 2.0, args.crystal_warm_s),
                                       ("hot", 4.25, args.hot_warm_s)):
                ck = Path(tmp) / f"{n}-{state}.ckpt"
                base, prep_wall = prepare(n, gamma, warm, ck)
                print(f"{n}×{n} {state}: prepared {warm:g} s at Γ = {gamma} in {prep_wall:.1f} s")
                for threads in args.threads:
                    walls, ovs, cpus = [], [], []
                    for _ in range(args.repeats):
                        wall, ov, sim = timed(ck, threads, args.steps)
                        walls.append(wall)
                        ovs.append(ov)
                        cpus.append(sim.cpu_s)
                    wall = statistics.median(walls)
                    cps = n * n * args.steps / wall
                    row = {"n_cubes": n * n, "gamma": gamma, "state": state, "threads": threads,
                           "dt": sim.dt, "k_n": sim.materials.k_n, "cube_steps_per_s": cps,
                           "cube_steps_per_s_all": [n * n * args.steps / w for w in walls],
                           "real_time_factor": cps / (n * n) * sim.dt,
                           "cube_steps_per_cpu_s": n * n * args.steps / statistics.median(cpus),
                           "max_overlap_d": max(ovs) / sim.materials.side_m,
                           "contact_pairs": int((sim.pact > 0).sum()), "pairs": int(sim.pairs.shape[0]),
                           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                           "state_mb": state_mb(sim), "steps": args.steps, "repeats": args.repeats,
                           "warm_s": warm}
                    rows.append(row)
                    print(f"  threads {threads}: {cps:.3g} cube-steps/s (median of {args.repeats}), "
                          f"real-time factor {row['real_time_factor']:.3g}, max overlap "
                          f"{row['max_overlap_d']:.2e} d, contact pairs {row['contact_pairs']}")
    out = {"rows": rows, "compile_or_cache_load_s": compile_s,
           "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                       "processor": platform.processor(), "numba": numba.__version__,
                       "threading_layer": numba.threading_layer(),
                       "loadavg_start": load0, "loadavg_end": os.getloadavg(),
                       "note": "wall-clock medians; the 2 cores were shared with other work"},
           "command": " ".join(sys.argv)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
