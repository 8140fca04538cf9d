"""Helpers the route modules share: the store and run manager of the app, 404 for unknown runs."""

from __future__ import annotations

import math
from typing import Annotated

from fastapi import HTTPException, Path, Query, Request

from server.store import Store

ID_MAX = 2**31 - 1  # ids and cursors beyond a 32-bit INTEGER (PostgreSQL's) are refused with 422
RunId = Annotated[int, Path(ge=1, le=ID_MAX, description="run id")]
Since = Annotated[int, Query(ge=0, le=ID_MAX, description="cursor of the previous reply (0: from the start)")]


def store_of(request: Request) -> Store:
    return request.app.state.store


def runner_of(request: Request):
    return request.app.state.runner


def child_processes(request: Request, kind: str) -> dict:
    """The processes of ``kind`` ("sweep", "calibrate") this service started, by name."""
    table = getattr(request.app.state, f"{kind}_processes", None)
    if table is None:
        table = {}
        setattr(request.app.state, f"{kind}_processes", table)
    return table


def child_running(request: Request, kind: str, name: str) -> bool:
    """Whether the process of ``kind`` named ``name`` that this service started is still running."""
    proc = child_processes(request, kind).get(name)
    return proc is not None and proc.poll() is None


def run_or_404(store: Store, run_id: int):
    run = store.get_run(run_id)
    if run is None:
        raise HTTPException(status_code=404, detail=f"no run with id {run_id}")
    return run


def finite_list(values) -> list:
    """A float array as a JSON-safe list: NaN and ±inf become null (JSON has no NaN)."""
    out = values.tolist()
    if len(out) and not all(map(math.isfinite, out)):
        out = [x if math.isfinite(x) else None for x in out]
    return out
