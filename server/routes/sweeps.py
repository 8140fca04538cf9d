"""Sweeps: start a Γ_f sweep of twin runs (server.sweep) from the REST API, follow it, stop it, resume it,
and gather its runs from another data folder.

``POST /api/sweeps`` plans the sweep in the service's store at once (its runs appear ``queued``, the
reply lists their ids) and starts ``shakelab sweep --resume NAME`` as a separate process on the same
database: a sweep outlives requests and needs its own Dask cluster, which does not belong inside the
web server's process. The process's output goes to ``<data dir>/sweeps/<name>/sweep.log``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi import Path as PathParam
from pydantic import BaseModel, ConfigDict, Field

from server.auth import control
from server.routes.common import child_processes, child_running, store_of
from server.schemas import (
    DURATION_MAX_S,
    ESCAPES_STOP_MAX,
    F_MAX_HZ,
    F_MIN_HZ,
    LATTICE_MAX,
    LATTICE_MIN,
    MARGIN_DEFAULT,
    MARGIN_MAX,
    SWEEP_NAME_PATTERN,
    TWIN_GAMMA_MAX,
)

router = APIRouter(prefix="/api/sweeps", tags=["sweeps"])

PROJECT_DIR = Path(__file__).resolve().parents[2]
"""Where the sweep processes start, and what a relative import source is taken from."""

SweepName = Annotated[str, PathParam(min_length=1, max_length=64, pattern=SWEEP_NAME_PATTERN,
                                     description="the sweep's name")]


class SweepRequest(BaseModel):
    """A sweep to start; the fields match ``shakelab sweep``'s flags."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"gamma_f": "3.6:4.4:0.4", "realizations": 2, "lattice": 6, "duration": 1.0}]})

    gamma_f: str | list[float] = Field(description="start:stop:step (stop included), a,b,c, or a list; "
                                                   f"0 < Γ_f ≤ {TWIN_GAMMA_MAX:g}")
    realizations: int = Field(default=5, ge=1, le=100, description="runs per Γ_f")
    lattice: int = Field(default=16, ge=LATTICE_MIN, le=LATTICE_MAX, description="cubes per side")
    model: str = Field(default="spherocube", description="spherocube or wireframe")
    preset: str = Field(default="standard", description="the twin's accuracy preset")
    duration: float = Field(default=220.0, gt=0.0, le=DURATION_MAX_S, allow_inf_nan=False,
                            description="simulated time after the quench, s")
    f_hz: float = Field(default=60.0, ge=F_MIN_HZ, le=F_MAX_HZ, allow_inf_nan=False,
                        description="shaking frequency, Hz")
    seed: int = Field(default=0, ge=0, le=2**31 - 1, description="base seed of the realizations")
    materials: dict[str, bool | float] = Field(
        default_factory=dict, description="overrides of twin.scene.Materials fields, e.g. "
                                          '{"shared_contacts": true, "friction_wall": 0.3}')
    material_set: str | None = Field(default=None, min_length=1, max_length=64, pattern=SWEEP_NAME_PATTERN,
                                     description="start from this named material set (GET "
                                                 "/api/material-sets); ``materials`` override its fields")
    stop_when_melted: bool = Field(default=False, description="end each run once its τ_m is confirmed "
                                                               "instead of running the whole duration")
    after_melted_s: float = Field(default=0.0, ge=0.0, allow_inf_nan=False,
                                  description="with stop_when_melted: go on this long after τ_m's "
                                              "confirmation, s, to see the liquid settle")
    stop_after_escapes: int = Field(default=0, ge=0, le=ESCAPES_STOP_MAX,
                                    description="end each run at its k-th escape (0: never), when only the "
                                                "first escapes are wanted")
    margin: float = Field(default=MARGIN_DEFAULT, ge=0.0, le=MARGIN_MAX, allow_inf_nan=False,
                          description="λ / d, the box's slack: the box is N d + λ wide")
    name: str | None = Field(default=None, min_length=1, max_length=64, pattern=SWEEP_NAME_PATTERN)
    workers: int | None = Field(default=None, ge=1, le=1024,
                                description="LocalCluster worker processes (default: one per core)")
    scheduler: str | None = Field(default=None, max_length=200,
                                  description="an existing Dask scheduler, tcp://host:port")


