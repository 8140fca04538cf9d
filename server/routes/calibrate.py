"""Calibration studies (server/calibrate.py) through REST: start one, follow its trials, stop it, resume
it, read its best trial against the target and Optuna's parameter importances, and save that trial's
materials as a named material set.

``POST /api/calibrations`` creates the Optuna study in the service's database at once (the space and
settings checked first, 422 naming what is wrong) and starts ``shakelab calibrate --name NAME --resume``
as its own process, like a sweep (server/routes/sweeps.py): a study runs for hours on its own Dask
cluster. The process's output goes to ``<data dir>/calibrations/<name>/calibrate.log``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi import Path as PathParam
from pydantic import BaseModel, ConfigDict, Field

from server.auth import control
from server.routes.common import child_processes, child_running, store_of
from server.schemas import F_MAX_HZ, F_MIN_HZ

router = APIRouter(prefix="/api", tags=["calibration"])

NAME_PATTERN = r"^[A-Za-z0-9_\-][A-Za-z0-9_.\-]*$"
StudyName = Annotated[str, PathParam(min_length=1, max_length=40, pattern=NAME_PATTERN,
                                     description="the study's name")]
SetName = Annotated[str, PathParam(min_length=1, max_length=64, pattern=NAME_PATTERN,
                                   description="the material set's name")]
PROJECT_DIR = Path(__file__).resolve().parents[2]


class CalibrationRequest(BaseModel):
    """A study to create and start; the fields match ``shakelab calibrate``'s flags."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "name": "contacts", "budget": 40, "stages": 3, "lattice": 30,
        "space": {"parameters": {"k_n": {"low": 1.2e4, "high": 9.6e4, "scale": "log"},
                                 "restitution_cube": {"low": 0.5, "high": 0.99}},
                  "fixed": {"kt_over_kn": 0.004}}}]})

    name: str = Field(min_length=1, max_length=40, pattern=NAME_PATTERN)
    space: dict = Field(description="the search space: {parameters: {FIELD: {low, high, scale} | {choices}}, "
                                    "fixed: {FIELD: value}} of twin.scene.Materials fields")
    budget: int = Field(ge=1, le=10000, description="trials the study should hold")
    stages: int = Field(default=3, ge=1, le=3, description="stages per trial")
    lattice: int = Field(default=30, ge=2, le=200, description="cubes per side of every run")
    realizations: int = Field(default=3, ge=1, le=100, description="runs per Γ_f and stage")
    duration_scale: float = Field(default=3.0, gt=0, le=100, allow_inf_nan=False,
                                  description="a stage's runs go this many times the target's longest time")
    target: str = Field(default="bench", max_length=80, description="bench or store:SWEEP")
    gamma0: float = Field(default=1.68, ge=0, le=12, allow_inf_nan=False, description="Γ₀ of the preparation")
    f0_hz: float = Field(default=125.0, ge=F_MIN_HZ, le=F_MAX_HZ, allow_inf_nan=False,
                         description="frequency of the preparation, Hz")
    prep_s: float = Field(default=5.0, ge=0, le=600, allow_inf_nan=False,
                          description="preparation at Γ₀ before the quench, s (the bench's 5 s by default)")
    f_hz: float = Field(default=78.0, ge=F_MIN_HZ, le=F_MAX_HZ, allow_inf_nan=False,
                        description="shaking frequency after the quench, Hz (the bench's 78 Hz by default)")
    workers: int | None = Field(default=None, ge=1, le=1024, description="LocalCluster worker processes")
    scheduler: str | None = Field(default=None, max_length=200, description="a Dask scheduler, tcp://host:port")


class ResumeRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    budget: int = Field(ge=1, le=10000, description="trials the study should hold when this start ends")
    workers: int | None = Field(default=None, ge=1, le=1024)
    scheduler: str | None = Field(default=None, max_length=200)


class SaveRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    material_set: str = Field(min_length=1, max_length=64, pattern=NAME_PATTERN,
                              description="the name to save the best trial's materials under")
    replace: bool = Field(default=False, description="replace a set of that name")


def _storage(request: Request):
    st = getattr(request.app.state, "optuna_storage", None)
    if st is None:
        from server.calibrate import storage

        st = request.app.state.optuna_storage = storage(request.app.state.settings.resolved_database_url)
    return st


def _study(request: Request, name: str):
    from server.calibrate import CalibrationError, open_study

    try:
        return open_study(_storage(request), name)
    except CalibrationError as exc:
        raise HTTPException(status_code=404, detail=str(exc).removeprefix("--resume ")) from None


def _start(request: Request, name: str, budget: int, workers: int | None, scheduler: str | None) -> dict:
    from server.routes.sweeps import start_cli
    from server.sweep import SweepError, check_scheduler

    try:
        check_scheduler(scheduler)
    except SweepError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    proc, log_path = start_cli(request, "calibrate", name,
                               ["--name", name, "--resume", "--budget", str(budget), "--no-progress"],
                               workers, scheduler)
    if proc is None:
        return {"name": name, "pid": None, "log": None, "running": False}
    return {"name": name, "pid": proc.pid, "log": str(log_path), "running": True}


@router.post("/calibrations", status_code=202, dependencies=[Depends(control)],
             responses={409: {"description": "a study of that name exists"},
                        422: {"description": "the space or a setting is not allowed"}})
