"""The data of a run: series (incremental, by cursor), events, g(r) snapshots, frames."""

from __future__ import annotations

import json

from fastapi import APIRouter, Depends, HTTPException, Path, Request
from fastapi.responses import Response

from server.auth import control
from server.routes.common import ID_MAX, RunId, Since, finite_list, run_or_404, runner_of, store_of
from server.schemas import (
    EventList,
    EventOut,
    EventRequest,
    FrameList,
    FrameOut,
    RdfList,
    SeriesOut,
    WithdrawRequest,
    event_out,
)
from server.store import unpack

router = APIRouter(prefix="/api/runs/{run_id}", tags=["data"])

NOT_FOUND = {404: {"description": "unknown run"}}

SERIES = ("gamma", "phi_s", "n_c", "gamma_flags")
"""The series the service records (a run may not have all: a bench run has no Φ_s)."""


@router.get("/series/{name}", response_model=SeriesOut,
            responses={404: {"description": "unknown run, or a series name the service does not know"}})
def series(request: Request, run_id: RunId,
           name: str = Path(pattern=r"^[a-z][a-z0-9_]{0,31}$",
                            description="gamma, phi_s, n_c, gamma_flags, or another series the run records"),
           since: Since = 0):
    """Samples of one series newer than ``since``; ``cursor`` is what the next call passes. A series the
    service records but this run has no samples of (yet) is empty; any other name is a 404 naming the
    known ones."""
    store = store_of(request)
    run_or_404(store, run_id)
    if name not in SERIES:
        recorded = store.series_names(run_id)
        if name not in recorded:
            known = [*SERIES, *sorted(set(recorded) - set(SERIES))]
            raise HTTPException(status_code=404, detail=f"run {run_id} has no series {name!r}; known: "
                                                        f"{', '.join(known)}")
    sl = store.read_series(run_id, name, since)
    body = {"name": name, "t": finite_list(sl.t), "v": finite_list(sl.v),
            "sigma": None if sl.sigma is None else finite_list(sl.sigma), "cursor": sl.cursor}
    # built by hand: validating a million floats through the response model costs seconds
    return Response(json.dumps(body, separators=(",", ":")), media_type="application/json")


@router.get("/events", response_model=EventList, responses=NOT_FOUND)
def events(request: Request, run_id: RunId, since: Since = 0):
    store = store_of(request)
    run_or_404(store, run_id)
    items = store.read_events(run_id, since)
    return {"items": [event_out(e) for e in items], "cursor": items[-1].id if items else since}


@router.post("/events", response_model=EventOut, status_code=201, dependencies=[Depends(control)],
             responses=NOT_FOUND)
def mark(request: Request, run_id: RunId, body: EventRequest):
    """An operator's mark: "cube_escaped", "melted" or a note, at ``t_s`` (s from the quench), which must
    lie within the time the run covered (a "melted" mark: after the quench)."""
    from server.marks import MarkRefused
    from server.marks import mark as take_mark

    store = store_of(request)
    run = run_or_404(store, run_id)
    try:
        return event_out(take_mark(store, runner_of(request), run, body.kind, body.t_s, body.text))
    except MarkRefused as exc:
        raise refused(exc) from None


@router.post("/events/{seq}/withdraw", response_model=EventOut, status_code=201,
             dependencies=[Depends(control)],
             responses={404: {"description": "unknown run, or no such event of the run"},
                        409: {"description": "the event is not an operator's mark, or is withdrawn already"}})
def withdraw(request: Request, run_id: RunId, seq: int = Path(ge=1, le=ID_MAX, description="the mark's seq"),
             body: WithdrawRequest | None = None):
    """Withdraw an operator's mark: it stays in the events, a ``withdrawn`` event (the reply) records
    that it no longer counts, and what it set is undone (an escape counted, τ_m)."""
    from server.marks import MarkRefused
    from server.marks import withdraw as take_back

    store = store_of(request)
    run = run_or_404(store, run_id)
    try:
        return event_out(take_back(store, runner_of(request), run, seq, body.reason if body else ""))
    except MarkRefused as exc:
        raise refused(exc) from None


def refused(exc) -> HTTPException:
    """The HTTP error of a :class:`server.marks.MarkRefused`: a 422 names its field."""
    detail = f"{exc.field}: {exc}" if exc.status == 422 and exc.field else str(exc)
    return HTTPException(status_code=exc.status, detail=detail)


@router.get("/rdf", response_model=RdfList, responses=NOT_FOUND)
def rdf(request: Request, run_id: RunId):
    """g(r; t) snapshots, r in m."""
    store = store_of(request)
    run_or_404(store, run_id)
    return {"items": [{"t_s": s.t_s, "r": finite_list(unpack(s.r)), "g": finite_list(unpack(s.g))}
                      for s in store.read_rdf(run_id)]}


@router.get("/frames", response_model=FrameList, responses=NOT_FOUND)
def frames(request: Request, run_id: RunId):
    store = store_of(request)
    run_or_404(store, run_id)
    return {"items": [{"k": f.k, "t_s": f.t_s} for f in store.read_frames(run_id)]}


@router.get("/frames/{k}", response_model=FrameOut,
            responses={404: {"description": "unknown run or frame"}})
def frame(request: Request, run_id: RunId, k: int = Path(ge=0, le=ID_MAX)):
    """Frame ``k`` of a twin run: cube centres (m), rotation about the vertical (rad) and state."""
    store = store_of(request)
    run_or_404(store, run_id)
    ref = store.get_frame(run_id, k)
    if ref is None:
        raise HTTPException(status_code=404, detail=f"run {run_id} has no frame {k}")
    from server.frames import frame_view

    return frame_view(ref)