def _held_by(request: Request, name: str, runs: list[dict]) -> list[int | None]:
    """The processes that run sweep ``name``'s ``runs`` now, this service's or not (``shakelab sweep``
    from a terminal, or one a previous start of the service left running): their pids, None for one
    that did not record its pid."""
    from server.sweep import SKIPPED_STATUSES, run_holders

    ids = [r["run_id"] for r in runs if r["status"] not in SKIPPED_STATUSES]
    pids = set(run_holders(request.app.state.settings.data_dir, name, ids).values())
    return sorted(pids, key=lambda pid: (pid is None, pid or 0))


def _is_sweep_process(pid: int) -> bool:
    """Whether ``pid`` is (still) a process whose command line runs a sweep: a guard before a signal
    goes to a pid read from a lock file. Where /proc is missing the lock's word is taken."""
    proc = Path("/proc")
    if not proc.is_dir():
        return True
    try:
        return b"sweep" in (proc / str(pid) / "cmdline").read_bytes()
    except OSError:
        return False


def _stop_elsewhere(request: Request, name: str, runs: list[dict]) -> None:
    """SIGTERM the processes that hold the sweep's runs (not started by this service) and wait up to
    90 s for them to let go; 409 when one of them cannot be stopped from here."""
    held = _held_by(request, name, runs)
    if None in held:
        raise HTTPException(status_code=409, detail=f"a run of sweep {name} is held by a process that did "
                                                    "not record its pid (an older shakelab): stop it with "
                                                    f"SIGTERM (pgrep -af 'sweep --resume {name}')")
    for pid in held:
        if pid == os.getpid() or not _is_sweep_process(pid):
            raise HTTPException(status_code=409, detail=f"process {pid} holds a run of sweep {name} but is "
                                                        "not a sweep process; nothing was signalled")
    for pid in held:
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass  # it ended meanwhile
    deadline = time.monotonic() + 90
    while held and time.monotonic() < deadline:
        time.sleep(0.2)
        held = _held_by(request, name, runs)


@router.post("", status_code=202, dependencies=[Depends(control)],
             responses={409: {"description": "this sweep is running already"},
                        422: {"description": "a parameter is not allowed"}})
def start_sweep(body: SweepRequest, request: Request) -> dict:
    """Plan the sweep (its runs are created ``queued``) and start it in its own process."""
    from server.sweep import (
        SweepError,
        SweepSpec,
        check_gamma_f,
        check_scheduler,
        parse_gamma_f,
        plan_sweep,
        resolve_materials,
    )

    store = store_of(request)
    try:
        materials = resolve_materials(request.app.state.engine, body.materials, body.material_set)
        gammas = parse_gamma_f(body.gamma_f) if isinstance(body.gamma_f, str) else check_gamma_f(body.gamma_f)
        spec = SweepSpec(gamma_f=gammas, realizations=body.realizations, lattice=body.lattice,
                         model=body.model, preset=body.preset, duration_s=body.duration, f_hz=body.f_hz,
                         seed=body.seed, materials=materials, stop_when_melted=body.stop_when_melted,
                         after_melted_s=body.after_melted_s, stop_after_escapes=body.stop_after_escapes,
                         margin=body.margin, name=body.name)
        check_scheduler(body.scheduler)
    except SweepError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    name = spec.sweep_name
    if child_running(request, "sweep", name):
        raise HTTPException(status_code=409, detail=f"sweep {name} is running already; stop it first")
    try:
        runs = plan_sweep(store, spec)
    except SweepError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    return _start(request, name, [r.run_id for r in runs], [], body.workers, body.scheduler)


