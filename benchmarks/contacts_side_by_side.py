"""The contact kernels (twin/kernels/contacts.py: pair_block, wall_block) of this tree and of another,
timed in one process on the same state, call by call in turn: a comparison that holds on a busy
machine, where whole runs in separate processes (benchmarks/twin_speed.py --before) differ by the
load more than by the code.

    .venv/bin/python benchmarks/contacts_side_by_side.py --before /path/to/worktree/of/parent
    .venv/bin/python benchmarks/contacts_side_by_side.py --before ../wt-before --states melting --calls 2000

Each tree's contacts.py is loaded as a module of its own (compiled without numba's cache), beside this
tree's engine, which prepares the states as twin_speed.py does (the melting state's checkpoint is
shared with it) and advances them 30 steps. Both kernels then get the same positions, velocities and
poses and their own copies of the contact histories; one call of each in turn, ``--calls`` times, on
one thread. Reported per state and kernel: the minimum and the 10th percentile and median of the
call's wall time (the minimum is the call the other load left alone), their ratio before / this, and
whether the two kernels' outputs (forces, torques, histories, overlaps) are the same bit for bit after
all calls. The layouts both kernels read (twin.kernels' constants) are this tree's.

Writes benchmarks/results/contacts_side_by_side.json.
"""

from __future__ import annotations

import argparse
import importlib.util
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
from benchmarks.twin_speed import checkpoint  # noqa: E402
from drivers.protocol import plate_state  # noqa: E402
from twin.engine import Simulation  # noqa: E402


def load_contacts(tree: Path, name: str, folder: Path):
    src = (tree / "twin" / "kernels" / "contacts.py").read_text()
    src = src.replace("cache=True", "cache=False").replace("bind_cache_to_sources(globals())", "")
    path = folder / f"contacts_{name}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(f"contacts_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def compare(sim: Simulation, mods: dict, calls: int) -> dict:
    s = sim
    zf, vf, _ = plate_state(s.table, s.t)
    pair_state = {k: [a.copy() for a in (s.vhist, s.ekey, s.ehist, s.pact, s.pf, s.pti, s.ptj, s.pov, s.pen)]
                  for k in mods}
    wall_state = {k: [a.copy() for a in (s.whist, s.wact, s.wov, s.frc, s.trq, s.wen)] for k in mods}

    # kernels with separation certificates get none (no travel, every pgap unknown): repeated on one
    # state they would skip the tests they are here to time; the whole engine (twin_speed.py) counts them
    certified = {k: "pgap" in inspect.signature(mods[k].pair_block.py_func).parameters for k in mods}
    uncertified = {k: (np.zeros((s.n, 2)), np.full(s.pairs.shape[0], -1.0)) if certified[k] else ()
                   for k in mods}

    def pair(k):
        mods[k].pair_block(0, s.pairs.shape[0], s.pairs, s.pos, s.vel, s.omg, s.R, s.ext, s.prm, s.dt,
                           *pair_state[k], *uncertified[k])
        if uncertified[k]:
            uncertified[k][1][:] = -1.0

    def wall(k):
        w = wall_state[k]
        mods[k].wall_block(0, s.n, s.pos, s.vel, s.omg, s.R, s.ext, s.prm, s.dt, zf, vf, *w)

    out = {}
    for kernel, fn, state in (("pair_block", pair, pair_state), ("wall_block", wall, wall_state)):
        for k in mods:
            fn(k)  # compile
        ts = {k: [] for k in mods}
        for _ in range(calls):
            for k in mods:
                t0 = time.perf_counter()
                fn(k)
                ts[k].append(time.perf_counter() - t0)
        row = {}
        for k in mods:
            a = np.array(ts[k])
            row[k] = {"min_us": a.min() * 1e6, "p10_us": np.percentile(a, 10) * 1e6,
                      "median_us": np.median(a) * 1e6}
        for q in ("min_us", "p10_us", "median_us"):
            row[f"speed_ratio_{q[:-3]}"] = row["before"][q] / row["this"][q]
        row["identical"] = all(np.array_equal(x, y) for x, y in zip(state["this"], state["before"],
                                                                     strict=True))
        out[kernel] = row
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, required=True, help="a source tree (git worktree) to compare with")
    ap.add_argument("--states", nargs="+", choices=["crystal", "hot", "melting"], default=["hot", "melting"])
    ap.add_argument("--lattice", type=int, default=30)
    ap.add_argument("--calls", type=int, default=1000)
    ap.add_argument("--cache", type=Path, default=ROOT / ".cache" / "twin_speed")
    ap.add_argument("--out", type=Path,
                    default=ROOT / "benchmarks" / "results" / "contacts_side_by_side.json")
    args = ap.parse_args(argv)
    warm = {"crystal": 0.05, "hot": 0.3, "melting": 4.0}
    load0 = os.getloadavg()
    numba.set_num_threads(1)
    result = {"before": str(args.before.resolve()), "lattice": args.lattice, "calls": args.calls,
              "threads": 1, "states": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        mods = {"this": load_contacts(ROOT, "this", tmp), "before": load_contacts(args.before.resolve(),
                                                                                 "before", tmp)}
        for state in args.states:
            keep = state == "melting"
            ck = checkpoint(args.lattice, state, warm[state], args.cache if keep else tmp, keep)
            sim = Simulation.resume(ck, threads=1)
            sim._advance(30)
            r = compare(sim, mods, args.calls)
            r["pairs"] = int(sim.pairs.shape[0])
            r["contact_pairs"] = int((sim.pact > 0).sum())
            result["states"][state] = r
            for kernel in ("pair_block", "wall_block"):
                k = r[kernel]
                print(f"{state} {kernel}: this {k['this']['min_us']:.1f} µs, "
                      f"before {k['before']['min_us']:.1f} µs "
                      f"(min of {args.calls}); before / this {k['speed_ratio_min']:.3f} (min), "
                      f"{k['speed_ratio_p10']:.3f} (p10), {k['speed_ratio_median']:.3f} (median); "
                      f"identical {k['identical']}", flush=True)
    result.update({"loadavg_start": load0, "loadavg_end": os.getloadavg()})
    write_results(args.out, result, "benchmarks/contacts_side_by_side.py", argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
