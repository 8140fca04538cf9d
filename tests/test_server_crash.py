"""Crash test: the service (a real ``shakelab serve`` process) is killed with SIGKILL while a twin run
and a bench run are live. At the next start both runs are ``interrupted``, their data is kept, and
each series has lost at most the one batch the writer had not yet committed. The orphaned twin worker
process stops by itself.

What the service had accepted and batched is known from the store's trace (``SHAKELAB_SAMPLE_TRACE``,
written with ``os.write`` so that it survives the kill): an ``accept`` line per delivery with the
series' cumulative count, a ``swap`` line per series when the writer takes a batch (count so far), a
``commit`` line when that batch is in the database. After the restart each series holds exactly the
samples up to its last committed batch (or, if the kill hit a commit, up to the batch before): only
the batch in flight and the one being collected can be lost, and batches are taken every 0.5 s."""

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections import defaultdict
from datetime import datetime
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings

pytest.importorskip("drivers.quench")
pytest.importorskip("twin.engine")

ROOT = Path(__file__).resolve().parents[1]
FLUSH_S = 0.5
TOKEN = "crash-token"


@pytest.fixture(scope="module", autouse=True)
def warm_twin():
    """Compile the twin's kernels here first (slow only on a cold numba cache), so the workers the
    service starts load them from the cache and the waits below measure the service, not numba."""
    from server.runner import warm_twin_kernels

    warm_twin_kernels()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(check, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if check():
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _twin_workers(pid: int) -> list[int]:
    """Child processes of ``pid`` running a multiprocessing spawn worker (Linux /proc)."""
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids += [int(x) for x in (task / "children").read_text().split()]
    return [k for k in kids if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]


def _batch_starts(trace: Path) -> list[float]:
    """When the writer took each batch (its first swap line), from the service's sample trace."""
    starts, taking = [], False
    for line in trace.read_text().splitlines() if trace.exists() else []:
        fields = line.split()
        if len(fields) < 2:  # a line still being written
            continue
        t, what = fields[:2]
        if what == "swap" and not taking:
            starts.append(float(t))
        taking = what == "swap" or (taking and what == "accept")
    return starts


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")


def test_sigkill_during_runs_loses_at_most_one_batch(tmp_path):
    port = _free_port()
    trace = tmp_path / "samples.trace"
    env = dict(os.environ, SHAKELAB_DATA_DIR=str(tmp_path), SHAKELAB_PORT=str(port), SHAKELAB_TOKEN=TOKEN,
               SHAKELAB_SIM_SPEEDUP="5", SHAKELAB_FLUSH_INTERVAL_S=str(FLUSH_S),
               SHAKELAB_SAMPLE_TRACE=str(trace))
    service = subprocess.Popen([sys.executable, "-m", "server.cli", "serve"], cwd=ROOT, env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    try:
        with httpx.Client(base_url=base, timeout=10) as http:
            _wait_for(lambda: http.get("/api/health").status_code == 200, 60, "the service")
            twin = http.post("/api/runs", json={"kind": "twin", "gamma_f": 3.5, "duration": 60, "lattice": 3},
                             headers=auth).json()["id"]
            bench = http.post("/api/runs", headers=auth, json={
                "kind": "bench", "gamma_f": 3.36, "prep_s": 1, "duration": 600}).json()["id"]
            def twin_has_samples():
                run = http.get(f"/api/runs/{twin}").json()
                assert run["status"] in ("queued", "running"), run["error"]
                return len(http.get(f"/api/runs/{twin}/series/phi_s").json()["t"]) >= 3

            _wait_for(twin_has_samples, 180, "twin samples")
            _wait_for(lambda: (http.get(f"/api/runs/{bench}").json()["progress"]["t_s"] or -1) > 1.0, 60,
                      "bench samples after the quench")
            assert {http.get(f"/api/runs/{i}").json()["status"] for i in (twin, bench)} == {"running"}
            # enough batches to judge the writer's pace by, however slowly a loaded machine got here
            _wait_for(lambda: len(_batch_starts(trace)) >= 4, 60, "four batches taken by the writer")
            # the waits above end just after a batch was taken; kill mid-interval, with samples uncommitted
            time.sleep(2.3 * FLUSH_S)
        workers = _twin_workers(service.pid)
        assert len(workers) == 1
    finally:
        t_kill = time.time()
        os.kill(service.pid, signal.SIGKILL)  # no clean-up of any kind
        service.wait(timeout=30)
    try:
        # the orphaned twin worker notices its parent is gone and stops by itself
        _wait_for(lambda: not any(_alive(w) for w in workers), 20, "the orphaned twin worker to stop")
    finally:
        os.killpg(service.pid, signal.SIGKILL)  # whatever is left of the session

    lines = [line.split() for line in trace.read_text().splitlines()]
    produced, swaps, commits = {}, defaultdict(list), []
    for k, (t, what, *rest) in enumerate(lines):
        if what == "accept":
            produced[(int(rest[0]), rest[1])] = int(rest[2])
        elif what == "swap":
            swaps[(int(rest[0]), rest[1])].append((k, int(rest[2]), float(t)))
        elif what == "commit":
            commits.append(k)
    swap_times = _batch_starts(trace)
    assert len(swap_times) >= 4
    # batches are taken every flush interval (a loaded machine may stretch it, not double it)
    assert sorted(b - a for a, b in zip(swap_times, swap_times[1:], strict=False))[
        len(swap_times) // 2 - 1] < 2 * FLUSH_S
    assert t_kill - swap_times[-1] < 4 * FLUSH_S  # the writer was batching up to the kill

    with TestClient(create_app(Settings(data_dir=tmp_path, token=TOKEN))) as client:
        for run_id in (twin, bench):
            run = client.get(f"/api/runs/{run_id}").json()
            assert run["status"] == "interrupted"
            assert "stopped" in run["error"]
            # it ended with its last data, before the kill, and is censored at the time it covered
            ended = datetime.fromisoformat(run["ended_at"]).timestamp()
            assert swap_times[0] - 1 < ended <= t_kill, (ended, t_kill)
            assert run["tau_m"]["censored"] and run["tau_m"]["lower_bound_s"] > 0, run["tau_m"]
        # the bench the run drove was made safe at the start, and the run says so
        safe = [e for e in client.get(f"/api/runs/{bench}/events").json()["items"] if e["kind"] == "safe"]
        assert safe[-1]["detail"] == {"problems": [], "status": "interrupted", "when": "start-up"}, safe
        assert client.get("/api/bench").json()["connected"] is True
        checked = set()
        for key, total in produced.items():
            run_id, name = key
            stored = len(client.get(f"/api/runs/{run_id}/series/{name}").json()["t"])
            history = swaps[key]
            k_last, last, _ = history[-1] if history else (-1, 0, 0.0)
            before = history[-2][1] if len(history) > 1 else 0
            if any(c > k_last for c in commits):
                # the last batch with this series was committed: exactly it is stored; only what was
                # collected after it (less than one flush interval's worth) is lost
                assert stored == last, (key, stored, last, total)
            else:
                # killed while that batch was being committed: it is either in or out, whole
                assert stored in (before, last), (key, stored, before, last, total)
            assert stored <= total
            if stored > 0:
                checked.add(key)
        # the bench's Γ(t) and the twin's Φ_s(t) both had committed samples to check
        assert {(bench, "gamma"), (twin, "phi_s")} <= checked, produced


def test_sigterm_with_a_live_stream_open_ends_the_runs_and_leaves_the_bench_safe(tmp_path):
    """A stop (SIGTERM, as systemd or Ctrl-C sends) while a dashboard follows a run: a live stream does
    not end by itself, so the service must end it on the stop rather than wait for it, then end its
    runs itself — ``interrupted`` on the way down, not at the next start — with the bench left safe."""
    import sqlite3
    import threading

    from server.commands.serve import GRACEFUL_SHUTDOWN_S

    port = _free_port()
    env = dict(os.environ, SHAKELAB_DATA_DIR=str(tmp_path), SHAKELAB_PORT=str(port), SHAKELAB_TOKEN=TOKEN,
               SHAKELAB_SIM_SPEEDUP="5")
    log_path = tmp_path / "service.log"
    log = log_path.open("w")
    service = subprocess.Popen([sys.executable, "-m", "server.cli", "serve"], cwd=ROOT, env=env,
                               stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    stream_ended = threading.Event()

    def follow(run_id):
        try:
            with httpx.stream("GET", f"{base}/api/runs/{run_id}/stream", timeout=None) as reply:
                for _ in reply.iter_lines():
                    pass
        except httpx.HTTPError:
            pass
        stream_ended.set()

    try:
        with httpx.Client(base_url=base, timeout=10) as http:
            _wait_for(lambda: http.get("/api/health").status_code == 200, 60, "the service")
            twin = http.post("/api/runs", headers=auth, json={
                "kind": "twin", "gamma_f": 3.5, "duration": 600, "lattice": 3}).json()["id"]
            bench = http.post("/api/runs", headers=auth, json={
                "kind": "bench", "gamma_f": 3.36, "prep_s": 1, "duration": 600}).json()["id"]
            _wait_for(lambda: len(http.get(f"/api/runs/{twin}/series/phi_s").json()["t"]) >= 1, 180,
                      "twin samples")
            _wait_for(lambda: (http.get(f"/api/runs/{bench}").json()["progress"]["t_s"] or -1) > 1.0, 60,
                      "bench samples after the quench")
            threading.Thread(target=follow, args=(twin,), daemon=True).start()
            time.sleep(1.0)
            assert not stream_ended.is_set()
        t_stop = time.monotonic()
        service.send_signal(signal.SIGTERM)
        try:
            service.wait(timeout=GRACEFUL_SHUTDOWN_S + 20)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the service did not stop within {GRACEFUL_SHUTDOWN_S + 20} s of SIGTERM "
                        "with a live stream open")
        stop_s = time.monotonic() - t_stop
    finally:
        if service.poll() is None:
            service.kill()
            service.wait()
        with contextlib.suppress(ProcessLookupError):  # a clean stop leaves nothing behind
            os.killpg(service.pid, signal.SIGKILL)
        log.close()
    assert service.returncode in (0, -signal.SIGTERM), service.returncode  # uvicorn re-raises the signal
    assert stream_ended.wait(5)
    # the stream ended by itself on the stop, rather than being cancelled at the limit with a traceback
    text = log_path.read_text()
    assert "timeout graceful shutdown exceeded" not in text and "Traceback" not in text, text[-3000:]
    assert stop_s < GRACEFUL_SHUTDOWN_S + 15, stop_s
    # read the database as the stopped service left it (a new service would mark leftovers itself)
    with sqlite3.connect(tmp_path / "shakelab.db") as db:
        statuses = dict(db.execute("SELECT id, status FROM runs WHERE id IN (?, ?)", (twin, bench)))
        errors = [e for (e,) in db.execute("SELECT error FROM runs WHERE id IN (?, ?)", (twin, bench))]
        kinds = {k for (k,) in db.execute("SELECT kind FROM events WHERE run_id = ?", (bench,))}
    assert statuses == {twin: "interrupted", bench: "interrupted"}, (statuses, stop_s)
    assert all("shut down" in e for e in errors), errors
    assert "safe" in kinds, kinds
