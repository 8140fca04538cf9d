"""The live stream of a run (Server-Sent Events): new samples, events, g(r) and frames as they are
stored, resumable from a cursor so that a client that reconnects misses nothing and gets nothing twice.

The cursor (the ``id:`` of every message) is ``"<chunk>.<event>.<rdf>.<frame>"``: the last series
chunk, event, g(r) snapshot and frame reference sent. The stream reads only what the store has
committed, so what it sends is what ``GET /series`` would return.

All clients of a live run share one reader of it (:class:`RunFeed`): after each commit of the store
it reads the run's new rows once, encodes them once, and appends them as a batch to a log that every
client follows at its own pace with its own cursor (clients in step share each batch's text too). A
client first reads on its own from its cursor (the history, or what it missed; clients that come from
the same cursor together share that read) and then joins the feed at the latest batch its cursor
covers; a client that falls further behind than the log keeps (:data:`LOG_MAX_RECORDS`,
:data:`LOG_MAX_BYTES`) leaves it, reads on its own again and rejoins. So a slow client never holds
the others back, and the log holds what some client has still to send and the last
:data:`LOG_KEEP_S`; it goes when the run's last client leaves.
"""

from __future__ import annotations

import asyncio
import json
from collections import deque
from dataclasses import dataclass, field, replace

from fastapi import APIRouter, Header, HTTPException, Query, Request
from fastapi.encoders import jsonable_encoder
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from server.guards import brief
from server.routes.common import ID_MAX, RunId, finite_list, run_or_404, store_of
from server.schemas import event_out, run_out
from server.store import Store, unpack
from server.tables import FINAL_STATUSES

router = APIRouter(prefix="/api/runs/{run_id}", tags=["stream"])

KEEPALIVE_S = 15.0
POLL_S = 0.05
BATCH_LIMIT = 500
WAKE_S = 1.0
"""Longest a waiting client sleeps before it looks whether its connection or the service is closing."""
LOG_KEEP_S = 10.0
"""A feed's log keeps its batches this long after they are read, so that a client that has just read
on its own finds in it the point its cursor has reached."""
READ_KEEP_S = 5.0
"""How long a client's read of the history is kept for other clients that come from the same cursor."""
LOG_MAX_RECORDS = 5000
LOG_MAX_BYTES = 16 * 2**20
"""A feed's log keeps at most this many records and bytes; a client further behind reads on its own."""


@dataclass
class Cursor:
    chunk: int = 0
    event: int = 0
    rdf: int = 0
    frame: int = 0

    @classmethod
    def parse(cls, text: str | None) -> Cursor:
        if not text:
            return cls()
        parts = text.split(".")
        try:
            values = [int(p) for p in parts]
        except ValueError:
            values = []
        if len(values) != 4 or min(values) < 0 or max(values) > ID_MAX:
            raise HTTPException(status_code=422, detail=f"cursor {brief(text)}: expected the id of a stream "
                                                        f"message, four integers 0 … {ID_MAX} joined by '.'")
        return cls(*values)

    def covers(self, other: Cursor) -> bool:
        """Whether everything up to ``other`` has been sent to whoever holds this cursor."""
        return (self.chunk >= other.chunk and self.event >= other.event and self.rdf >= other.rdf
                and self.frame >= other.frame)

    def __str__(self) -> str:
        return f"{self.chunk}.{self.event}.{self.rdf}.{self.frame}"


def _json(data) -> str:
    return json.dumps(data, separators=(",", ":"))


@dataclass
class Record:
    """One message of a run's stream, encoded once: ``kind`` its event type, ``id`` the row id it
    carries (the last one for ``events``), ``items`` an events message's (id, JSON) per event."""

    kind: str
    data: str
    id: int = 0
    items: list[tuple[int, str]] | None = None

    @property
    def size(self) -> int:
        return len(self.data) + 64


_KEY = {"samples": "chunk", "events": "event", "rdf": "rdf", "frame": "frame"}


def _collect(store: Store, run_id: RunId, cur: Cursor):
    # the run first: when it already says "over", the data read next holds everything it produced
    run = store.get_run(run_id)
    chunks = store.new_chunks(run_id, cur.chunk, BATCH_LIMIT)
    events = store.read_events(run_id, cur.event, BATCH_LIMIT)
    rdf = store.read_rdf(run_id, cur.rdf, BATCH_LIMIT)
    frames = store.read_frames(run_id, cur.frame, BATCH_LIMIT)
    return run, chunks, events, rdf, frames


