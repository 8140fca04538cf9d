"""Where a serial step of the twin goes: its parts timed with the processor's cycle counter over one
plate period of a prepared state, and the pair loop's time fitted against how many pairs it examined.

    .venv/bin/python benchmarks/step_profile.py                  # the melting layer (twin_speed.py)
    .venv/bin/python benchmarks/step_profile.py --state hot --periods 2

The step is the engine's serial step (twin.kernels.integrate.advance with parallel = 0) rebuilt from its
own kernels with a cycle-counter read between the parts: the plate's motion, the pair loop, the
status scan, the floor and walls, adding the pairs' forces to the cubes, and the cube loop (kicks,
drift, rotations, poses). The counter is converted to time by the wall clock of the whole run; the
step's time is the sum of its parts (the run also counts the examined and touching pairs each step).
Neighbour lists are rebuilt as the engine does (Simulation._new_pairs), outside the timed parts.

The fit: the pair loop's time per step = a + b × (pairs examined but not touching) + c × (touching
pairs), least squares over the steps; "examined" are the pairs their separation certificates did
not skip.

Prints the table and writes benchmarks/results/step_profile.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))

import numba  # noqa: E402
import numpy as np  # noqa: E402
from llvmlite import ir  # noqa: E402
from numba import types  # noqa: E402
from numba.core.extending import intrinsic  # noqa: E402

from benchmarks.results_file import write_results  # noqa: E402
from benchmarks.twin_speed import STATES, checkpoint  # noqa: E402
from drivers.protocol import plate_state  # noqa: E402
from twin.engine import Simulation  # noqa: E402
from twin.kernels import P_OVLIM  # noqa: E402
from twin.kernels import integrate as I  # noqa: E402
from twin.kernels.contacts import wall_block  # noqa: E402

PARTS = ("plate", "pairs", "status scan", "floor and walls", "adding pair forces", "cube loop")


@intrinsic
def cycles(typingctx):
    """The processor's time-stamp counter (llvm.readcyclecounter)."""
    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [])
        fn = builder.module.declare_intrinsic("llvm.readcyclecounter", fnty=fnty)
        return builder.call(fn, [])
    return types.int64(), codegen


@numba.njit
def _now():
    return cycles()


@numba.njit
def profiled_advance(n_steps, step0, t_origin, dt, pos, vel, quat, omg, frc, trq, R, ext, ref, pairs,
                     nb_start, nb_entry, vhist, ekey, ehist, pact, pf, pti, ptj, pov, pen, whist, wact,
                     wov, wen, prm, table, flags, out, ticks, per_step, k0):
    """advance(..., parallel=0) with the cycle counter read between its parts: ticks[part] summed,
    per_step[k] = (pair loop's cycles, pairs examined, pairs touching) for step k0 + k."""
    n = pos.shape[0]
    travel = np.zeros((n, 2))
    pgap = np.full(pairs.shape[0], -1.0)
    I._cube_block(0, n, 0.0, dt, True, False, False, pos, vel, quat, omg, frc, trq, R, ext, ref, nb_start,
                  nb_entry, pf, pti, ptj, pact, prm, flags, travel)
    for s in range(n_steps):
        t = t_origin + (step0 + s + 1) * dt
        examined = 0
        for p in range(pairs.shape[0]):
            examined += not (travel[pairs[p, 0], 1] + travel[pairs[p, 1], 1] < pgap[p])
        c0 = cycles()
        zf, vf, _ = plate_state(table, t)
        c1 = cycles()
        I._pairs_ser(dt, pos, vel, omg, R, ext, pairs, vhist, ekey, ehist, pact, pf, pti, ptj, pov, pen,
                     prm, travel, pgap)
        c2 = cycles()
        status = I.step_status(flags, wov, pov, prm[P_OVLIM])
        last = s == n_steps - 1 or status != 0
        c3 = cycles()
        wall_block(0, n, pos, vel, omg, R, ext, prm, dt, zf, vf, whist, wact, wov, frc, trq, wen)
        c4 = cycles()
        I._add_pairs(pairs, pf, pti, ptj, pact, frc, trq, prm)
        c5 = cycles()
        I._cube_block(0, n, 0.5 * dt, dt, not last, True, True, pos, vel, quat, omg, frc, trq, R, ext, ref,
                      nb_start, nb_entry, pf, pti, ptj, pact, prm, flags, travel)
        c6 = cycles()
        ticks[0] += c1 - c0
        ticks[1] += c2 - c1
        ticks[2] += c3 - c2
        ticks[3] += c4 - c3
        ticks[4] += c5 - c4
        ticks[5] += c6 - c5
        k = k0 + s
        if k < per_step.shape[0]:
            touching = 0
            for p in range(pairs.shape[0]):
                touching += pact[p] != 0
            per_step[k, 0], per_step[k, 1], per_step[k, 2] = c2 - c1, examined, touching
        if last:
            out[0], out[1], out[2] = s + 1, status, zf
            return


