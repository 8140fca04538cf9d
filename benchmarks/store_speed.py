"""Run store speed: sustained sample insert rate and read-back time for 10⁶ samples of one series.

Inserts go through the real batched writer (``Store.append_samples``, committed every 0.5 s) into a
SQLite file in WAL mode; the clock stops when the last sample is committed. Read-back is timed for
the store (NumPy arrays) and for ``GET /api/runs/{id}/series/gamma`` (JSON) through the real app.
Each figure is the median of ``--repeats`` fresh databases.

    .venv/bin/python benchmarks/store_speed.py [--samples 1000000] [--repeats 3]

Prints a table and writes benchmarks/results/store_speed.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings

RESULTS = Path(__file__).resolve().parent / "results"


def one_database(n_samples: int, per_call: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        app = create_app(Settings(data_dir=Path(tmp), token="bench"))
        store = app.state.store
        (run,) = store.create_runs([dict(
            kind="bench", role="bench", status="running", gamma0=1.68, gamma_f=3.36, f0_hz=125.0,
            f_hz=78.0, prep_s=5.0, duration=120.0, lattice=30, model="spherocube", preset="standard",
            seed=0, protocol={"segments": []})])
        t = np.arange(n_samples) / 3200.0
        v = 3.36 + 0.01 * np.sin(t)
        s = np.full(n_samples, 0.01)
        start = time.perf_counter()
        for i in range(0, n_samples, per_call):
            store.append_samples(run.id, "gamma", t[i:i + per_call], v[i:i + per_call], s[i:i + per_call])
        submitted = time.perf_counter()
        store.flush(timeout=600)
        committed = time.perf_counter()
        assert store.count_samples(run.id, "gamma") == n_samples

        r0 = time.perf_counter()
        back = store.read_series(run.id, "gamma")
        r1 = time.perf_counter()
        np.testing.assert_array_equal(back.v, v)
        with TestClient(app) as client:
            h0 = time.perf_counter()
            reply = client.get(f"/api/runs/{run.id}/series/gamma")
            h1 = time.perf_counter()
        assert reply.status_code == 200 and len(reply.json()["t"]) == n_samples
        db_bytes = (Path(tmp) / "shakelab.db").stat().st_size + sum(
            p.stat().st_size for p in Path(tmp).glob("shakelab.db-*"))
        store.close()
    return {"insert_rate_per_s": n_samples / (committed - start),
            "submit_s": submitted - start, "commit_wait_s": committed - submitted,
            "read_store_s": r1 - r0, "read_http_json_s": h1 - h0, "db_bytes": db_bytes}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=1_000_000)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    rows = []
    for per_call in (10, 100, 1000):
        runs = [one_database(args.samples, per_call) for _ in range(args.repeats)]
        row = {"samples": args.samples, "samples_per_call": per_call, "repeats": args.repeats}
        for key in runs[0]:
            row[key] = statistics.median(r[key] for r in runs)
        rows.append(row)
        print(f"{args.samples:>8} samples, {per_call:>5}/call: insert {row['insert_rate_per_s']:>12,.0f} /s "
              f"(commit wait {row['commit_wait_s']:.2f} s), read store {row['read_store_s'] * 1e3:7.1f} ms, "
              f"read HTTP/JSON {row['read_http_json_s']:.2f} s, file {row['db_bytes'] / 1e6:.1f} MB")
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / "store_speed.json"
    out.write_text(json.dumps({"machine": platform.platform(), "python": platform.python_version(),
                               "medians_of": args.repeats, "rows": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
