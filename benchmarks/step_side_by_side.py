"""The step loop (twin/kernels' ``advance``) of this tree and of another, timed in one process on
the same state, call by call in turn: on this machine one core's speed changes by 1.5-2× from one
second to the next, and whole runs in separate processes (benchmarks/twin_speed.py --before) differ
by that more than by the code.

    .venv/bin/python benchmarks/step_side_by_side.py --before /path/to/worktree/of/parent
    .venv/bin/python benchmarks/step_side_by_side.py --before ../wt-before --threads 2 --calls 60

Each tree's twin/kernels package is loaded as a package of its own (compiled without numba's cache,
so that neither sees the other's compiled code), beside this tree's engine, which prepares the state
as twin_speed.py does (the melting state's checkpoint is shared with it) and advances it 30 steps.
Every call of either engine then starts from copies of that same state and runs ``--steps`` steps of
this tree's Simulation._advance (its neighbour-list rebuilds included) with that engine's step loop:
by default one period of the plate, since the work of a step changes over the period (in flight few
cubes touch the floor).
The engines take turns, call by call, for every thread count. Reported: the median time per step of
each, the ratio of the medians (before / this: above 1 this tree is faster), the median and quartiles
of the ratios of consecutive calls (paired: both saw nearly the same machine), and whether the two
engines end each call with the same positions, velocities, orientations and spins, bit for bit. Both
engines must take the same arguments (this tree's ``advance`` signature).

Writes benchmarks/results/step_side_by_side.json.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))

import numba  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.results_file import write_results  # noqa: E402
from benchmarks.twin_speed import STATES, checkpoint  # noqa: E402
from twin import engine  # noqa: E402
from twin.engine import Simulation  # noqa: E402

own_advance = engine.advance

COMPARED = ("pos", "vel", "quat", "omg")


def load_kernels(tree: Path, name: str, folder: Path):
    """``tree``'s twin/kernels as the package ``name`` in ``folder``, numba's cache off."""
    pkg = folder / name
    pkg.mkdir()
    for src in sorted((tree / "twin" / "kernels").glob("*.py")):
        text = src.read_text().replace("twin.kernels", name).replace("cache=True", "cache=False")
        (pkg / src.name).write_text(text)
    sys.path.insert(0, str(folder))
    return importlib.import_module(f"{name}.integrate")


def run(sim: Simulation, mods: dict, threads: list[int], steps: int, calls: int) -> dict:
    """Each call: the engine's arrays set back to the start, then ``steps`` steps of this tree's
    Simulation._advance (its neighbour-list rebuilds included) with the step loop of one tree."""
    start = {k: v.copy() for k, v in vars(sim).items() if isinstance(v, np.ndarray)}
    step0, floor0 = sim.step, sim.floor_z

    def call(k, n_threads):
        for name, a in start.items():
            setattr(sim, name, a.copy())
        sim.step, sim.floor_z = step0, floor0
        sim.parallel = n_threads > 1
        engine.advance = mods[k].advance
        t0 = time.perf_counter()
        done = sim._advance(steps)
        wall = time.perf_counter() - t0
        return wall / done, {name: getattr(sim, name).copy() for name in COMPARED}

    result = {}
    try:
        for n_threads in threads:
            numba.set_num_threads(n_threads)
            for k in mods:
                call(k, n_threads)  # compile, warm
            per_step = {k: [] for k in mods}
            same = True
            for _ in range(calls):
                ends = {}
                for k in mods:
                    dt_step, ends[k] = call(k, n_threads)
                    per_step[k].append(dt_step)
                same &= all(np.array_equal(ends["this"][a], ends["before"][a]) for a in COMPARED)
            a = {k: np.array(v) for k, v in per_step.items()}
            paired = a["before"] / a["this"]
            result[str(n_threads)] = {
                **{f"{k}_median_us_per_step": float(np.median(a[k]) * 1e6) for k in mods},
                **{f"{k}_cube_steps_per_s": float(sim.n / np.median(a[k])) for k in mods},
                "ratio_of_medians": float(np.median(a["before"]) / np.median(a["this"])),
                "paired_ratio_median": float(np.median(paired)),
                "paired_ratio_quartiles": [float(np.percentile(paired, 25)),
                                           float(np.percentile(paired, 75))],
                "identical": bool(same),
            }
    finally:
        engine.advance = own_advance
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, required=True, help="a source tree (git worktree) to compare with")
    ap.add_argument("--state", choices=["crystal", "hot", "melting"], default="melting")
    ap.add_argument("--lattice", type=int, default=30)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2],
                    help="thread counts; 1 runs the serial loops, as the engine does")
    ap.add_argument("--steps", type=int, default=None, help="steps per call (default: one plate period)")
    ap.add_argument("--calls", type=int, default=40, help="calls of each engine per thread count")
    ap.add_argument("--cache", type=Path, default=ROOT / ".cache" / "twin_speed")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "step_side_by_side.json")
    args = ap.parse_args(argv)
    before = args.before.resolve()
    if not (before / "twin" / "kernels" / "integrate.py").is_file():
        ap.error(f"--before {before}: not a shakelab source tree (no twin/kernels/integrate.py)")
    warm = {"crystal": 0.05, "hot": 0.3, "melting": 4.0}
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        mods = {"this": load_kernels(ROOT, "kernels_this", tmp),
                "before": load_kernels(before, "kernels_before", tmp)}
        names = {k: list(inspect.signature(m.advance.py_func).parameters) for k, m in mods.items()}
        if names["this"] != names["before"]:
            print(f"the two trees' advance() differ in their arguments:\n this   {names['this']}\n"
                  f" before {names['before']}", file=sys.stderr)
            return 2
        keep = args.state == "melting"
        ck = checkpoint(args.lattice, args.state, warm[args.state], args.cache if keep else tmp, keep)
        sim = Simulation.resume(ck, threads=max(args.threads))
        sim._advance(30)
        if args.steps is None:
            args.steps = round(1.0 / (STATES[args.state][1] * sim.dt))
        t0 = time.perf_counter()
        r = run(sim, mods, args.threads, args.steps, args.calls)
    result = {"before": str(before), "state": args.state, "lattice": args.lattice, "steps": args.steps,
              "calls": args.calls, "pairs": int(sim.pairs.shape[0]),
              "contact_pairs": int((sim.pact > 0).sum()),
              "threads": r,
              "seconds": time.perf_counter() - t0, "loadavg_start": load0, "loadavg_end": os.getloadavg()}
    for t, v in result["threads"].items():
        print(f"{args.state}, {t} thread(s): this {v['this_median_us_per_step']:.1f} µs/step "
              f"({v['this_cube_steps_per_s']:.3g} cube-steps/s), before {v['before_median_us_per_step']:.1f} "
              f"µs/step; before / this {v['ratio_of_medians']:.3f} (medians), paired "
              f"{v['paired_ratio_median']:.3f} [{v['paired_ratio_quartiles'][0]:.3f}, "
              f"{v['paired_ratio_quartiles'][1]:.3f}]; identical {v['identical']}", flush=True)
    write_results(args.out, result, "benchmarks/step_side_by_side.py", argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
