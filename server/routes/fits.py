"""Fits over many runs: the melting time τ_m(Γ_f) (or τ_{N_c}) as a censored power law."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, Query, Request

from server.routes.common import store_of
from server.schemas import SWEEP_NAME_PATTERN

router = APIRouter(prefix="/api/fits", tags=["fits"])

# a run counts once it is over; one that ended without melting is a lower bound (right-censored)
FINISHED = ("completed", "aborted", "interrupted")


def melting_points(store, *, kind=None, model=None, lattice=None, n_c=None, run_ids=None) -> list[dict]:
    """One point per finished run (of ``run_ids``, when given): ``tau_s`` and whether it is a lower bound.

    τ_m comes from the run (the twin's detector or the operator's "melted" mark). τ_{N_c=k} is the
    time of the k-th escape event; a run with fewer escapes is censored at the last time it covered.
    """
    runs, _ = store.list_runs(kind=kind, model=model, lattice=lattice, limit=None)
    points = []
    for run in runs:
        if run_ids is not None and run.id not in run_ids:
            continue
        if run.status not in FINISHED and run.tau_m_s is None:
            continue
        if n_c is None:
            if run.tau_m_s is not None:
                points.append(_point(run, run.tau_m_s, False))
            elif run.tau_m_lower_s is not None:
                points.append(_point(run, run.tau_m_lower_s, True))
            continue
        escapes = sorted(e.t_s for e in store.read_events(run.id) if e.kind == "cube_escaped"
                         and e.t_s is not None)
        if len(escapes) >= n_c:
            points.append(_point(run, escapes[n_c - 1], False))
        else:
            covered = (run.progress or {}).get("t_s") or run.tau_m_lower_s or run.duration
            points.append(_point(run, float(covered), True))
    return points


def _point(run, tau_s: float, censored: bool) -> dict:
    return {"run_id": run.id, "gamma_f": run.gamma_f, "tau_s": float(tau_s), "censored": censored}


@router.get("/melting-time", responses={422: {"description": "the data cannot identify the fit"},
                                        503: {"description": "the fitting module is not installed"}})
def melting_time(request: Request, kind: Literal["bench", "twin", "paired"] | None = None,
                 model: Literal["spherocube", "wireframe"] | None = None,
                 lattice: int | None = Query(None, ge=1, le=1000),
                 n_c: int | None = Query(None, ge=1, le=10000,
                                         description="absent: τ_m; k: time of the k-th escape"),
                 sweep: str | None = Query(None, min_length=1, max_length=64, pattern=SWEEP_NAME_PATTERN,
                                           description="only the runs of this sweep (one set of materials)")
                 ) -> dict:
    """τ = A (Γ_f − Γ_c)^(−ν) by censored maximum likelihood over the selected runs."""
    store = store_of(request)
    run_ids = None
    if sweep is not None:
        from server.sweep import sweep_names, sweep_runs

        run_ids = {run.id for run, _ in sweep_runs(store, sweep)}
        if not run_ids:
            known = ", ".join(sweep_names(store)) or "none"
            raise HTTPException(status_code=422, detail=f"sweep: no sweep named {sweep!r}; known: {known}")
    points = melting_points(store, kind=kind, model=model, lattice=lattice, n_c=n_c, run_ids=run_ids)
    try:
        from twin.fits import FitError, fit_melting_time
    except ImportError as exc:
        raise HTTPException(status_code=503, detail=f"the fit is not available: {exc}") from None
    if not points:
        raise HTTPException(status_code=422, detail="no finished runs match the selection; "
                                                    "run quenches at several Γ_f above Γ_c first")
    try:
        result = fit_melting_time([p["gamma_f"] for p in points], [p["tau_s"] for p in points],
                                  [p["censored"] for p in points]).to_dict()
    except FitError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    result["points"] = points
    selection = {"kind": kind, "model": model, "lattice": lattice, "n_c": n_c, "sweep": sweep}
    store.save_fit(selection, result)
    return result
