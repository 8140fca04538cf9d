"""The live stream of a run (Server-Sent Events): new samples, events, g(r) and frames as they are
stored, resumable from a cursor so that a client that reconnects misses nothing and gets nothing twice.

The cursor (the ``id:`` of every message) is ``"<chunk>.<event>.<rdf>.<frame>"``: the last series
chunk, event, g(r) snapshot and frame reference sent. The stream reads only what the store has
committed, so what it sends is what ``GET /series`` would return.
"""

from __future__ import annotations

import asyncio
import json
from dataclasses import dataclass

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

    def __str__(self) -> str:
        return f"{self.chunk}.{self.event}.{self.rdf}.{self.frame}"


def _message(kind: str, cursor: Cursor, data) -> str:
    return f"id: {cursor}\nevent: {kind}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"


def _collect(store: Store, run_id: RunId, cur: Cursor):
    # the run first: when it already says "over", the data read next holds everything it produced
    run = store.get_run(run_id)
    chunks = store.new_chunks(run_id, cur.chunk, BATCH_LIMIT)
    events = store.read_events(run_id, cur.event, BATCH_LIMIT)
    rdf = store.read_rdf(run_id, cur.rdf, BATCH_LIMIT)
    frames = store.read_frames(run_id, cur.frame, BATCH_LIMIT)
    return run, chunks, events, rdf, frames


async def follow(request: Request, store: Store, run_id: RunId, cur: Cursor):
    last_status = None
    # the server is stopping: end here; the client sees a dropped connection and resumes, by its
    # cursor, with the next server
    stopping = request.app.state.stopping
    while not stopping.is_set():
        seen = store.generation
        run, chunks, events, rdf, frames = await run_in_threadpool(_collect, store, run_id, cur)
        status = jsonable_encoder(run_out(run))
        if status != last_status:
            last_status = status
            yield _message("status", cur, status)
        for c in chunks:
            cur.chunk = c.id
            sigma = unpack(c.sigma)
            yield _message("samples", cur, {"series": c.name, "t": finite_list(unpack(c.t)),
                                            "v": finite_list(unpack(c.v)),
                                            "sigma": None if sigma is None else finite_list(sigma)})
        if events:
            cur.event = events[-1].id
            yield _message("events", cur, {"items": [event_out(e) for e in events]})
        for s in rdf:
            cur.rdf = s.id
            yield _message("rdf", cur, {"t_s": s.t_s, "r": finite_list(unpack(s.r)),
                                        "g": finite_list(unpack(s.g))})
        for f in frames:
            cur.frame = f.id
            yield _message("frame", cur, {"k": f.k, "t_s": f.t_s})
        full = max(len(chunks), len(events), len(rdf), len(frames)) >= BATCH_LIMIT
        if run.status in FINAL_STATUSES and not full:
            yield _message("end", cur, {"status": run.status})
            return
        if full:
            continue
        waited = 0.0
        while store.generation == seen:
            if await request.is_disconnected() or stopping.is_set():
                return
            await asyncio.sleep(POLL_S)
            waited += POLL_S
            if waited >= KEEPALIVE_S:
                waited = 0.0
                yield ": keep-alive\n\n"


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
