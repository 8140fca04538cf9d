"""The live stream's fan-out: the clients of one live run share one read of the store per commit
(counted by a spy on the store's read), every client still gets every sample and event once and in
order, a client that falls behind what the shared log keeps catches up on its own, and the log is
dropped when the run's last client leaves. The stream generator is driven directly (no HTTP)."""

import asyncio
import json
import time

import pytest

from server.app import create_app
from server.routes import stream
from server.routes.stream import Cursor, follow, hub_of
from server.settings import Settings

N_CLIENTS = 20
N_COMMITS = 15


def _row():
    return dict(kind="twin", role="twin", status="running", gamma0=1.68, gamma_f=3.5, f0_hz=125.0,
                f_hz=60.0, prep_s=0.0, duration=5.0, lattice=4, model="spherocube", preset="standard",
                seed=0, protocol={"segments": []})


class Request:
    """The part of a request the stream uses: the app (its store, its stopping flag)."""

    def __init__(self, app):
        self.app = app

    async def is_disconnected(self) -> bool:
        return False


@pytest.fixture
def app(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, token="tok", flush_interval_s=10.0))
    yield app
    app.state.store.close()


class Reads:
    """Spy on the store's read of new series chunks (one per stream read)."""

    def __init__(self, store, monkeypatch):
        self.calls = 0
        real = store.new_chunks

        def counted(*args, **kwargs):
            self.calls += 1
            return real(*args, **kwargs)

        monkeypatch.setattr(store, "new_chunks", counted)


async def _client(app, run_id, out: dict, delay_s: float = 0.0):
    """Follow one stream to its end; ``out`` gets the sample times, event seqs and message ids."""
    out.update(t=[], seqs=[], ids=[], kinds=[])
    async for text in follow(Request(app), app.state.store, run_id, Cursor()):
        for message in text.split("\n\n")[:-1]:
            if message.startswith(":"):
                continue
            fields = dict(line.split(": ", 1) for line in message.split("\n"))
            out["ids"].append(fields["id"])
            out["kinds"].append(fields["event"])
            data = json.loads(fields["data"])
            if fields["event"] == "samples":
                out["t"].extend(data["t"])
            elif fields["event"] == "events":
                out["seqs"].extend(e["seq"] for e in data["items"])
        if delay_s:
            await asyncio.sleep(delay_s)


def _produce(store, run_id, first: int, n: int, pause_s: float = 0.01) -> list[float]:
    """``n`` commits of 5 samples each (an event every fifth), then nothing; returns the times."""
    times = []
    for b in range(first, first + n):
        t = [round(b * 0.05 + i * 0.01, 6) for i in range(5)]
        times += t
        store.append_samples(run_id, "gamma", t, [3.4] * 5)
        if b % 5 == 0:
            store.add_event(run_id, t[0], "relay_switched", {"batch": b})
        store.flush()
        time.sleep(pause_s)
    return times


async def _until(predicate, what: str, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.01)


def _check_complete(out: dict, expected_t: list[float], all_seqs: list[int]) -> None:
    assert out["kinds"][0] == "status" and out["kinds"][-1] == "end"
    assert out["t"] == expected_t
    assert out["seqs"] == all_seqs
    cursors = [tuple(map(int, i.split("."))) for i in out["ids"]]
    # every component of the cursor only grows; a message that carries data moves it on
    for a, b in zip(cursors, cursors[1:], strict=False):
        assert all(y >= x for x, y in zip(a, b, strict=True)), (a, b)


def test_clients_of_one_run_share_one_read_per_commit(app, monkeypatch):
    store = app.state.store
    (run,) = store.create_runs([_row()])
    history = _produce(store, run.id, 0, 3, pause_s=0)  # read by each client on its own on connecting
    reads = Reads(store, monkeypatch)
    outs = [{} for _ in range(N_CLIENTS)]

    async def main():
        hub = hub_of(app)
        tasks = [asyncio.create_task(_client(app, run.id, out)) for out in outs]
        await _until(lambda: hub.feed_of(run.id) is not None
                     and len(hub.feed_of(run.id).clients) == N_CLIENTS, "the clients to join the feed")
        before_reads, before_gen = reads.calls, store.generation
        new = await asyncio.to_thread(_produce, store, run.id, 3, N_COMMITS)
        await asyncio.to_thread(store.set_run, run.id, status="completed")
        await asyncio.wait_for(asyncio.gather(*tasks), 30)
        return new, reads.calls - before_reads, store.generation - before_gen

    new, n_reads, n_commits = asyncio.run(main())
    assert n_commits >= N_COMMITS + 1
    # one read per commit at most (fewer when commits come faster than a read), not one per client
    assert 1 <= n_reads <= n_commits
    all_seqs = [e.id for e in store.read_events(run.id)]
    assert len(all_seqs) == 4
    for out in outs:
        _check_complete(out, history + new, all_seqs)
    assert hub_of(app).feeds == {}


