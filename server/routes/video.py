"""POST /api/runs/{id}/video: analyse a recorded video of a bench run into that run (token).

The video is a file in the service's data folder (``path`` relative to it; the bench's own recordings
are there, and a lab copies its older ones there): request bodies are small JSON. The analysis runs in
the background (202); when it ends the run has its ``phi_s`` and ``n_c`` series, escapes, τ_m and a
``video`` event (server/video_import.py), or a ``video_failed`` event saying what was wrong.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path as FsPath

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field

from server.auth import control
from server.guards import brief
from server.routes.common import RunId, run_or_404, store_of

log = logging.getLogger("shakelab.video")
router = APIRouter(prefix="/api/runs/{run_id}", tags=["data"])
_busy: set[int] = set()
_lock = threading.Lock()


class VideoRequest(BaseModel):
    path: str = Field(min_length=1, max_length=1000,
                      description="the video file, relative to the service's data folder")
    lattice: int = Field(default=30, ge=1, le=60, description="cubes per side; the box is (lattice + 0.3) d")
    box_m: tuple[float, float] | None = Field(default=None, description="inner box size (L_x, L_y), m")
    side_m: float = Field(default=5e-3, gt=0, le=0.1, description="cube side d, m")
    camera_height_m: float = Field(default=0.5, gt=0.02, le=10, description="camera above the floor, m")
    box_corners: list[float] | None = Field(default=None, min_length=8, max_length=8,
                                            description="x0,y0,…,x3,y3: pixels of the box's inner corners "
                                                        "(0,0), (Lx,0), (Lx,Ly), (0,Ly); default: found")
    corner_height_m: float | None = Field(default=None, ge=0, le=1, description="the corners' height, m")
    fps: float | None = Field(default=None, gt=0, le=1000, description="frame rate, if the file's is wrong")
    t0_s: float = Field(default=0.0, ge=-3600, le=3600,
                        description="time of the first frame relative to the quench, s")
    light_azimuth_deg: float | None = Field(default=None, ge=-360, le=360,
                                            description="where the light comes from, deg in box "
                                                        "coordinates, for the shadow test (default none)")


class VideoAccepted(BaseModel):
    run_id: int
    path: str
    status: str = "analysing"


def _resolve(data_dir: FsPath, path: str) -> FsPath:
    root = FsPath(data_dir).resolve()
    try:
        p = (root / path).resolve()
        inside = root == p or root in p.parents
        found = inside and p.is_file()
    except (OSError, ValueError) as exc:  # a name longer than the file system allows, a NUL byte
        why = getattr(exc, "strerror", None) or str(exc)
        raise HTTPException(status_code=422, detail=f"path {brief(path)}: not a file name this file system "
                                                    f"can look up ({why})") from None
    if not inside:
        raise HTTPException(status_code=422, detail=f"path {brief(path)}: must lie inside the data folder")
    if not found:
        raise HTTPException(status_code=422, detail=f"path {brief(path)}: no such file in the data folder")
    return p


@router.post("/video", status_code=202, response_model=VideoAccepted, dependencies=[Depends(control)],
             responses={404: {"description": "unknown run"},
                        409: {"description": "not a bench run that has ended, holds Φ_s or operator marks, "
                                             "or a video of it is being analysed"},
                        422: {"description": "no such file in the data folder, or a bad setting"}})
def analyse_run_video(request: Request, run_id: RunId, body: VideoRequest):
    """Analyse a recorded video into bench run ``run_id`` (see the module docstring)."""
    from server.video_import import VideoRefused, VideoSettings, _check_run

    store = store_of(request)
    run = run_or_404(store, run_id)
    path = _resolve(request.app.state.settings.data_dir, body.path)
    if run.kind not in ("bench", "paired") or run.role != "bench":
        raise HTTPException(status_code=409, detail=f"run {run_id} is a {run.kind} run: a video belongs "
                                                    "to a bench run")
    if run.status in ("queued", "running"):
        raise HTTPException(status_code=409, detail=f"run {run_id} is {run.status}: analyse its video once "
                                                    "it has ended")
    try:
        _check_run(store, run)
    except VideoRefused as exc:
        raise HTTPException(status_code=exc.status, detail=str(exc)) from None
    with _lock:
        if run_id in _busy:
            raise HTTPException(status_code=409, detail=f"a video of run {run_id} is being analysed")
        _busy.add(run_id)
    settings = VideoSettings(lattice=body.lattice, box_m=body.box_m, side_m=body.side_m,
                             camera_height_m=body.camera_height_m, box_corners=body.box_corners,
                             corner_height_m=body.corner_height_m, fps=body.fps, t0_s=body.t0_s,
                             light_azimuth_deg=body.light_azimuth_deg)
    threading.Thread(target=_work, args=(store, run_id, path, body.path, settings),
                     name=f"shakelab-video-{run_id}", daemon=True).start()
    return VideoAccepted(run_id=run_id, path=body.path)


def _work(store, run_id: int, path: FsPath, shown: str, settings) -> None:
    from server.video_import import analyse_file, store_into_run

    try:
        result = analyse_file(path, settings)
        store_into_run(store, store.get_run(run_id), result, source=shown)
    except Exception as exc:  # noqa: BLE001 - told to the run as an event
        log.warning("video %s of run %s: %s", shown, run_id, exc)
        store.add_event_now(run_id, None, "video_failed", {"file": shown, "error": str(exc)}, "video")
    finally:
        with _lock:
            _busy.discard(run_id)


@router.get("/video/image", response_class=FileResponse,
            responses={200: {"content": {"image/jpeg": {}}, "description": "the last analysed frame"},
                       404: {"description": "unknown run, or no analysed camera frame (yet)"}})
def camera_image(request: Request, run_id: RunId):
    """The last camera frame a bench run analysed, with its detected cubes drawn (green solid, orange
    liquid, red on top, grey hidden), 640 px wide; refreshed with each analysed frame."""
    run_or_404(store_of(request), run_id)
    path = FsPath(request.app.state.settings.data_dir) / "video" / f"run-{run_id}.jpg"
    if not path.is_file():
        raise HTTPException(status_code=404, detail=f"run {run_id} has no analysed camera frame")
    return FileResponse(path, media_type="image/jpeg", headers={"Cache-Control": "no-store"})
