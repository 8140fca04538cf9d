"""Speed of the twin: cube-steps per second, real-time factor and memory, with the accuracy settings,
optionally side by side with the engine of another source tree.

    .venv/bin/python benchmarks/twin_speed.py                    # 10 × 10 and 30 × 30, all states
    .venv/bin/python benchmarks/twin_speed.py --lattices 30 --states melting --repeats 5 \\
        --before /path/to/worktree/of/parent                     # this engine against the one before

The states (each prepared once by this tree's engine, then timed from its checkpoint):

- *crystal*: the study's initial lattice after ``--crystal-warm-s`` at Γ = 2 (60 Hz), default materials;
- *hot*: the lattice after ``--hot-warm-s`` at Γ = 4.25 (60 Hz), default materials, cubes hopping;
- *melting*: the lattice after ``--melting-warm-s`` (default 4 s) at Γ_f = 3.9, 60 Hz, no preparation,
  seed 0, with the materials tuned at 60 Hz (``MELTING_MATERIALS``: k_t/k_n 0.004, ε_c 0.99, the
  planes' k_t/k_n 2/7; docs/calibration.md, setting e099-kn24k): the layer in the middle of its melting,
  123 of the 900 cubes more than 1.2 d above the floor (on top of the layer or bouncing on it; 22 at
  2 s, 302 at 5 s). The default materials lose no cube at Γ_f 3.9, and these lose none in 7.5 s at
  78 Hz either (the same Γ is a 0.6 × smaller amplitude there). Preparing it costs minutes, so its
  checkpoint is kept in ``.cache/twin_speed/`` and made again only when missing.

Every timing runs in a fresh process of its engine (its tree on PYTHONPATH, its own numba cache): resume
the checkpoint with 1 or 2 numba threads, 20 steps untimed, then ``--steps`` steps timed (wall clock
and CPU time). ``--repeats`` rounds; within a round every (state, threads) is timed for every engine
in turn, so that the machine's other load falls on all alike. The median is reported, and with
``--before`` its ratio to the engine before; where the two engines' positions, velocities,
orientations and spins after the timed steps are the same bit for bit, ``identical_to_before`` says so.
Compilation (or loading numba's cache) happens in a first untimed round.

Rows carry n_cubes, gamma, f_hz, state, threads, dt, engine ("this" or "before"), cube_steps_per_s
(median), the single rounds, real_time_factor, cube_steps_per_cpu_s (per second of CPU time of all
threads: less sensitive to other load), k_n, max_overlap_d (largest overlap during the timed steps /
d), contact_pairs, pairs, n_above (cubes whose centre is more than 1.2 d above the floor),
peak_rss_mb (the worker's peak) and state_mb (the engine's arrays). The load average is recorded at
every timing.

Prints a table and writes benchmarks/results/twin_speed.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.results_file import write_results  # noqa: E402
from benchmarks.side_by_side import run_worker  # noqa: E402

MELTING_MATERIALS = {"kt_over_kn": 0.004, "restitution_cube": 0.99, "kt_over_kn_wall": 2.0 / 7.0}
"""The setting tuned at 60 Hz (docs/calibration.md, e099-kn24k): the layer melts at Γ_f 3.9, 60 Hz."""

STATES = {
    # name: (Γ, f Hz, materials)
    "crystal": (2.0, 60.0, {}),
    "hot": (4.25, 60.0, {}),
    "melting": (3.9, 60.0, MELTING_MATERIALS),
}

PREPARE = r"""
import json, sys, time
from drivers.protocol import QuenchProtocol
from twin.engine import Simulation
from twin.scene import Materials, Scene
n, gamma, f_hz, warm_s, materials, path = (int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]),
                                           float(sys.argv[4]), json.loads(sys.argv[5]), sys.argv[6])
proto = QuenchProtocol.quench(1.68, gamma, prep_s=0, f_hz=f_hz, duration_s=1e3)
sim = Simulation(Scene(lattice=(n, n), materials=Materials(**materials)), proto, seed=0,
                 frame_interval_s=1.0, threads=2)