class ResumeRequest(BaseModel):
    """How to continue a sweep; the fields match ``shakelab sweep --resume NAME``'s flags."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"runs": [3, 4]}]})

    runs: list[int] | None = Field(default=None, min_length=1, max_length=10_000,
                                   description="run only these run ids of the sweep; the others are left "
                                               "as they are (default: every run not done)")
    retry_failed: bool = Field(default=False, description="rerun failed runs too")
    workers: int | None = Field(default=None, ge=1, le=1024,
                                description="LocalCluster worker processes (default: one per core)")
    scheduler: str | None = Field(default=None, max_length=200,
                                  description="an existing Dask scheduler, tcp://host:port")


@router.post("/{name}/resume", status_code=202, dependencies=[Depends(control)],
             responses={404: {"description": "unknown sweep"},
                        409: {"description": "this sweep is running already"},
                        422: {"description": "a run id or parameter is not allowed"}})
def resume_sweep(name: SweepName, request: Request, body: ResumeRequest | None = None) -> dict:
    """Continue a stored sweep in its own process (``shakelab sweep --resume NAME``): completed (and
    unless ``retry_failed``, failed) runs are skipped, checkpointed ones go on from their checkpoints; the
    reply's ``run_ids`` are the runs it takes on."""
    from server.sweep import (
        SweepError,
        check_run_ids,
        check_scheduler,
        plan_sweep,
        skipped_statuses,
        stored_spec,
    )

    body = body or ResumeRequest()
    store = store_of(request)
    try:
        spec = stored_spec(store, name)
    except SweepError as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None
    if child_running(request, "sweep", name):
        raise HTTPException(status_code=409, detail=f"sweep {name} is running already; stop it first")
    try:
        check_scheduler(body.scheduler)
        planned = plan_sweep(store, spec, grow=False)
        if body.runs is not None:
            check_run_ids(name, planned, body.runs)
    except SweepError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    args = ["--retry-failed"] if body.retry_failed else []
    if body.runs is not None:
        args += ["--runs", ",".join(str(i) for i in sorted(set(body.runs)))]
    skip = skipped_statuses(body.retry_failed)
    ids = [r.run_id for r in planned if r.status not in skip and (body.runs is None or r.run_id in body.runs)]
    return _start(request, name, ids, args, body.workers, body.scheduler)


def _start(request: Request, name: str, run_ids: list[int], args: list[str], workers: int | None,
           scheduler: str | None) -> dict:
    """Start ``shakelab sweep --resume NAME`` (plus ``args``) in its own process, logging to the sweep's
    folder; the reply names the runs it takes on."""
    proc, log_path = start_cli(request, "sweep", name, ["--resume", name, "--no-progress", *args], workers,
                               scheduler)
    if proc is None:
        return {"name": name, "run_ids": run_ids, "pid": None, "log": None, "running": False}
    return {"name": name, "run_ids": run_ids, "pid": proc.pid, "log": str(log_path), "running": True}


def start_cli(request: Request, kind: str, name: str, args: list[str], workers: int | None,
              scheduler: str | None):
    """Start ``shakelab KIND ARGS`` (``kind``: "sweep", "calibrate") on the service's database and data
    folder, on ``scheduler`` or ``workers`` LocalCluster processes, logging to
    ``<data>/<kind>s/<name>/<kind>.log``; the process (None when the launcher started none) is kept in
    the service's table of its children. Returns (process, log path)."""
    settings = request.app.state.settings
    folder = Path(settings.data_dir) / ("calibrations" if kind == "calibrate" else f"{kind}s") / name
    folder.mkdir(parents=True, exist_ok=True)
    log_path = folder / f"{kind}.log"
    cmd = [sys.executable, "-m", "server.cli", kind, *args]
    if scheduler:
        cmd += ["--scheduler", scheduler]
    elif workers:
        cmd += ["--workers", str(workers)]
    env = dict(os.environ, SHAKELAB_DATABASE_URL=settings.resolved_database_url,
               SHAKELAB_DATA_DIR=str(settings.data_dir))
    launcher = getattr(request.app.state, "sweep_launcher", None) or launch
    proc = launcher(cmd, env, log_path)
    if proc is not None:
        child_processes(request, kind)[name] = proc
    return proc, log_path


