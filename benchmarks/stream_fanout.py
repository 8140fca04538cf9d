"""Live stream fan-out: 100 SSE clients on one live bench run, over a real service (``shakelab serve``
in a subprocess, simulated bench in real time).

Measured, for each source tree given (by default this checkout; ``--tree before=/path`` adds another,
e.g. a git worktree of an older commit, run one after the other in the same invocation):

* **delivery lag** of every Γ sample to every client: the wall time a client received the sample's
  ``samples`` message minus the wall time the service's store accepted the sample (the store's test
  hook ``SHAKELAB_SAMPLE_TRACE`` logs each accept with ``time.time()``). It includes the store's batch
  interval (0.5 s), so about 0.25 s on average is the floor;
* **/api/health latency**, polled every 50 ms by a separate process while the clients follow, and for
  ``--quiet`` s before they connect (the machine's own noise, with the run live);
* the **service's RSS** just before the clients connect (the run live for ``--quiet`` s), its peak
  while they follow, and after they leave (after ``--settle`` s);
* the load average of the machine at the start and end of each tree's run (the figures are only
  comparable on an idle machine).

Bar (issue 49): p99 delivery ≤ 1 s, health p99 ≤ 100 ms, RSS after the clients leave within 50 MB of
the start.

    .venv/bin/python benchmarks/stream_fanout.py [--clients 100] [--seconds 30]
        [--tree before=/work/wt-stream-before] [--tree after=.]

Prints a table and writes benchmarks/results/stream_fanout.json.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import psutil

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
TOKEN = "bench-token"
STEADY_AFTER_S = 5.0
"""Figures are also given for what follows the connections' burst (100 clients connecting at once)."""
BAR = {"delivery_p99_s": 1.0, "health_p99_ms": 100.0, "rss_after_minus_start_mb": 50.0}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _health_poller(base: str, stop, out) -> None:
    """Separate process: GET /api/health every 50 ms; puts (wall time, latency s) of each and the
    number of time-outs."""
    lat, timeouts = [], 0
    with httpx.Client(timeout=5.0) as client:
        while not stop.is_set():
            t0 = time.perf_counter()
            try:
                client.get(f"{base}/api/health").raise_for_status()
                lat.append((time.time(), time.perf_counter() - t0))
            except httpx.TimeoutException:
                timeouts += 1
            time.sleep(max(0.0, 0.05 - (time.perf_counter() - t0)))
    out.put((lat, timeouts))


async def _client(http: httpx.AsyncClient, url: str, log: list) -> None:
    """Follow one stream until cancelled; log (receive wall time, series, samples so far) per message."""
    counts: dict[str, int] = {}
    buf = b""
    async with http.stream("GET", url) as reply:
        reply.raise_for_status()
        async for part in reply.aiter_raw():
            now = time.time()
            buf += part
            *messages, buf = buf.split(b"\n\n")
            for msg in messages:
                if b"event: samples" not in msg:
                    continue
                data = json.loads(msg[msg.index(b"data: ") + 6:])
                n = counts.get(data["series"], 0) + len(data["t"])
                counts[data["series"]] = n
                log.append((now, data["series"], n))


def _rss_mb(proc: psutil.Process) -> float:
    return proc.memory_info().rss / 2**20


def _accepts(trace: Path, run_id: int, series: str) -> tuple[np.ndarray, np.ndarray]:
    """(wall time, samples accepted so far) of each accept of ``series`` in the store's trace."""
    times, counts = [], []
    for line in trace.read_text().splitlines():
        parts = line.split()
        if len(parts) == 5 and parts[1] == "accept" and parts[2] == str(run_id) and parts[3] == series:
            times.append(float(parts[0]))
            counts.append(int(parts[4]))
    return np.array(times), np.array(counts)


def _lags(logs: list[list], acc_t: np.ndarray, acc_n: np.ndarray, series: str, skip: int) -> np.ndarray:
    """Per sample and client: receive time minus accept time, for samples after the first ``skip``
    (those the clients read from the history when they connected)."""
    out = []
    sizes = np.diff(np.concatenate([[0], acc_n]))
    for log in logs:
        prev = 0
        for now, name, n in log:
            if name != series:
                continue
            # the accepts whose last sample lies in (prev, n] arrived with this message
            lo, hi = np.searchsorted(acc_n, prev, side="right"), np.searchsorted(acc_n, n, side="right")
            prev = n
            for i in range(max(lo, 0), hi):
                if acc_n[i] > skip:
                    out.append(np.full(sizes[i], now - acc_t[i]))
    return np.concatenate(out) if out else np.empty(0)