def read_records(store: Store, run_id: RunId, cur: Cursor) -> tuple[list[Record], Cursor, bool]:
    """What the store holds of a run after ``cur``, as encoded records: the run's status first, the
    new rows, and ``end`` when the run is over and nothing is left. Returns (records, the cursor after
    them, whether a read limit was reached so that more is waiting). Runs in a worker thread."""
    run, chunks, events, rdf, frames = _collect(store, run_id, cur)
    after = replace(cur)
    records = [Record("status", _json(jsonable_encoder(run_out(run))))]
    for c in chunks:
        sigma = unpack(c.sigma)
        records.append(Record("samples", _json(
            {"series": c.name, "t": finite_list(unpack(c.t)), "v": finite_list(unpack(c.v)),
             "sigma": None if sigma is None else finite_list(sigma)}), c.id))
        after.chunk = c.id
    if events:
        items = [(e.id, _json(jsonable_encoder(event_out(e)))) for e in events]
        records.append(Record("events", _events_data(j for _, j in items), events[-1].id, items))
        after.event = events[-1].id
    for s in rdf:
        records.append(Record("rdf", _json({"t_s": s.t_s, "r": finite_list(unpack(s.r)),
                                            "g": finite_list(unpack(s.g))}), s.id))
        after.rdf = s.id
    for f in frames:
        records.append(Record("frame", _json({"k": f.k, "t_s": f.t_s}), f.id))
        after.frame = f.id
    full = max(len(chunks), len(events), len(rdf), len(frames)) >= BATCH_LIMIT
    if run.status in FINAL_STATUSES and not full:
        records.append(Record("end", _json({"status": run.status})))
    return records, after, full


def _events_data(items) -> str:
    return '{"items":[' + ",".join(items) + "]}"


@dataclass(eq=False)
class Client:
    """One stream's state: what it has sent (its cursor and the last status), and where it is in
    its run's feed (``feed`` None while it reads on its own; ``next_batch`` the first batch it has not
    sent; ``read_done`` the time, on the event loop's clock, by which everything it sent had been
    read)."""

    cursor: Cursor
    last_status: str | None = None
    feed: RunFeed | None = None
    next_batch: int = 0
    read_done: float = 0.0

    def message(self, rec: Record, stale: bool = False) -> str | None:
        """The SSE text of ``rec`` for this client, or None when it has nothing new for it; advances
        the cursor. ``stale``: ``rec`` comes from a read that began before the client's own last read
        ended, so a status in it may be older than the one the client sent (then it is left out)."""
        cur = self.cursor
        if rec.kind == "status":
            if rec.data == self.last_status or stale:
                return None
            self.last_status = rec.data
            return _frame("status", cur, rec.data)
        if rec.kind == "end":
            return _frame("end", cur, rec.data)
        key = _KEY[rec.kind]
        if rec.id <= getattr(cur, key):
            return None  # this client read it on its own before it joined the feed
        data = rec.data
        if rec.items is not None and rec.items[0][0] <= cur.event:
            data = _events_data(j for i, j in rec.items if i > cur.event)
        setattr(cur, key, rec.id)
        return _frame(rec.kind, cur, data)


def _frame(kind: str, cursor: Cursor, data: str) -> str:
    return f"id: {cursor}\nevent: {kind}\ndata: {data}\n\n"


@dataclass(eq=False)
class Batch:
    """The records of one read of the feed: ``before`` the cursor it read from, ``started`` when the
    read began and ``appended`` when it was added to the log (event loop's clock)."""

    seq: int
    before: Cursor
    started: float
    appended: float
    records: list[Record]
    nbytes: int
    texts: dict = field(default_factory=dict)

    @property
    def final(self) -> bool:
        return self.records[-1].kind == "end"

    def send(self, client: Client) -> tuple[str, bool]:
        """What ``client`` sends of this batch, as one text (empty: nothing), and whether it ends the
        stream; advances the client. Clients in the same place (most: they follow the feed in step)
        share the text, made once. The batch's status is left out when its read began before the
        client's own last read ended (it may be older than the status the client sent), unless the
        batch ends the stream."""
        stale = self.started < client.read_done and not self.final
        client.read_done = max(client.read_done, self.appended)
        key = (str(client.cursor), client.last_status, stale)
        made = self.texts.get(key)
        if made is None:
            probe = Client(replace(client.cursor), client.last_status)
            texts = [probe.message(rec, stale) for rec in self.records]
            made = self.texts[key] = ("".join(t for t in texts if t is not None), probe.cursor,
                                      probe.last_status, self.final)
        text, cursor, client.last_status, ended = made
        client.cursor = replace(cursor)
        return text, ended