def start_calibration(body: CalibrationRequest, request: Request) -> dict:
    """Create the study (space and settings checked) and start it in its own process."""
    from server.calibrate import CalibrationConfig, CalibrationError, open_study, parse_space, resolve_target

    try:
        space = parse_space(body.space)
        config = CalibrationConfig(space=space.to_dict(), stages=body.stages, lattice=body.lattice,
                                   realizations=body.realizations, duration_scale=body.duration_scale,
                                   target=body.target, gamma0=body.gamma0, f0_hz=body.f0_hz,
                                   prep_s=body.prep_s, f_hz=body.f_hz)
        target = resolve_target(store_of(request), config.target)
    except CalibrationError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    try:
        open_study(_storage(request), body.name, config, target)
    except CalibrationError as exc:
        raise HTTPException(status_code=409, detail=str(exc)) from None
    return _start(request, body.name, body.budget, body.workers, body.scheduler)


@router.post("/calibrations/{name}/resume", status_code=202, dependencies=[Depends(control)],
             responses={404: {"description": "unknown study"}, 409: {"description": "running already"}})
def resume_calibration(name: StudyName, body: ResumeRequest, request: Request) -> dict:
    """Continue a stored study in its own process until it holds ``budget`` trials."""
    _study(request, name)
    if child_running(request, "calibrate", name):
        raise HTTPException(status_code=409, detail=f"study {name} is running already; stop it first")
    return _start(request, name, body.budget, body.workers, body.scheduler)


@router.post("/calibrations/{name}/stop", dependencies=[Depends(control)],
             responses={404: {"description": "unknown study"}})
def stop_calibration(name: StudyName, request: Request) -> dict:
    """Stop the study's process (SIGTERM): its sweep checkpoints, the running trial is queued again for
    the next start. Waits up to 90 s for the process to end."""
    from server.calibrate import study_processes

    study = _study(request, name)
    proc = child_processes(request, "calibrate").get(name)
    if proc is not None and proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=90)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
    data_dir = request.app.state.settings.data_dir
    others = [pid for pid in study_processes(data_dir, name) if pid != os.getpid() and _is_calibrate(pid)]
    for pid in others:  # a terminal's shakelab calibrate on this data folder
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + 90
    while others and time.monotonic() < deadline:
        time.sleep(0.2)
        others = [pid for pid in study_processes(data_dir, name) if pid in others]
    return _summary(request, study)


def _is_calibrate(pid: int) -> bool:
    """Whether ``pid`` still runs ``shakelab calibrate``: a guard before a signal goes to a pid read from
    a file name (where /proc is missing, the file's word is taken)."""
    proc = Path("/proc")
    if not proc.is_dir():
        return True
    try:
        return b"calibrate" in (proc / str(pid) / "cmdline").read_bytes()
    except OSError:
        return False


def _summary(request: Request, study) -> dict:
    from server.calibrate import study_processes, study_summary

    out = study_summary(study)
    out["running_here"] = child_running(request, "calibrate", study.study_name)
    out["processes"] = study_processes(request.app.state.settings.data_dir, study.study_name)
    return out


@router.get("/calibrations")
def list_calibrations(request: Request) -> dict:
    """Every calibration study in the store, with its trials counted by state and its best loss."""
    from server.calibrate import study_names

    items = []
    for name in study_names(_storage(request)):
        s = _summary(request, _study(request, name))
        items.append({k: s[k] for k in ("name", "config", "counts", "done", "running_here")}
                     | {"best_value": s["best"]["value"] if s["best"] else None})
    return {"items": items}


@router.get("/calibrations/{name}", responses={404: {"description": "unknown study"}})
def get_calibration(name: StudyName, request: Request) -> dict:
    """The study's settings, stages, target, trial counts and best trial."""
    return _summary(request, _study(request, name))


@router.get("/calibrations/{name}/trials", responses={404: {"description": "unknown study"}})
def get_trials(name: StudyName, request: Request) -> dict:
    """Every trial: parameters, state, stage reached, loss, failure reason, each stage's terms."""
    from server.calibrate import trial_row

    return {"items": [trial_row(t) for t in _study(request, name).get_trials(deepcopy=False)]}


@router.get("/calibrations/{name}/best", responses={404: {"description": "unknown study"}})
def get_best(name: StudyName, request: Request) -> dict:
    """The best completed trial with its τ_1, τ_6, τ_m against the target's, and Optuna's parameter
    importances (null before two trials are complete)."""
    from server.calibrate import best_trial, importances

    study = _study(request, name)
    return {"best": best_trial(study), "target": study.user_attrs.get("shakelab_target"),
            "importances": importances(study)}


@router.post("/calibrations/{name}/save-as", dependencies=[Depends(control)],
             responses={404: {"description": "unknown study"},
                        409: {"description": "no completed trial yet, or the set exists"}})
def save_as(name: StudyName, body: SaveRequest, request: Request) -> dict:
    """Save the best trial's materials as the named material set (``shakelab sweep --material-set``)."""
    from server.calibrate import CalibrationError, save_best

    study = _study(request, name)
    try:
        return save_best(study, request.app.state.engine, body.material_set, replace=body.replace)
    except CalibrationError as exc:
        raise HTTPException(status_code=409, detail=str(exc)) from None


@router.get("/material-sets")
def list_material_sets(request: Request) -> dict:
    """The named material sets: twin.scene.Materials overrides and where each came from."""
    from server.calibrate import material_sets

    return {"items": material_sets(request.app.state.engine)}


@router.get("/material-sets/{set_name}", responses={404: {"description": "unknown material set"}})
def get_material_set(set_name: SetName, request: Request) -> dict:
    """One named set's overrides (the ``materials`` of a run or sweep request)."""
    from server.calibrate import CalibrationError, material_set

    try:
        return {"name": set_name, "materials": material_set(request.app.state.engine, set_name)}
    except CalibrationError as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None
