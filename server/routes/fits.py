"""Fits over many runs: the melting time τ_m(Γ_f) (or τ_{N_c}) as a censored power law."""

from __future__ import annotations

import math
from typing import Literal

from fastapi import APIRouter, HTTPException, Query, Request

from server.routes.common import store_of
from server.schemas import SWEEP_NAME_PATTERN

router = APIRouter(prefix="/api/fits", tags=["fits"])

# a run counts once it is over; one that ended without melting is a lower bound (right-censored)
FINISHED = ("completed", "aborted", "interrupted")


def melting_points(store, *, kind=None, model=None, lattice=None, n_c=None, run_ids=None,
                   source="lab", left_out: list | None = None) -> list[dict]:
    """One point per finished run (of ``run_ids``, when given): ``tau_s`` and whether it is a lower bound.
    ``source``: "lab" the lab's own runs, "reference" the reference twin runs imported into the store
    (server.reference_import), "all" both.

    τ_m comes from the run (the twin's detector or the operator's "melted" mark). τ_{N_c=k} is the
    time of the k-th escape event (withdrawn marks do not count; on a run whose video was analysed,
    only the video's escapes count, the operator's marks being their cross-check); a run with fewer
    escapes is censored
    at the last time it covered. A run with no point — not over, failed, or one that never got past its
    quench (it says nothing about τ_m) — is added to ``left_out``, when given, as ``{run_id, gamma_f,
    why}``.
    """
    from server.reference_import import reference_of

    runs, _ = store.list_runs(kind=kind, model=model, lattice=lattice, limit=None)
    points = []
    for run in runs:
        if run_ids is not None and run.id not in run_ids:
            continue
        if source != "all" and (reference_of(run) is not None) != (source == "reference"):
            continue
        why = _add_point(store, run, n_c, points)
        if why is not None and left_out is not None:
            left_out.append({"run_id": run.id, "gamma_f": run.gamma_f, "why": why})
    return points


def _add_point(store, run, n_c, points) -> str | None:
    """Add the point of ``run`` to ``points``; or say why it has none."""
    if run.status not in FINISHED and run.tau_m_s is None:
        return f"{run.status}, with no τ_m" + ("" if run.status == "failed" else " yet")
    if n_c is None:
        if run.tau_m_s is not None:
            if not (math.isfinite(run.tau_m_s) and run.tau_m_s > 0):
                return f"its τ_m ({run.tau_m_s:g} s) is not a time after the quench"
            points.append(_point(run, run.tau_m_s, False))
        elif run.tau_m_lower_s is not None and run.tau_m_lower_s > 0:
            points.append(_point(run, run.tau_m_lower_s, True))
        else:
            return NEVER_QUENCHED
        return None
    from server.marks import standing_events

    escaped = [e for e in standing_events(store.read_events(run.id))
               if e.kind == "cube_escaped" and e.t_s is not None]
    # a bench run with a camera has the video's escapes and the operator's marks of the same cubes:
    # the video's are the measurement, the marks its cross-check; counting both would count twice
    video = [e for e in escaped if e.source == "video"]
    escapes = sorted(e.t_s for e in (video or escaped))
    if len(escapes) >= n_c:
        points.append(_point(run, escapes[n_c - 1], False))
        return None
    covered = (run.progress or {}).get("t_s")
    if covered is None:
        covered = run.tau_m_lower_s if run.tau_m_lower_s is not None else (
            run.duration if run.status == "completed" else None)
    if covered is None or not covered > 0:
        return NEVER_QUENCHED
    points.append(_point(run, float(covered), True))
    return None


NEVER_QUENCHED = "it never got past its quench: it covered no time after it, so it says nothing about τ_m"


def _said(left_out: list[dict], most: int = 5) -> str:
    """The runs left out, in brief, for a 422 that says why nothing could be fitted."""
    if not left_out:
        return ""
    shown = "; ".join(f"run {x['run_id']}: {x['why']}" for x in left_out[:most])
    more = f"; and {len(left_out) - most} more" if len(left_out) > most else ""
    return f" (left out: {shown}{more})"


def _point(run, tau_s: float, censored: bool) -> dict:
    return {"run_id": run.id, "gamma_f": run.gamma_f, "tau_s": float(tau_s), "censored": censored,
            "role": run.role}


@router.get("/melting-time", responses={422: {"description": "the data cannot identify the fit"},
                                        503: {"description": "the fitting module is not installed"}})
def melting_time(request: Request, kind: Literal["bench", "twin", "paired"] | None = None,
                 model: Literal["spherocube", "wireframe"] | None = None,
                 lattice: int | None = Query(None, ge=1, le=1000),
                 n_c: int | None = Query(None, ge=1, le=10000,
                                         description="absent: τ_m; k: time of the k-th escape"),
                 sweep: str | None = Query(None, min_length=1, max_length=64, pattern=SWEEP_NAME_PATTERN,
                                           description="only the runs of this sweep (one set of materials)"),
                 source: Literal["lab", "reference", "all"] = Query(
                     "lab", description="the lab's own runs, the reference twin runs imported into the store "
                                        "(shakelab reference import), or both")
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
    left_out: list[dict] = []
    points = melting_points(store, kind=kind, model=model, lattice=lattice, n_c=n_c, run_ids=run_ids,
                            source=source, left_out=left_out)
    try:
        from twin.fits import FitError, fit_melting_time
    except ImportError as exc:
        raise HTTPException(status_code=503, detail=f"the fit is not available: {exc}") from None
    if not points:
        raise HTTPException(status_code=422, detail="no finished runs match the selection; run quenches "
                                                    f"at several Γ_f above Γ_c first{_said(left_out)}")
    try:
        result = fit_melting_time([p["gamma_f"] for p in points], [p["tau_s"] for p in points],
                                  [p["censored"] for p in points]).to_dict()
    except FitError as exc:
        raise HTTPException(status_code=422, detail=f"{exc}{_said(left_out)}") from None
    result["points"] = points
    result["left_out"] = left_out
    selection = {"kind": kind, "model": model, "lattice": lattice, "n_c": n_c, "sweep": sweep,
                 "source": source}
    store.save_fit(selection, result)
    return result
