"""A recorded video of a bench run, analysed (drivers.video_analysis) and written to the run store.

    result = analyse_file(path, VideoSettings(lattice=30, fps=30, t0_s=-5))
    run_id = store_as_new_run(store, result, gamma_f=3.45, source=str(path))   # shakelab video analyse
    store_into_run(store, run, result, source=...)                             # POST /api/runs/{id}/video

What a run gets: the series ``phi_s`` and ``n_c`` (one sample per frame), ``cube_escaped`` events at
each distinct escape (source "video", detail ``n_c``: τ_{N_c} is the N_c-th of them, as for a twin
run), a ``melted`` event and the run's τ_m from the twin's MeltingDetector (or its censored lower
bound), g(r) every ``rdf_every`` frames, and a ``video`` event with the file, the box found, the frame
count and the flags (gaps, refused frames). A run that holds Φ_s samples already, or the operator's
escape or melting marks, is refused (:class:`VideoRefused`): nothing stored is replaced, and the
video's escapes would be counted beside the operator's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from drivers.protocol import QuenchProtocol

SIDE_M = 5e-3
"""The study's cube side, m (twin.scene.Materials.side_m)."""
MARGIN = 0.3
"""The box is lattice·d + 0.3 d wide (twin.scene.Scene.margin)."""


class VideoRefused(ValueError):
    """The run cannot take this video; ``status`` is the HTTP status to reply with."""

    def __init__(self, message: str, status: int = 409):
        super().__init__(message)
        self.status = status


@dataclass
class VideoSettings:
    """What the analysis needs to know about the bench: the box (from the lattice or given, m), the
    cube side (m), the camera's height above the floor (m), optionally the box's corners in pixels
    (at ``corner_height_m``; default: found at the rim, 4 d high), the frame rate, and the time of the
    file's first frame relative to the quench (s), and where the light comes from (deg in box
    coordinates, for the shadow test of cubes above the layer; None: no shadow test)."""

    lattice: int = 30
    box_m: tuple[float, float] | None = None
    side_m: float = SIDE_M
    camera_height_m: float = 0.5
    box_corners: list[float] | None = None
    corner_height_m: float | None = None
    rim_height_m: float | None = None
    fps: float | None = None
    t0_s: float = 0.0
    rdf_every: int = 10
    light_azimuth_deg: float | None = None

    def box(self) -> tuple[float, float]:
        if self.box_m is not None:
            return (float(self.box_m[0]), float(self.box_m[1]))
        side = (self.lattice + MARGIN) * self.side_m
        return (side, side)

    def corners(self):
        if self.box_corners is None:
            return None
        if len(self.box_corners) != 8 or not all(math.isfinite(float(v)) for v in self.box_corners):
            raise VideoRefused("box_corners: need 8 finite numbers x0,y0,x1,y1,x2,y2,x3,y3 (pixels of the "
                               "box's inner corners (0,0), (Lx,0), (Lx,Ly), (0,Ly))", 422)
        return [[float(self.box_corners[2 * k]), float(self.box_corners[2 * k + 1])] for k in range(4)]


def analyse_file(path: str | Path, settings: VideoSettings, on_result=None) -> dict:
    """drivers.video_analysis.analyse_video on a file with these settings (VideoAnalysisError and
    InstrumentError say what was wrong)."""
    from drivers.video_analysis import analyse_video

    out = analyse_video(Path(path), box=settings.box(), side=settings.side_m,
                        camera_height_m=settings.camera_height_m, corners_px=settings.corners(),
                        corner_height_m=settings.corner_height_m, rim_height_m=settings.rim_height_m,
                        fps=settings.fps, t0_s=settings.t0_s, rdf_every=settings.rdf_every,
                        on_result=on_result, light_azimuth_deg=settings.light_azimuth_deg)
    out["settings"] = {"lattice": settings.lattice, "box_m": list(settings.box()), "side_m": settings.side_m,
                       "camera_height_m": settings.camera_height_m, "t0_s": settings.t0_s,
                       "light_azimuth_deg": settings.light_azimuth_deg}
    return out