@dataclass(eq=False)
class RunFeed:
    """The one reader of a live run: after each commit it reads the run's new rows once and appends
    them, encoded, as a batch to a log its clients follow (batches ``base`` … ``head - 1``)."""

    hub: StreamHub
    store: Store
    run_id: int
    cursor: Cursor
    batches: deque = field(default_factory=deque)
    base: int = 0
    nrecords: int = 0
    nbytes: int = 0
    clients: set = field(default_factory=set)
    done: bool = False
    error: BaseException | None = None
    changed: asyncio.Event = field(default_factory=asyncio.Event)
    task: asyncio.Task | None = None

    @property
    def head(self) -> int:
        return self.base + len(self.batches)

    def _notify(self) -> None:
        changed, self.changed = self.changed, asyncio.Event()
        changed.set()

    def _append(self, batch: Batch) -> None:
        self.batches.append(batch)
        self.nrecords += len(batch.records)
        self.nbytes += batch.nbytes
        # drop what every client has sent once it is older than LOG_KEEP_S (a client that has just
        # read on its own joins at a batch it covers), and whatever exceeds the limits (a client that
        # far behind leaves the feed and reads on its own)
        floor = min((c.next_batch for c in self.clients), default=self.head)
        old = batch.appended - LOG_KEEP_S
        while self.batches and ((self.base < floor and self.batches[0].appended < old)
                                or self.nrecords > LOG_MAX_RECORDS or self.nbytes > LOG_MAX_BYTES):
            gone = self.batches.popleft()
            self.nrecords -= len(gone.records)
            self.nbytes -= gone.nbytes
            self.base += 1

    async def run(self, seen: int, stopping) -> None:
        store, loop = self.store, asyncio.get_running_loop()
        try:
            while self.clients and not stopping.is_set():
                while store.generation == seen and self.clients and not stopping.is_set():
                    await asyncio.sleep(POLL_S)
                if not self.clients or stopping.is_set():
                    break
                seen = store.generation
                before, started = self.cursor, loop.time()
                records, self.cursor, full = await run_in_threadpool(read_records, store, self.run_id,
                                                                     before)
                self._append(Batch(self.head, before, started, loop.time(), records,
                                   sum(r.size for r in records)))
                self._notify()
                if records[-1].kind == "end":
                    break
                if full:
                    seen = -1  # read on at once
        except Exception as exc:  # noqa: BLE001 - handed to the clients, whose streams end with it
            self.error = exc
        finally:
            self.done = True
            self.hub.forget(self)
            self._notify()

    def take(self, client: Client) -> list[Batch] | None:
        """The batches ``client`` has not yet sent, or None when the log no longer holds them."""
        if client.next_batch < self.base:
            return None
        out = [self.batches[i] for i in range(client.next_batch - self.base, len(self.batches))]
        client.next_batch = self.head
        return out

    def place(self, cur: Cursor) -> int | None:
        """The latest batch from which a client holding ``cur`` can follow the log (everything after
        ``cur`` is in it or still to come), or None when the log no longer goes back that far."""
        if cur.covers(self.cursor):
            return self.head
        for batch in reversed(self.batches):
            if cur.covers(batch.before):
                return batch.seq
        return None


@dataclass(eq=False)
class _Read:
    """A read from one cursor that clients share: when it began and ended, the store's generation
    before it."""

    started: float
    seen: int
    ended: float | None = None
    task: asyncio.Task | None = None


