"""The bench: instrument identities and connection state."""

from __future__ import annotations

from fastapi import APIRouter, Request

from server.routes.common import runner_of

router = APIRouter(prefix="/api/bench", tags=["bench"])


@router.get("")
def bench(request: Request) -> dict:
    """``{kind, connected, busy_run_id, identities, error}``: ``connected`` is whether the bench
    could be opened (or is in use by ``busy_run_id``), ``identities`` its instruments' ids."""
    return runner_of(request).bench_status()
