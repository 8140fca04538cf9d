"""The reference twin runs shipped with the package (twin/reference_runs.sqlite, :mod:`twin.reference`):
their pools and each pool's melting points, read from the dataset file, so that a service with no
runs of its own can show them beside the lab's (the melting-time page's "reference twin runs")."""

from __future__ import annotations

from functools import lru_cache

from fastapi import APIRouter, HTTPException, Query

router = APIRouter(prefix="/api/reference", tags=["reference"])


def _dataset():
    from twin import reference

    if not reference.DATASET.is_file():
        raise HTTPException(status_code=503,
                            detail=f"the reference-run dataset is missing ({reference.DATASET})")
    return reference


@router.get("")
def pools() -> dict:
    """The dataset's pools (the runs fitted as one curve: one setting's sweeps), with each pool's
    setting in the lab's names and its number of runs."""
    reference = _dataset()
    out = []
    for name, n in reference.pools().items():
        labels = sorted({r.setting.label for r in reference.load(name)})
        out.append({"name": name, "runs": n, "setting": "; ".join(labels)})
    total = len(reference.load())
    return {"pools": out, "runs": total, "dataset": reference.DATASET.name}


@router.get("/points", responses={404: {"description": "no such pool"}})
def points(pool: str = Query(..., min_length=1, max_length=64, description="a pool of GET /api/reference"),
           n_c: int | None = Query(None, ge=1, le=10000,
                                   description="absent: τ_m; k: time of the k-th escape")) -> dict:
    """One point per run of ``pool``: τ_m (or τ_{N_c=k}) in s and whether it is a lower bound (the run
    ended, or was watched to there, first), and the censored fit of τ = A (Γ_f − Γ_c)^(−ν) over them
    (``fit``: as GET /api/fits/melting-time gives it; null with ``why`` where the points cannot
    identify it). Runs whose τ_{N_c=k} the dataset does not know are left out."""
    _dataset()
    try:
        return _pool_points(pool, n_c)
    except KeyError as exc:
        raise HTTPException(status_code=404, detail=str(exc.args[0])) from None


@lru_cache(maxsize=64)
def _pool_points(pool: str, n_c: int | None) -> dict:
    """The points and fit of a pool (the dataset does not change while the service runs)."""
    from twin import reference
    from twin.fits import FitError, fit_melting_time

    runs = reference.load(pool)
    pts = []
    for r in runs:
        if n_c is None:
            if not r.counted:
                continue
            tau, cens = (r.tau_m_s, False) if r.melted else (r.tau_m_bound_s, True)
        else:
            known = r.tau_nc(n_c)
            if known is None:
                continue
            tau, cens = known
        pts.append({"reference_id": r.id, "gamma_f": r.gamma_f, "tau_s": float(tau), "censored": cens,
                    "seed": r.seed, "setting": r.setting.label})
    fit, why = None, None
    try:
        fit = fit_melting_time([p["gamma_f"] for p in pts], [p["tau_s"] for p in pts],
                               [p["censored"] for p in pts]).to_dict()
    except FitError as exc:
        why = str(exc)
    labels = sorted({r.setting.label for r in runs})
    return {"pool": pool, "setting": "; ".join(labels), "n_c": n_c, "points": pts, "fit": fit, "why": why}
