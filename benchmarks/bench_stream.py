"""ADXL345 stream: the sustained sample rate the driver handles from the simulated bridge, with CPU %.

Two figures, each the median of ``--repeats`` runs:

1. **Live stream at 3200 Hz** (real time, speed 1): the driver reads the simulated bridge over its
   pyserial port for ``--seconds`` and cuts Γ windows (GammaMonitor) as the quench does. Reported:
   samples/s received, samples lost (FIFO overflow or line), corrupt frames, and the process's CPU %
   (process CPU time / wall time; it includes the simulated bridge generating the samples, which
   runs in the same process, so the driver's own share is lower).
2. **Headroom**: the simulated clock is sped up (×``speed``: the bridge produces 3200 × speed
   samples per real second) to find the highest rate the same loop sustains: no sample lost and
   the host less than 0.1 s (real) behind the bridge at the end; and the driver's frame parser alone
   on pre-built frames (samples/s of one core).

    .venv/bin/python benchmarks/bench_stream.py [--seconds 10] [--repeats 3]

Prints a table and writes benchmarks/results/bench_stream.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from drivers import bridge_wire as wire
from drivers.adxl345 import Adxl345
from drivers.bench import BenchConfig, open_bench
from drivers.monitor import GammaMonitor

RESULTS = Path(__file__).resolve().parent / "results"


def live(speed: float, seconds: float, buffer_bytes: int | None = None) -> dict:
    faults = {"accelerometer": f"buffer={buffer_bytes}"} if buffer_bytes else {}
    bench = open_bench("sim", BenchConfig(generators="scpi", speed=speed, faults=faults))
    try:
        g = bench.generator(1)
        g.set_sine(125.0, 1.0)
        g.output(True)
        acc = bench.accelerometer
        mon = GammaMonitor(acc)
        acc.start_stream()
        mon.set_frequency(125.0, bench.clock.now())
        mon.poll()  # first read outside the timing
        n0, lost0 = acc.frames_ok, acc.samples_lost_overflow + acc.samples_lost_line
        w0, c0 = time.perf_counter(), time.process_time()
        while time.perf_counter() - w0 < seconds:
            mon.poll()
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        lag_real_s = (bench.clock.now() - mon.last_t) / speed  # how far behind the bridge the host is
        return {
            "lag_real_s": lag_real_s,
            "speed": speed,
            "offered_hz": 3200.0 * speed,
            "received_hz": (acc.frames_ok - n0) / wall,
            "lost": acc.samples_lost_overflow + acc.samples_lost_line - lost0,
            "overflows": acc.overflows,
            "corrupt": acc.frames_corrupt,
            "cpu_percent": 100.0 * cpu / wall,
            "windows": len(mon.windows),
        }
    finally:
        bench.close()


def parser_only(n: int = 320_000) -> float:
    """Samples/s the driver's frame parser decodes from bytes already received (one core)."""
    rng = np.random.default_rng(0)
    raw = wire.encode_frames(
        np.arange(n, dtype=np.uint32),
        rng.integers(-2000, 2000, (n, 3)).astype(np.int16),
        np.zeros(n, np.uint8),
    )
    acc = Adxl345.__new__(Adxl345)  # the parser without a port
    acc.odr_hz, acc._t0, acc._last_seq = 3200.0, 0.0, None
    acc.frames_ok = acc.frames_corrupt = acc.samples_lost_line = acc.samples_lost_overflow = acc.overflows = 0
    chunk = 14 * 3200 // 10  # what 0.1 s of stream brings
    acc._buf = bytearray()
    t = time.perf_counter()
    for i in range(0, len(raw), chunk):
        acc._buf += raw[i : i + chunk]
        acc._parse(0.0)
    dt = time.perf_counter() - t
    assert acc.frames_ok == n and acc.frames_corrupt == 0
    return n / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="real seconds per live run (default 10)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--speeds", type=float, nargs="+", default=[10, 30, 100, 300])
    args = ap.parse_args()

    rt = [live(1.0, args.seconds) for _ in range(args.repeats)]
    med = {
        k: statistics.median(r[k] for r in rt)
        for k in ("received_hz", "cpu_percent", "lost", "corrupt", "lag_real_s")
    }
    print(
        f"live 3200 Hz, real time, {args.seconds:g} s × {args.repeats}: received {med['received_hz']:.0f} "
        f"samples/s, lost {med['lost']:.0f}, corrupt {med['corrupt']:.0f}, CPU {med['cpu_percent']:.1f} %"
    )

    headroom = []
    for s in args.speeds:
        runs = [live(s, min(args.seconds, 3.0)) for _ in range(args.repeats)]
        h = {
            k: statistics.median(r[k] for r in runs)
            for k in ("offered_hz", "received_hz", "cpu_percent", "lost", "lag_real_s")
        }
        h["speed"] = s
        headroom.append(h)
        print(
            f"speed ×{s:g}: offered {h['offered_hz']:.0f}/s received {h['received_hz']:.0f}/s, lost "
            f"{h['lost']:.0f}, host behind by {h['lag_real_s']:.3f} s at the end, "
            f"CPU {h['cpu_percent']:.0f} %"
        )
    # sustained: everything offered arrives (no backlog growing) and nothing is lost
    ok = [h["offered_hz"] for h in headroom if h["lost"] == 0 and h["lag_real_s"] < 0.1]
    sustained = max(ok + [med["received_hz"]])
    parse = statistics.median(parser_only() for _ in range(args.repeats))
    print(
        f"highest rate sustained without loss: {sustained:.0f} samples/s ({sustained / 3200:.0f} × 3200 Hz)"
    )
    print(f"frame parser alone: {parse:.0f} samples/s ({parse / 3200:.0f} × 3200 Hz)")

    RESULTS.mkdir(exist_ok=True)
    out = {
        "benchmark": "bench_stream",
        "command": "benchmarks/bench_stream.py "
        + " ".join(f"--{k} {v}" for k, v in vars(args).items() if k != "speeds"),
        "realtime_3200hz": {**med, "runs": rt},
        "headroom": headroom,
        "sustained_without_loss_hz": sustained,
        "parser_only_hz": parse,
        "machine": {
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "load_average_1_5_15_at_end": os.getloadavg(),  # a shared machine: context for the CPU %
        },
    }
    (RESULTS / "bench_stream.json").write_text(json.dumps(out, indent=2))
    print(f"wrote {RESULTS / 'bench_stream.json'}")


if __name__ == "__main__":
    main()