def test_a_client_behind_the_shared_log_catches_up_on_its_own_and_misses_nothing(app, monkeypatch):
    store = app.state.store
    (run,) = store.create_runs([_row()])
    monkeypatch.setattr(stream, "LOG_MAX_RECORDS", 3)
    fell_behind = []
    take = stream.RunFeed.take

    def spied_take(feed, client):
        got = take(feed, client)
        if got is None:
            fell_behind.append(client)
        return got

    monkeypatch.setattr(stream.RunFeed, "take", spied_take)
    fast = [{} for _ in range(4)]
    slow = {}

    async def main():
        hub = hub_of(app)
        tasks = [asyncio.create_task(_client(app, run.id, out)) for out in fast]
        tasks.append(asyncio.create_task(_client(app, run.id, slow, delay_s=0.03)))
        await _until(lambda: hub.feed_of(run.id) is not None and len(hub.feed_of(run.id).clients) == 5,
                     "the clients to join the feed")
        new = await asyncio.to_thread(_produce, store, run.id, 0, 30, 0.005)
        await asyncio.to_thread(store.set_run, run.id, status="completed")
        await asyncio.wait_for(asyncio.gather(*tasks), 60)
        return new

    expected = asyncio.run(main())
    all_seqs = [e.id for e in store.read_events(run.id)]
    assert fell_behind, "the slow client never fell behind the log: the test did not test it"
    for out in [*fast, slow]:
        _check_complete(out, expected, all_seqs)
    assert hub_of(app).feeds == {}


def test_the_feed_and_its_log_go_when_the_last_client_leaves(app):
    store = app.state.store
    (run,) = store.create_runs([_row()])
    outs = [{} for _ in range(5)]

    async def main():
        hub = hub_of(app)
        tasks = [asyncio.create_task(_client(app, run.id, out)) for out in outs]
        await _until(lambda: hub.feed_of(run.id) is not None and len(hub.feed_of(run.id).clients) == 5,
                     "the clients to join the feed")
        feed = hub.feed_of(run.id)
        await asyncio.to_thread(_produce, store, run.id, 0, 3)
        await _until(lambda: all(len(out["t"]) == 15 for out in outs), "the samples to arrive")
        for task in tasks[:4]:
            task.cancel()
        await asyncio.gather(*tasks[:4], return_exceptions=True)
        assert hub.feed_of(run.id) is feed and len(feed.clients) == 1
        tasks[4].cancel()
        await asyncio.gather(tasks[4], return_exceptions=True)
        assert hub.feeds == {} and not feed.clients
        await asyncio.wait_for(feed.task, 5)  # its reader ends too
        return feed

    feed = asyncio.run(main())
    assert feed.done and feed.error is None


def test_a_client_joining_the_feed_sends_no_status_older_than_its_own_and_nothing_twice():
    from server.routes.stream import Batch, Client, Record

    def samples(i):
        return Record("samples", json.dumps({"series": "gamma", "t": [i], "v": [1.0], "sigma": None}), i)

    # the client read chunks up to 6 and status "t_s 2" on its own, in a read that ended at 10.0
    client = Client(Cursor(6, 0, 0, 0), last_status='{"t_s":2}', read_done=10.0)
    # the feed's read of chunks 5…7 began at 9.0, before the client's read ended: its status is older
    older = Batch(0, Cursor(4, 0, 0, 0), 9.0, 10.5, [Record("status", '{"t_s":1}'), samples(5), samples(6),
                                                     samples(7)], 0)
    text, ended = older.send(client)
    assert text == f"id: 7.0.0.0\nevent: samples\ndata: {samples(7).data}\n\n" and not ended
    # the next read began after: its status is sent, and the run's end with it
    newer = Batch(1, Cursor(7, 0, 0, 0), 10.6, 11.0, [Record("status", '{"t_s":3}'), samples(8)], 0)
    text, _ = newer.send(client)
    assert text.startswith('id: 7.0.0.0\nevent: status\ndata: {"t_s":3}\n\n') and "id: 8.0.0.0" in text
    # a batch that ends the stream sends its (final) status even from a read that began earlier
    late = Client(Cursor(8, 0, 0, 0), last_status='{"t_s":3}', read_done=20.0)
    last = Batch(2, Cursor(8, 0, 0, 0), 19.0, 21.0, [Record("status", '{"status":"completed"}'),
                                                    Record("end", '{"status":"completed"}')], 0)
    text, ended = last.send(late)
    assert ended and text.count("event: status") == 1 and text.endswith(
        'event: end\ndata: {"status":"completed"}\n\n')
    # clients in the same place share the batch's text, made once
    twin = Client(Cursor(7, 0, 0, 0), last_status='{"t_s":2}', read_done=10.5)
    assert newer.send(twin)[0] is newer.send(Client(Cursor(7, 0, 0, 0), '{"t_s":2}', read_done=10.5))[0]
    assert twin.cursor == Cursor(8, 0, 0, 0)
