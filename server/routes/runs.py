"""Runs: start a quench, list and read runs, abort one."""

from __future__ import annotations

import asyncio
from typing import Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from server.auth import control
from server.errors import BusyReply
from server.routes.common import ID_MAX, RunId, run_or_404, runner_of, store_of
from server.schemas import TWIN_GAMMA_MAX, ConfirmRequest, RunList, RunOut, RunRequest, run_out

router = APIRouter(prefix="/api/runs", tags=["runs"])

Kind = Literal["bench", "twin", "paired"]
Status = Literal["queued", "running", "completed", "failed", "aborted", "interrupted"]


@router.post("", status_code=201, response_model=RunOut, dependencies=[Depends(control)],
             responses={409: {"model": BusyReply, "description": "a bench run is active; `run_id` names it"},
                        422: {"description": "a parameter is not allowed"}})
def start_run(body: RunRequest, request: Request):
    """Start a bench, twin or paired quench. For ``paired`` the reply is the bench run, whose
    ``linked_run_id`` is the twin run. A twin's materials: the named ``material_set``'s fields, with
    ``materials`` overriding them."""
    from server.runner import BenchBusy
    from server.sweep import SweepError, resolve_materials

    try:
        materials = resolve_materials(request.app.state.engine, body.materials, body.material_set)
    except SweepError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    try:
        run = runner_of(request).start(body, materials)
    except BenchBusy as busy:
        return JSONResponse(status_code=409, content={"detail": str(busy), "run_id": busy.run_id})
    return run_out(run)


@router.get("", response_model=RunList)
def list_runs(request: Request, kind: Kind | None = None, status: Status | None = None,
              gamma_f_min: float | None = Query(None, ge=0.0, le=TWIN_GAMMA_MAX),
              gamma_f_max: float | None = Query(None, ge=0.0, le=TWIN_GAMMA_MAX),
              limit: int = Query(50, ge=1, le=500),
              offset: int = Query(0, ge=0, le=ID_MAX, description="runs to skip, 0 … 2³¹−1")):
    """Runs, newest first, filtered by kind, status and a Γ_f range."""
    runs, total = store_of(request).list_runs(kind=kind, status=status, gamma_f_min=gamma_f_min,
                                              gamma_f_max=gamma_f_max, limit=limit, offset=offset)
    return {"items": [run_out(r) for r in runs], "total": total}


@router.get("/{run_id}", response_model=RunOut, responses={404: {"description": "unknown run"}})
def get_run(run_id: RunId, request: Request):
    return run_out(run_or_404(store_of(request), run_id))


ACTIVE = ("queued", "running")
WAIT_MAX_S = 60.0
WAIT_POLL_S = 0.2


@router.get("/{run_id}/wait", response_model=RunOut, responses={404: {"description": "unknown run"}})
async def wait_for_end(run_id: RunId, request: Request,
                       timeout_s: float = Query(30.0, gt=0.0, le=WAIT_MAX_S,
                                                description=f"the longest wait, s (≤ {WAIT_MAX_S:g})")):
    """Long-poll: the run once it is over (its status no longer ``queued`` or ``running``), or as it is
    after ``timeout_s``; ask again while ``status`` is active. A run already over answers at once."""
    store = store_of(request)
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    seen = None
    while True:
        if seen != store.generation:  # something was committed: read the run again
            seen = store.generation
            run = await run_in_threadpool(run_or_404, store, run_id)
            if run.status not in ACTIVE:
                return run_out(run)
        if loop.time() >= deadline or await request.is_disconnected():
            return run_out(run)
        await asyncio.sleep(min(WAIT_POLL_S, max(0.0, deadline - loop.time())))


@router.post("/{run_id}/abort", response_model=RunOut, dependencies=[Depends(control)],
             responses={404: {"description": "unknown run"}})
def abort_run(run_id: RunId, request: Request):
    """Stop a run cleanly: the bench is left safe, the data kept, the status becomes ``aborted``.
    A run that is already over is returned unchanged."""
    store = store_of(request)
    run_or_404(store, run_id)
    runner_of(request).abort(run_id)
    return run_out(run_or_404(store, run_id))


@router.post("/{run_id}/confirm", response_model=RunOut, dependencies=[Depends(control)],
             responses={404: {"description": "unknown run"},
                        409: {"description": "the run is not waiting for the operator"}})
def confirm(run_id: RunId, request: Request, body: ConfirmRequest | None = None):
    """Answer the question a bench run with manual generators waits on (``progress.awaiting_operator``,
    event ``operator_asked``): the operator has set the generator as asked (``ok``) or refuses."""
    from server.runner import NothingToConfirm

    store = store_of(request)
    run_or_404(store, run_id)
    try:
        runner_of(request).answer_operator(run_id, True if body is None else body.ok)
    except NothingToConfirm as exc:
        return JSONResponse(status_code=409, content={"detail": str(exc)})
    return run_out(run_or_404(store, run_id))