def _check_run(store, run) -> None:
    from server.marks import standing_events

    if store.count_samples(run.id, "phi_s"):
        raise VideoRefused(f"run {run.id} holds Φ_s samples already (a twin run or a video analysed "
                           "before): a video adds to a bench run without them")
    marks = [e for e in standing_events(store.read_events(run.id))
             if e.source == "operator" and e.kind in ("cube_escaped", "melted")]
    if marks:
        raise VideoRefused(f"run {run.id} holds {len(marks)} operator's escape or melting marks: withdraw "
                           "them first (POST /api/runs/{id}/events/{seq}/withdraw), or import the video as "
                           "a run of its own (shakelab video analyse FILE --gamma-f …)")


def _write(store, run_id: int, result: dict, source: str) -> None:
    import numpy as np

    t = np.array(result["t"], float)
    store.append_samples(run_id, "phi_s", t, np.array(result["phi_s"], float))
    store.append_samples(run_id, "n_c", t, np.array(result["n_c"], float))
    summary = result["summary"]
    for k, t_e in enumerate(summary["escape_times_s"], start=1):
        store.add_event(run_id, float(t_e), "cube_escaped", {"n_c": k}, "video")
    for snap in result["rdf"]:
        store.add_rdf(run_id, snap["t"], snap["r"], snap["g"])
    tau = summary["tau_m"]
    if tau["value_s"] is not None:
        store.add_event(run_id, float(tau["value_s"]), "melted", {"tau_m_s": tau["value_s"]}, "video")
    store.add_event(run_id, None, "video", {
        "file": source, "frames": result["frames"], "fps": result["fps"], "box": summary["box"],
        "n_cubes": summary["n_cubes"], "flags": result["flags"][:50], "gaps": len(summary["gaps"])}, "video")


def _tau_fields(result: dict) -> dict:
    tau = result["summary"]["tau_m"]
    return {"tau_m_s": tau["value_s"], "tau_m_censored": bool(tau["censored"]),
            "tau_m_lower_s": tau["lower_bound_s"], "n_escaped": int(result["summary"]["n_c"])}


def store_into_run(store, run, result: dict, source: str) -> None:
    """Write the analysis into an existing bench run (refused: :class:`VideoRefused`)."""
    if run.kind not in ("bench", "paired") or run.role != "bench":
        raise VideoRefused(f"run {run.id} is a {run.kind} run: a video belongs to a bench run")
    if run.status in ("queued", "running"):
        raise VideoRefused(f"run {run.id} is {run.status}: analyse its video once it has ended")
    _check_run(store, run)
    _write(store, run.id, result, source)
    store.flush()
    store.set_run(run.id, **_tau_fields(result))


def store_as_new_run(store, result: dict, *, gamma_f: float, gamma0: float = 1.68, f0_hz: float = 125.0,
                     f_hz: float = 78.0, prep_s: float = 0.0, source: str) -> int:
    """A new completed bench run holding the video's observables; returns its id."""
    from server.database import utcnow

    t = result["t"]
    duration = max(1e-3, float(t[-1]) if t else 1e-3)
    protocol = QuenchProtocol.quench(gamma0, gamma_f, f0_hz, f_hz, prep_s, duration)
    settings = result.get("settings", {})
    now = utcnow()
    (run,) = store.create_runs([{
        "kind": "bench", "role": "bench", "status": "completed", "gamma0": gamma0, "gamma_f": gamma_f,
        "f0_hz": f0_hz, "f_hz": f_hz, "prep_s": prep_s, "duration": duration,
        "lattice": int(settings.get("lattice", 30)), "model": "bench", "preset": "video", "seed": 0,
        "protocol": protocol.to_dict(), "instruments": {"camera": {"kind": "file", "source": source}},
        "started_at": now, "ended_at": now}])
    _write(store, run.id, result, source)
    store.flush()
    store.set_run(run.id, progress={"t_s": duration, "t_end_s": duration}, **_tau_fields(result))
    return run.id


__all__ = ["VideoRefused", "VideoSettings", "analyse_file", "store_as_new_run", "store_into_run"]