def _pct(values, q) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def one_tree(label: str, tree: Path, n_clients: int, seconds: float, settle: float, quiet: float) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix=f"stream-fanout-{label}-"))
    trace = tmp / "trace"
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=str(tree), SHAKELAB_DATA_DIR=str(tmp / "data"), SHAKELAB_TOKEN=TOKEN,
               SHAKELAB_PORT=str(port), SHAKELAB_SAMPLE_TRACE=str(trace), SHAKELAB_SIM_SPEEDUP="1",
               NUMBA_CACHE_DIR=str(ROOT / ".cache" / "numba"))
    code = "import sys, server; assert server.__file__.startswith(sys.argv[1]), server.__file__; " \
           "from server.cli import main; sys.exit(main(['serve']))"
    load0 = os.getloadavg()
    service = subprocess.Popen([sys.executable, "-c", code, str(tree)], cwd=tree, env=env,
                               stdout=subprocess.DEVNULL, stderr=open(tmp / "serve.log", "w"))
    proc = psutil.Process(service.pid)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{base}/api/health", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if service.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{label}: the service did not start; see {tmp / 'serve.log'}")
            time.sleep(0.2)
        auth = {"Authorization": f"Bearer {TOKEN}"}
        reply = httpx.post(f"{base}/api/runs", headers=auth, timeout=10,
                           json={"kind": "bench", "gamma_f": 3.5, "prep_s": 1.0, "duration": seconds + 60})
        reply.raise_for_status()
        run_id = reply.json()["id"]
        while httpx.get(f"{base}/api/runs/{run_id}", timeout=5).json()["status"] != "running":
            time.sleep(0.2)
        time.sleep(1.0)
        # the machine's own noise: /api/health with the run live and no stream client
        stop_poll, out = mp.Event(), mp.Queue()
        poller = mp.Process(target=_health_poller, args=(base, stop_poll, out))
        poller.start()
        cpu0, w0 = sum(proc.cpu_times()[:2]), time.perf_counter()
        time.sleep(quiet)
        cpu_quiet = (sum(proc.cpu_times()[:2]) - cpu0) / (time.perf_counter() - w0)
        stop_poll.set()
        health0, timeouts0 = out.get(timeout=30)
        poller.join(timeout=10)
        health0_ms = 1e3 * np.array([x for _, x in health0])
        rss_start = _rss_mb(proc)  # the run has settled (its camera's pipeline allocated): clients come now

        stop_poll, out = mp.Event(), mp.Queue()
        poller = mp.Process(target=_health_poller, args=(base, stop_poll, out))
        poller.start()
        logs = [[] for _ in range(n_clients)]
        rss_during = []

        async def follow_all():
            limits = httpx.Limits(max_connections=n_clients + 5, max_keepalive_connections=0)
            async with httpx.AsyncClient(timeout=httpx.Timeout(30.0, read=None), limits=limits) as http:
                url = f"{base}/api/runs/{run_id}/stream"
                tasks = [asyncio.create_task(_client(http, url, log)) for log in logs]
                t_end = time.monotonic() + seconds
                while time.monotonic() < t_end:
                    rss_during.append(_rss_mb(proc))
                    await asyncio.sleep(0.5)
                for task in tasks:
                    task.cancel()  # the clients leave: their connections close
                await asyncio.gather(*tasks, return_exceptions=True)

        connected_at = time.time()
        cpu0, own0, w0 = sum(proc.cpu_times()[:2]), time.process_time(), time.perf_counter()
        asyncio.run(follow_all())
        cpu_service = (sum(proc.cpu_times()[:2]) - cpu0) / (time.perf_counter() - w0)
        cpu_clients = (time.process_time() - own0) / (time.perf_counter() - w0)
        stop_poll.set()
        health, timeouts = out.get(timeout=30)
        poller.join(timeout=10)
        time.sleep(settle)
        rss_after = _rss_mb(proc)

        acc_t, acc_n = _accepts(trace, run_id, "gamma")
        skip = int(acc_n[acc_t < connected_at][-1]) if (acc_t < connected_at).any() else 0
        lags = _lags(logs, acc_t, acc_n, "gamma", skip)
        # after the connections' burst: samples accepted from 5 s after the clients began to connect
        later = acc_t > connected_at + STEADY_AFTER_S
        steady = _lags(logs, acc_t, acc_n, "gamma", int(acc_n[~later][-1]) if (~later).any() else 0)
        # every client got every sample accepted while it followed, and ended where the others did
        received = [max((n for _, s, n in log if s == "gamma"), default=0) for log in logs]
        httpx.post(f"{base}/api/runs/{run_id}/abort", headers=auth, timeout=10)
        health_ms = 1e3 * np.array([x for _, x in health])
        steady_ms = 1e3 * np.array([x for t, x in health if t > connected_at + STEADY_AFTER_S])
        revision = subprocess.run(["git", "-C", str(tree), "describe", "--always", "--dirty"],
                                  capture_output=True, text=True).stdout.strip()
        changed = subprocess.run(["git", "-C", str(tree), "status", "--short", "--untracked-files=no"],
                                 capture_output=True, text=True).stdout.split()[1::2]
        row = {
            "label": label, "tree": str(tree), "revision": revision, "files_changed_from_revision": changed,
            "clients": n_clients, "seconds": seconds,
            "load_average_1m_start_end": [load0[0], os.getloadavg()[0]],
            "delivery_lag_s": {"p50": _pct(lags, 50), "p99": _pct(lags, 99), "max": _pct(lags, 100),
                               "samples_x_clients": int(lags.size),
                               "p50_from_5s_after_connecting": _pct(steady, 50),
                               "p99_from_5s_after_connecting": _pct(steady, 99)},
            "samples_received_min_max": [min(received), max(received)],
            "health_ms_no_clients": {"p50": _pct(health0_ms, 50), "p99": _pct(health0_ms, 99),
                                     "requests": int(health0_ms.size), "timeouts_5s": timeouts0},
            "health_ms": {"p50": _pct(health_ms, 50), "p99": _pct(health_ms, 99), "max": _pct(health_ms, 100),
                          "requests": int(health_ms.size), "timeouts_5s": timeouts,
                          "p99_from_5s_after_connecting": _pct(steady_ms, 99)},
            "cpu_cores_used": {"service": cpu_service, "service_no_clients": cpu_quiet,
                               "clients": cpu_clients},
            "rss_mb": {"start": rss_start, "peak_during": max(rss_during), "after": rss_after,
                       "after_minus_start": rss_after - rss_start},
        }
        row["meets_bar"] = bool(
            row["delivery_lag_s"]["p99"] is not None and row["delivery_lag_s"]["p99"] <= BAR["delivery_p99_s"]
            and row["health_ms"]["p99"] <= BAR["health_p99_ms"] and timeouts == 0
            and row["rss_mb"]["after_minus_start"] <= BAR["rss_after_minus_start_mb"])
        return row
    finally:
        service.send_signal(signal.SIGTERM)
        try:
            service.wait(timeout=20)
        except subprocess.TimeoutExpired:
            service.kill()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=30.0, help="how long the clients follow the run")
    ap.add_argument("--settle", type=float, default=5.0, help="seconds after the clients leave before RSS")
    ap.add_argument("--quiet", type=float, default=8.0,
                    help="seconds /api/health is polled before the clients connect (the machine's noise)")
    ap.add_argument("--tree", action="append", default=[],
                    help="LABEL=PATH of a source tree to measure (repeatable); default: this checkout")
    ap.add_argument("--out", type=Path, default=RESULTS / "stream_fanout.json", help="where the JSON goes")
    args = ap.parse_args()
    trees = [t.split("=", 1) for t in args.tree] or [["this", str(ROOT)]]
    rows = []
    for label, path in trees:
        row = one_tree(label, Path(path).resolve(), args.clients, args.seconds, args.settle, args.quiet)
        rows.append(row)
        d, h, h0, m, c = (row["delivery_lag_s"], row["health_ms"], row["health_ms_no_clients"],
                          row["rss_mb"], row["cpu_cores_used"])
        print(f"{label:>8}: delivery p50 {d['p50']:.3f} s p99 {d['p99']:.3f} s (from 5 s: "
              f"{d['p50_from_5s_after_connecting']:.3f}, {d['p99_from_5s_after_connecting']:.3f}) | "
              f"health p50 {h['p50']:.1f} p99 {h['p99']:.1f} ms (from 5 s: p99 "
              f"{h['p99_from_5s_after_connecting']:.1f}; {h['timeouts_5s']} time-outs; "
              f"no clients: p99 {h0['p99']:.1f} ms) | "
              f"RSS {m['start']:.0f} → peak {m['peak_during']:.0f} → after {m['after']:.0f} MB | "
              f"CPU service {c['service']:.2f} (no clients {c['service_no_clients']:.2f}) clients "
              f"{c['clients']:.2f} | "
              f"load {row['load_average_1m_start_end']} | bar {'met' if row['meets_bar'] else 'NOT met'}",
              flush=True)
    result = {
        "machine": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
        "note": "shared machine (other jobs running): see each row's load average; figures are comparable "
                "only between rows of one invocation, and the bar is meant for an idle machine",
        "bar": BAR, "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