class StreamHub:
    """The feeds of the live runs that have clients, one per run (and event loop)."""

    def __init__(self) -> None:
        self.feeds: dict[tuple[int, int], RunFeed] = {}
        self.reads: dict[tuple[int, int, str], _Read] = {}

    async def read(self, store: Store, run_id: int, client: Client) -> tuple[list[Record], bool, int]:
        """A read on the client's own, from its cursor: (records, whether more is waiting, the store's
        generation before the read). Clients that read from the same cursor about the same time (they
        connect together, or page through the history together) share one read: one in progress, or
        one done less than READ_KEEP_S ago, when it began after every status the client has sent
        was read (or the client has sent nothing yet)."""
        loop = asyncio.get_running_loop()
        key = (id(loop), run_id, str(client.cursor))
        shared = self.reads.get(key)
        if shared is None or (client.last_status is not None and shared.started <= client.read_done):
            shared = _Read(loop.time(), store.generation)
            shared.task = loop.create_task(run_in_threadpool(read_records, store, run_id,
                                                             replace(client.cursor)))
            self.reads[key] = shared

            def forget(key=key, shared=shared):
                if self.reads.get(key) is shared:
                    del self.reads[key]

            def done(task, shared=shared):
                shared.ended = loop.time()
                if task.cancelled() or task.exception() is not None:
                    forget()  # the next client tries again
                else:
                    loop.call_later(READ_KEEP_S, forget)

            shared.task.add_done_callback(done)
        records, _, full = await asyncio.shield(shared.task)
        client.read_done = max(client.read_done, shared.ended or loop.time())
        return records, full, shared.seen

    @staticmethod
    def _key(run_id: int) -> tuple[int, int]:
        return id(asyncio.get_running_loop()), run_id

    def feed_of(self, run_id: int) -> RunFeed | None:
        return self.feeds.get(self._key(run_id))

    def join(self, store: Store, run_id: int, client: Client, seen: int, stopping) -> bool:
        """Put ``client``, which has just read on its own everything up to its cursor (with the store
        at generation ``seen`` or later), into the run's feed, starting one if there is none. False
        when the feed's log no longer goes back to the client's cursor: it reads on its own again."""
        key = self._key(run_id)
        feed = self.feeds.get(key)
        if feed is None:
            feed = self.feeds[key] = RunFeed(self, store, run_id, replace(client.cursor))
            feed.clients.add(client)
            feed.task = asyncio.get_running_loop().create_task(feed.run(seen, stopping))
        at = feed.place(client.cursor)
        if at is None:
            return False
        feed.clients.add(client)
        client.feed, client.next_batch = feed, at
        return True

    def leave(self, client: Client) -> None:
        feed, client.feed = client.feed, None
        if feed is not None:
            feed.clients.discard(client)
            if not feed.clients:
                self.forget(feed)

    def forget(self, feed: RunFeed) -> None:
        key = next((k for k, f in self.feeds.items() if f is feed), None)
        if key is not None:
            del self.feeds[key]


def hub_of(app) -> StreamHub:
    hub = getattr(app.state, "stream_hub", None)
    if hub is None:
        hub = app.state.stream_hub = StreamHub()
    return hub


async def follow(request: Request, store: Store, run_id: RunId, cur: Cursor):
    # the server is stopping: end here; the client sees a dropped connection and resumes, by its
    # cursor, with the next server
    stopping = request.app.state.stopping
    hub = hub_of(request.app)
    client = Client(cur)
    waited = 0.0
    try:
        while not stopping.is_set():
            feed = client.feed
            if feed is None:
                # on its own: the history, or what it missed while it was behind the feed
                records, full, seen = await hub.read(store, run_id, client)
                text = "".join(t for t in map(client.message, records) if t is not None)
                if text:
                    yield text
                if records[-1].kind == "end":
                    return
                if not full:
                    hub.join(store, run_id, client, seen, stopping)
                continue
            changed = feed.changed
            batches = feed.take(client)
            if batches is None:
                hub.leave(client)  # fell behind what the log keeps
                continue
            for batch in batches:
                text, ended = batch.send(client)
                if text:
                    waited = 0.0
                    yield text
                if ended:
                    return
            if feed.error is not None:
                raise feed.error
            if feed.done:
                hub.leave(client)  # the service is stopping (or the feed failed); read on its own
                continue
            if batches:
                continue
            try:
                await asyncio.wait_for(changed.wait(), WAKE_S)
            except TimeoutError:
                waited += WAKE_S
                if await request.is_disconnected():
                    return
                if waited >= KEEPALIVE_S:
                    waited = 0.0
                    yield ": keep-alive\n\n"
    finally:
        hub.leave(client)


@router.get("/stream", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "status, samples, events, rdf, frame and end messages"},
                       404: {"description": "unknown run"}})
async def stream(request: Request, run_id: RunId,
                 cursor: str | None = Query(None, description="resume after this message id"),
                 last_event_id: str | None = Header(None, description="resume after this message id")):
    """Server-Sent Events of one run; resume with ``Last-Event-ID`` or ``?cursor=``."""
    store = store_of(request)
    await run_in_threadpool(run_or_404, store, run_id)
    cur = Cursor.parse(last_event_id or cursor)
    return StreamingResponse(follow(request, store, run_id, cur), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