t0 = time.perf_counter()
sim.run(until=warm_s)
sim.save_checkpoint(path)
h = sim.pos[:, 2] - sim.floor_z
print(json.dumps({"wall_s": time.perf_counter() - t0, "t": sim.t,
                  "n_above": int((h > 1.2 * sim.materials.side_m).sum())}))
"""

TIME = r"""
import json, os, resource, sys, time
import numpy as np
from twin.engine import Simulation
path, threads, steps, dump = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
sim = Simulation.resume(path, threads=threads)
if threads > 1:
    sim.parallel = True
sim.pov[:] = 0.0
sim.wov[:] = 0.0
sim.ov_past[:] = 0.0
sim._with_threads(sim._advance, 20)  # warm: first touch of the arrays, thread start-up
load = os.getloadavg()
t0, c0 = time.perf_counter(), time.process_time()
sim._with_threads(sim._advance, steps)
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
if dump:
    np.savez(dump, pos=sim.pos, vel=sim.vel, quat=sim.quat, omg=sim.omg)
d = sim.materials.side_m
print(json.dumps({
    "wall_s": wall, "cpu_s": cpu, "n": sim.n, "dt": sim.dt, "k_n": sim.materials.k_n,
    "max_overlap_d": sim.max_overlap_m / d, "contact_pairs": int((sim.pact > 0).sum()),
    "pairs": int(sim.pairs.shape[0]), "n_above": int(((sim.pos[:, 2] - sim.floor_z) > 1.2 * d).sum()),
    "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    "state_mb": sum(v.nbytes for v in vars(sim).values() if isinstance(v, np.ndarray)) / 1e6,
    "loadavg": load}))