def run(sim: Simulation, n_steps: int, ticks: np.ndarray, per_step: np.ndarray) -> None:
    done = 0
    while done < n_steps:
        profiled_advance(n_steps - done, sim.step, sim.t_origin, sim.dt, sim.pos, sim.vel, sim.quat, sim.omg,
                         sim.frc, sim.trq, sim.R, sim.ext, sim.ref, sim.pairs, sim.nb_start, sim.nb_entry,
                         sim.vhist, sim.ekey, sim.ehist, sim.pact, sim.pf, sim.pti, sim.ptj, sim.pov, sim.pen,
                         sim.whist, sim.wact, sim.wov, sim.wen, sim.prm, sim.table, sim.flags, sim._out,
                         ticks, per_step, done)
        steps, status = int(sim._out[0]), int(sim._out[1])
        sim.step += steps
        done += steps
        if status == I.STATUS_REBUILD:
            sim._new_pairs()
        elif status != 0:
            raise RuntimeError(f"the step loop stopped with status {status} at t = {sim.t:.6f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--state", choices=list(STATES), default="melting")
    ap.add_argument("--lattice", type=int, default=30)
    ap.add_argument("--periods", type=int, default=1, help="plate periods timed")
    ap.add_argument("--cache", type=Path, default=ROOT / ".cache" / "twin_speed")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "step_profile.json")
    args = ap.parse_args(argv)
    warm = {"crystal": 0.05, "hot": 0.3, "melting": 4.0}
    with_cache = args.state == "melting"
    ck = checkpoint(args.lattice, args.state, warm[args.state], args.cache, with_cache)
    sim = Simulation.resume(ck, threads=1)
    sim._advance(30)
    n_steps = args.periods * round(1.0 / (STATES[args.state][1] * sim.dt))
    ticks = np.zeros(len(PARTS), dtype=np.int64)
    per_step = np.zeros((n_steps, 3), dtype=np.int64)
    run(sim, 50, ticks, per_step)  # compile and warm
    _now()
    ticks[:] = 0
    load0 = os.getloadavg()
    t0, k0 = time.perf_counter(), _now()
    run(sim, n_steps, ticks, per_step)
    wall, k1 = time.perf_counter() - t0, _now()
    us_per_tick = wall * 1e6 / (k1 - k0)
    parts = {name: float(ticks[k] * us_per_tick / n_steps) for k, name in enumerate(PARTS)}
    x = per_step.astype(float)
    fit, *_ = np.linalg.lstsq(np.column_stack([np.ones(n_steps), x[:, 1] - x[:, 2], x[:, 2]]),
                              x[:, 0] * us_per_tick, rcond=None)
    result = {"state": args.state, "lattice": args.lattice, "steps": n_steps, "dt": sim.dt,
              "us_per_step": sum(parts.values()), "parts_us_per_step": parts,
              "wall_us_per_step_with_counting": wall * 1e6 / n_steps,
              "pairs_listed": int(sim.pairs.shape[0]),
              "pairs_examined_median": float(np.median(x[:, 1])),
              "pairs_touching_median": float(np.median(x[:, 2])),
              "pair_loop_fit": {"base_us": float(fit[0]), "per_examined_untouched_ns": float(fit[1] * 1e3),
                                "per_touching_ns": float(fit[2] * 1e3)},
              "loadavg_start": load0, "loadavg_end": os.getloadavg()}
    print(f"{args.state} {args.lattice}×{args.lattice}, {n_steps} steps, one thread: "
          f"{result['us_per_step']:.1f} µs a step")
    for name, us in parts.items():
        print(f"  {name:20s} {us:7.1f} µs")
    f = result["pair_loop_fit"]
    print(f"  pair loop ≈ {f['base_us']:.1f} µs + {f['per_examined_untouched_ns']:.0f} ns per examined pair "
          f"not touching (median {result['pairs_examined_median'] - result['pairs_touching_median']:.0f}) + "
          f"{f['per_touching_ns']:.0f} ns per touching pair (median {result['pairs_touching_median']:.0f})")
    write_results(args.out, result, "benchmarks/step_profile.py", argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
