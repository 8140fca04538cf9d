"""The live stream through a real HTTP server (uvicorn on a free port): 50 concurrent clients on one
live run all receive every sample, once, in order; a client that drops mid-run and reconnects with
Last-Event-ID misses nothing. The run's data is produced into the store by a feeder thread at a
steady rate while the clients follow (bounded: the whole test takes a few seconds)."""

import asyncio
import json
import socket
import threading
import time

import httpx
import pytest
import uvicorn

from server.app import create_app
from server.settings import Settings

N_CLIENTS = 50
N_BATCHES = 40
PER_BATCH = 25


def _row():
    return dict(kind="twin", role="twin", status="running", gamma0=1.68, gamma_f=3.5, f0_hz=125.0,
                f_hz=60.0, prep_s=0.0, duration=5.0, lattice=4, model="spherocube", preset="standard",
                seed=0, protocol={"segments": []})


@pytest.fixture
def live(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, token="tok", flush_interval_s=0.05))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.02)
    assert server.started
    yield app, f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(timeout=10)


def _feed(store, run_id, started: threading.Event):
    started.wait(10)
    for b in range(N_BATCHES):
        t = [(b * PER_BATCH + i) * 1e-3 for i in range(PER_BATCH)]
        store.append_samples(run_id, "gamma", t, [3.36] * PER_BATCH)
        if b % 10 == 0:
            store.add_event(run_id, t[0], "relay_switched", {"batch": b})
        time.sleep(0.01)
    store.set_run(run_id, status="completed")


async def _follow(client, url, last_id=None, stop_after=None):
    """Read one stream; returns (sample times, event seqs, last message id, saw end)."""
    headers = {"Last-Event-ID": last_id} if last_id else {}
    times, seqs, msg, last, n_samples = [], [], {}, last_id, 0
    async with client.stream("GET", url, headers=headers) as reply:
        assert reply.status_code == 200
        async for line in reply.aiter_lines():
            if line.startswith(":"):
                continue
            if line:
                key, _, value = line.partition(": ")
                msg[key] = value
                continue
            kind, data = msg.get("event"), json.loads(msg.get("data", "null"))
            last = msg.get("id", last)
            msg = {}
            if kind == "samples":
                times.extend(data["t"])
                n_samples += 1
                if stop_after is not None and n_samples >= stop_after:
                    return times, seqs, last, False
            elif kind == "events":
                seqs.extend(e["seq"] for e in data["items"])
            elif kind == "end":
                return times, seqs, last, True
    return times, seqs, last, False


def test_fifty_clients_receive_every_sample_of_a_live_run(live):
    app, base = live
    store = app.state.store
    (run,) = store.create_runs([_row()])
    url = f"{base}/api/runs/{run.id}/stream"
    started = threading.Event()
    feeder = threading.Thread(target=_feed, args=(store, run.id, started))
    feeder.start()

    async def main():
        limits = httpx.Limits(max_connections=N_CLIENTS + 5)
        async with httpx.AsyncClient(timeout=30, limits=limits) as client:
            tasks = [asyncio.create_task(_follow(client, url)) for _ in range(N_CLIENTS)]
            # one more client drops after 3 sample messages and reconnects with its last id
            async def reconnecting():
                first = await _follow(client, url, stop_after=3)
                await asyncio.sleep(0.1)
                second = await _follow(client, url, last_id=first[2])
                return first[0] + second[0], first[1] + second[1], second[2], second[3]
            tasks.append(asyncio.create_task(reconnecting()))
            await asyncio.sleep(0.3)  # the clients are connected before the run produces
            started.set()
            return await asyncio.wait_for(asyncio.gather(*tasks), timeout=60)

    results = asyncio.run(main())
    feeder.join()
    expected = [(i) * 1e-3 for i in range(N_BATCHES * PER_BATCH)]
    stored = store.read_series(run.id, "gamma").t.tolist()
    assert stored == expected
    all_seqs = [e.id for e in store.read_events(run.id)]
    assert len(all_seqs) == N_BATCHES // 10
    assert len(results) == N_CLIENTS + 1
    for times, seqs, _, ended in results:
        assert ended
        assert times == expected
        assert seqs == all_seqs