def launch(cmd: list[str], env: dict, log_path: Path) -> subprocess.Popen:
    """Start the sweep's process (the default ``app.state.sweep_launcher``).

    A replacement launcher takes the same arguments and returns a ``Popen``-like object, or None for
    "planned, not started" (the API fuzzing test uses that so it starts no computations)."""
    with open(log_path, "ab") as log:
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                cwd=str(PROJECT_DIR), start_new_session=True)


@router.get("")
def list_sweeps(request: Request) -> dict:
    """Every sweep in the store: its parameters, its Γ_f values and the count of its runs by status."""
    from server.sweep import sweep_names, sweep_summary

    store = store_of(request)
    items = []
    for name in sweep_names(store):
        s = sweep_summary(store, name, last_samples=False)
        items.append({"name": name, "spec": s["spec"],
                      "gamma_f": sorted({r["gamma_f"] for r in s["runs"]}), "counts": s["counts"],
                      "running": child_running(request, "sweep", name),
                      "held_by": _held_by(request, name, s["runs"])})
    return {"items": items}


@router.get("/{name}", responses={404: {"description": "unknown sweep"}})
def get_sweep(name: SweepName, request: Request) -> dict:
    """The sweep's parameters and each run's status, τ_m and progress."""
    from server.sweep import SweepError, sweep_summary

    try:
        out = sweep_summary(store_of(request), name)
    except SweepError as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None
    out["running"] = child_running(request, "sweep", name)
    out["held_by"] = _held_by(request, name, out["runs"])
    return out


@router.post("/{name}/stop", dependencies=[Depends(control)],
             responses={404: {"description": "unknown sweep"},
                        409: {"description": "a process that holds its runs cannot be stopped from here"}})
def stop_sweep(name: SweepName, request: Request) -> dict:
    """Stop a sweep: its tasks checkpoint, their runs become ``interrupted`` and are resumed by the next
    start. A sweep this service started is its child; one started elsewhere on this data folder (from a
    terminal, or left by an earlier start of the service) is stopped through the pids its run locks
    name (``held_by``). Waits up to 90 s for the processes to end."""
    from server.sweep import SweepError, sweep_summary

    store = store_of(request)
    try:
        runs = sweep_summary(store, name, last_samples=False)["runs"]  # 404 before a signal goes anywhere
    except SweepError as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None
    proc = child_processes(request, "sweep").get(name)
    if proc is not None and proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=90)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
    _stop_elsewhere(request, name, runs)  # what else runs it: a terminal's sweep, one left by a restart
    out = sweep_summary(store, name)
    out["running"] = child_running(request, "sweep", name)
    out["held_by"] = _held_by(request, name, out["runs"])
    return out


class ImportRequest(BaseModel):
    """Where to gather a sweep's runs from; matches ``shakelab sweep --import NAME --from DIR``."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"source": "carried/kn96k-30x30"}]})

    source: str = Field(min_length=1, max_length=1000,
                        description="a data folder on the service's machine (its shakelab.db and sweeps/): "
                                    "a carried one, or another session's SHAKELAB_DATA_DIR; a relative "
                                    "path is taken from the project's folder")


@router.post("/{name}/import", dependencies=[Depends(control)],
             responses={422: {"description": "the folder holds no such sweep, or holds it with other "
                                             "parameters, or is this store's own"}})
def import_into_store(name: SweepName, body: ImportRequest, request: Request) -> dict:
    """Copy the runs of sweep ``name`` that another data folder holds further along into the service's
    store (server.sweep_import): each with its series, events, g(r) and checkpoint, so that the
    dashboards show them and ``resume`` continues a run not done. Runs done here, running here or not
    started there are left, each with the reason in ``runs[].why``. The source is only read."""
    from dataclasses import asdict

    from server.sweep import SweepError
    from server.sweep_import import import_sweep

    source = Path(body.source)
    if not source.is_absolute():
        source = PROJECT_DIR / source
    try:
        done = import_sweep(store_of(request), request.app.state.settings.data_dir, source, name)
    except SweepError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    return {"name": name, "source": str(source), "imported": sum(item.imported for item in done),
            "runs": [asdict(item) for item in done]}
