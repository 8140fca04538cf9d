"""What a second thread can give on this machine: two numba loops, each run as 2 equal lanes on 1 and
on 2 threads.

- latency-bound: one chain of dependent multiply-adds per lane. A core runs one such chain at a
  fraction of its width, so two threads sharing one physical core (SMT siblings) still get ~2×.
- throughput-bound: 32 independent chains per lane (vectorised), which fill a core's floating-point
  units. Two real cores give ~2×; two SMT siblings of one core ~1×.

The twin's contact kernels have much independent work per pair (their instruction-level parallelism
is high), so they scale like the second loop. A virtual machine's "2 cores" may be SMT siblings on
the host: this benchmark says which, and so what the 2-thread figures of twin_speed.py can be.

    .venv/bin/python benchmarks/machine_cores.py

Prints the medians of ``--repeats`` timings, the speed-up of 2 threads over 1 for each loop and its
range over the repeats (on a shared host it changes from second to second), and writes
benchmarks/results/machine_cores.json.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numba  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.results_file import write_results  # noqa: E402


@numba.njit(parallel=True)
def latency_bound(k, x):
    for lane in numba.prange(2):
        a = x[lane]
        for _ in range(k):
            a = a * 0.999999 + 1e-7
        x[lane] = a


@numba.njit(parallel=True)
def throughput_bound(k, x):
    for lane in numba.prange(2):
        a = np.empty(32)
        for j in range(32):
            a[j] = x[lane] + j
        for _ in range(k):
            for j in range(32):
                a[j] = a[j] * 0.999999 + 1e-7
        x[lane] = a.sum()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "machine_cores.json")
    args = ap.parse_args(argv)
    if numba.config.NUMBA_NUM_THREADS < 2:
        print(f"numba sees {numba.config.NUMBA_NUM_THREADS} thread(s); this needs 2", file=sys.stderr)
        return 2
    x = np.ones(2)
    loops = {"latency_bound": (latency_bound, 30_000_000), "throughput_bound": (throughput_bound, 3_000_000)}
    for fn, _ in loops.values():
        fn(10, x)  # compile
    times = {(name, t): [] for name in loops for t in (1, 2)}
    for _ in range(args.repeats):
        for name, (fn, k) in loops.items():
            for t in (1, 2):
                numba.set_num_threads(t)
                t0 = time.perf_counter()
                fn(k, x)
                times[name, t].append(time.perf_counter() - t0)
    result = {"cpu_count": os.cpu_count(), "repeats": args.repeats, "loops": {},
              "loadavg": os.getloadavg()}
    for name in loops:
        one, two = statistics.median(times[name, 1]), statistics.median(times[name, 2])
        each = [a / b for a, b in zip(times[name, 1], times[name, 2], strict=True)]
        result["loops"][name] = {"one_thread_s": one, "two_threads_s": two, "speedup_2_over_1": one / two,
                                 "speedup_each_repeat": each}
        print(f"{name}: 1 thread {one * 1e3:.1f} ms, 2 threads {two * 1e3:.1f} ms, "
              f"speed-up {one / two:.2f} × (each repeat {min(each):.2f}-{max(each):.2f} ×)")
    write_results(args.out, result, "benchmarks/machine_cores.py", argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