"""


def checkpoint(n: int, state: str, warm_s: float, folder: Path, keep: bool) -> Path:
    """The state's checkpoint, prepared by this tree's engine if missing (kept in ``folder`` when
    ``keep``)."""
    gamma, f_hz, materials = STATES[state]
    tag = "-".join(f"{k}={v:.6g}" for k, v in sorted(materials.items()))
    path = folder / f"{state}-{n}x{n}-G{gamma:g}-{f_hz:g}Hz-{warm_s:g}s{'-' + tag if tag else ''}.ckpt"
    if keep and path.exists():
        print(f"{n}×{n} {state}: checkpoint {path}", flush=True)
        return path
    folder.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".part")
    r = run_worker(ROOT, PREPARE, [n, gamma, f_hz, warm_s, json.dumps(materials), tmp])
    tmp.replace(path)
    print(f"{n}×{n} {state}: prepared {warm_s:g} s at Γ = {gamma}, {f_hz:g} Hz in {r['wall_s']:.0f} s; "
          f"{r['n_above']} cubes above 1.2 d", flush=True)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lattices", type=int, nargs="+", default=[10, 30])
    ap.add_argument("--states", nargs="+", choices=list(STATES), default=list(STATES))
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=2000, help="timed steps per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--crystal-warm-s", type=float, default=0.05)
    ap.add_argument("--hot-warm-s", type=float, default=0.3)
    ap.add_argument("--melting-warm-s", type=float, default=4.0)
    ap.add_argument("--before", type=Path, default=None,
                    help="a source tree (git worktree) of the engine to compare with")
    ap.add_argument("--cache", type=Path, default=ROOT / ".cache" / "twin_speed",
                    help="folder of the melting state's checkpoints")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "twin_speed.json")
    args = ap.parse_args(argv)

    engines = {"this": ROOT}
    if args.before is not None:
        engines["before"] = args.before.resolve()
    warm = {"crystal": args.crystal_warm_s, "hot": args.hot_warm_s, "melting": args.melting_warm_s}
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cases = []
        for n in args.lattices:
            for state in args.states:
                keep = state == "melting"
                ck = checkpoint(n, state, warm[state], args.cache if keep else tmp, keep)
                cases += [(n, state, ck, threads) for threads in args.threads]
        compile_s = {}
        for name, tree in engines.items():  # compile (or load numba's cache) before any timing
            t0 = time.perf_counter()
            run_worker(tree, TIME, [cases[0][2], 1, 1, ""])
            run_worker(tree, TIME, [cases[0][2], 2, 1, ""])
            compile_s[name] = time.perf_counter() - t0
            print(f"{name} ({tree}): compile or cache load and two short runs {compile_s[name]:.1f} s",
                  flush=True)
        runs = {(c, name): [] for c in range(len(cases)) for name in engines}
        identical = {}
        for k in range(args.repeats):
            for c, (n, state, ck, threads) in enumerate(cases):
                dumps = {}
                for name, tree in engines.items():
                    dump = tmp / f"{c}-{name}.npz" if k == 0 else ""
                    r = run_worker(tree, TIME, [ck, threads, args.steps, dump])
                    runs[c, name].append(r)
                    dumps[name] = dump
                    print(f"round {k} {n}×{n} {state} threads {threads} {name}: "
                          f"{r['n'] * args.steps / r['wall_s']:.3g} cube-steps/s, load "
                          f"{r['loadavg'][0]:.2f}", flush=True)
                if k == 0 and "before" in engines:
                    import numpy as np

                    a, b = np.load(dumps["this"]), np.load(dumps["before"])
                    identical[c] = all(np.array_equal(a[x], b[x]) for x in ("pos", "vel", "quat", "omg"))

    rows = []
    for c, (n, state, _, threads) in enumerate(cases):
        gamma, f_hz, materials = STATES[state]
        for name in engines:
            rs = runs[c, name]
            cps_all = [r["n"] * args.steps / r["wall_s"] for r in rs]
            cps = statistics.median(cps_all)
            last = rs[-1]
            row = {"n_cubes": n * n, "gamma": gamma, "f_hz": f_hz, "state": state,
                   "materials": materials or "defaults", "warm_s": warm[state], "threads": threads,
                   "engine": name, "tree": str(engines[name]), "dt": last["dt"], "k_n": last["k_n"],
                   "cube_steps_per_s": cps, "cube_steps_per_s_all": cps_all,
                   "real_time_factor": cps / (n * n) * last["dt"],
                   "cube_steps_per_cpu_s": statistics.median(r["n"] * args.steps / r["cpu_s"] for r in rs),
                   "max_overlap_d": max(r["max_overlap_d"] for r in rs),
                   "contact_pairs": last["contact_pairs"], "pairs": last["pairs"],
                   "n_above": last["n_above"], "peak_rss_mb": max(r["peak_rss_mb"] for r in rs),
                   "state_mb": last["state_mb"], "steps": args.steps, "repeats": args.repeats,
                   "loadavg_1min": [r["loadavg"][0] for r in rs]}
            rows.append(row)
        if "before" in engines:
            this, before = rows[-2], rows[-1]
            for key in ("cube_steps_per_s", "cube_steps_per_cpu_s"):
                this[f"{key}_ratio_to_before"] = this[key] / before[key]
            pairs = zip(this["cube_steps_per_s_all"], before["cube_steps_per_s_all"], strict=True)
            this["round_ratios_to_before"] = [a / b for a, b in pairs]
            this["identical_to_before"] = identical[c]
    print(f"\n{'cubes':>5} {'state':8} {'thr':>3} {'engine':7} {'cube-steps/s':>12} {'ratio':>6} "
          f"{'max ov/d':>8} {'same':>5}")
    for r in rows:
        ratio = r.get("cube_steps_per_s_ratio_to_before")
        print(f"{r['n_cubes']:5d} {r['state']:8} {r['threads']:3d} {r['engine']:7} "
              f"{r['cube_steps_per_s']:12.3g} {'' if ratio is None else f'{ratio:6.2f}':>6} "
              f"{r['max_overlap_d']:8.2e} {str(r.get('identical_to_before', '')):>5}")
    out = {"rows": rows, "compile_or_cache_load_s": compile_s,
           "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                       "processor": platform.processor(), "loadavg_start": load0,
                       "loadavg_end": os.getloadavg(),
                       "note": "wall-clock medians; the 2 cores were shared with other work"}}
    write_results(args.out, out, "benchmarks/twin_speed.py", argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
