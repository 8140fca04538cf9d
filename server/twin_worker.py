"""A twin run in its own process: the engine, and the observables computed frame by frame.

The run manager starts :func:`run_twin` in a worker process (multiprocessing, spawn) and reads what it
sends through a queue; the worker never touches the database. Messages (tuples):

    ("samples", name, t [s], v)            series points per frame: gamma (Γ of the twin's floor over the
                                           plate period ending at the frame), phi_s (Φ_s), n_c (N_c)
    ("event", t_s, kind, detail)           cube_escaped (detail: cube index), melted (τ_m confirmed)
    ("rdf", t_s, r [m], g)                 a g(r) snapshot (every ``rdf_every`` frames)
    ("frame", k, t_s)                      frame k is in the run's frame file
    ("progress", t_s, t_end_s, rtf)        simulated time, its end, real-time factor
    ("compiling", message)                 numba compiles the kernels before the run starts (a cold
                                           cache: the first run on a machine, twin.numba_cache)
    ("done", status, error, tau_m)         status "completed" | "aborted" | "failed"; tau_m as a dict

The worker stops when the manager sets ``stop`` or when its parent process has died (a killed
service must not leave twins running with nobody to store their data).
"""

from __future__ import annotations

import os
import traceback
from dataclasses import dataclass

import numpy as np


def run_twin(spec: dict, out, stop) -> None:
    """Run one twin quench described by ``spec`` (see :meth:`server.runner.RunManager._twin_spec`).

    Optional keys: ``materials`` (overrides of :class:`twin.scene.Materials` fields),
    ``stop_when_melted`` (end the run, ``completed``, once τ_m is confirmed, or ``after_melted_s``
    seconds later), ``stop_after_escapes`` (end it, ``completed``, at its k-th escape), ``margin`` (λ / d, the
    box's slack; default the study's 0.3), ``resume``
    (continue from ``checkpoint_path`` when that file exists, see :func:`resume_point`; used by
    :mod:`server.sweep`) and ``needs``
    (observable → tolerance: twin.selector picks the preset and lattice, recorded as a
    ``model_selected`` event; a plate-only request runs no particle engine and sends the ``gamma``
    series)."""
    parent = os.getppid()
    if spec.get("numba_cache_dir"):
        os.environ.setdefault("NUMBA_CACHE_DIR", spec["numba_cache_dir"])
    state = {"k": 0, "obs": None, "tracker": None, "det": None, "t_last": None, "melted": False,
             "frames": True}
    until_melted = bool(spec.get("stop_when_melted"))
    after_melted_s = float(spec.get("after_melted_s") or 0.0)
    escapes_stop = int(spec.get("stop_after_escapes") or 0)

    def stopped() -> bool:
        return stop.is_set() or os.getppid() != parent

    def should_stop() -> bool:
        if stopped():
            return True
        if escapes_stop and state["tracker"] is not None and state["tracker"].n_c >= escapes_stop:
            return True
        if not (until_melted and state["melted"]):
            return False
        # S = 0 ends at the confirming frame itself, as before the option; S > 0 counts from the detector's
        # τ_m + hold, not from the confirmation message, so that a run resumed after it still knows when
        det = state["det"]
        return after_melted_s == 0 or state["t_last"] >= det.value_s + det.hold_s + after_melted_s

    try:
        from drivers.protocol import QuenchProtocol
        from twin.engine import NumericalInstability, Simulation
        from twin.scene import Scene
    except ImportError as exc:
        out.put(("done", "failed", f"the twin is not installed: {exc}", None))
        return

    _say_compiling(out)
    protocol = QuenchProtocol.from_dict(spec["protocol"])
    if spec.get("needs") and not (spec.get("resume") and os.path.exists(spec.get("checkpoint_path") or "")):
        try:
            spec = _selected(spec, out)
        except ValueError as exc:  # an unknown observable, or no preset meets the tolerances
            out.put(("done", "failed", f"model selection: {exc}", None))
            return
        if spec is None:
            _plate_only(protocol, out)
            return
    rdf_every = max(1, int(spec.get("rdf_every", 10)))
    plate = protocol.plate()

    def on_frame(frame) -> None:
        if state["obs"] is None:
            state["obs"], state["tracker"], state["det"] = frame_observers(frame)
        k = state["k"]
        state["k"] += 1
        t = float(frame.t)
        res = state["obs"].compute(frame)
        escapes = state["tracker"].update(frame, res)
        out.put(("samples", "gamma", [t], [floor_gamma(plate, protocol, t)]))
        out.put(("samples", "phi_s", [t], [float(res.phi_s)]))
        out.put(("samples", "n_c", [t], [float(state["tracker"].n_c)]))
        for e in escapes:
            out.put(("event", float(e.t_s), "cube_escaped", {"cube": int(e.cube),
                                                             "n_c": state["tracker"].n_c}))
        tau = state["det"].update(t, float(res.phi_s))
        if tau is not None:
            state["melted"] = True
            out.put(("event", float(tau), "melted", {"tau_m_s": float(tau), "confirmed_at_s": t}))
        if k % rdf_every == 0:
            out.put(("rdf", t, res.rdf_r.tolist(), res.rdf_g.tolist()))
        if state["frames"]:
            out.put(("frame", k, t))
        state["t_last"] = t

    def on_progress(t_s, t_end_s, rtf) -> None:
        out.put(("progress", float(t_s), float(t_end_s), float(rtf)))

    try:
        checkpoint = spec.get("checkpoint_path")
        point = None
        if spec.get("resume") and checkpoint:
            point = resume_point(checkpoint, spec.get("frames_path"))
        if point is not None:
            sim = _resumed(Simulation, spec, point, on_frame, state)
        else:
            scene = Scene(lattice=(spec["lattice"], spec["lattice"]), model=spec["model"],
                          margin=spec.get("margin", Scene.margin), **_materials(spec))
            applied = _preset(spec, scene, out)
            sim = Simulation(applied.scene, protocol, seed=spec["seed"], dt=applied.dt,
                             frame_interval_s=spec["frame_interval_s"],
                             on_frame=on_frame, frames_path=spec["frames_path"], checkpoint_path=checkpoint,
                             threads=spec.get("threads"), checkpoint_extra=lambda: observer_arrays(state))
        sim.run(should_stop=should_stop, on_progress=on_progress)
    except NumericalInstability as exc:
        out.put(("done", "failed", f"numerical instability: {exc}", _tau(state, protocol)))
        return
    except Exception as exc:  # noqa: BLE001 - reported to the manager, which marks the run failed
        out.put(("done", "failed", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}",
                 _tau(state, protocol)))
        return
    status = "aborted" if stopped() else "completed"
    out.put(("done", status, None, _tau(state, protocol)))


def _say_compiling(out) -> None:
    """Send ``("compiling", message)`` when numba's cache lacks the twin's kernels: the first progress
    report then comes only after their compilation (minutes)."""
    from twin.numba_cache import COMPILING_MESSAGE, uncompiled_kernels

    try:
        missing = uncompiled_kernels()
    except Exception:  # noqa: BLE001 - the message is a courtesy; the run itself reports real failures
        return
    if missing:
        out.put(("compiling", COMPILING_MESSAGE))


def _selected(spec: dict, out) -> dict | None:
    """The spec with the selector's preset and lattice for its ``needs``; None for a plate-only scene."""
    from twin.selector import SceneRequest, choose

    choice = choose(SceneRequest(needs=dict(spec["needs"]), lattice=int(spec["lattice"])))
    out.put(("event", None, "model_selected", choice.to_dict()))
    if choice.plate_only:
        return None
    return {**spec, "preset": choice.preset, "lattice": choice.lattice}


def _plate_only(protocol, out) -> None:
    from twin.plate_only import plate_run

    run = plate_run(protocol)
    keep = np.isfinite(run.gamma)  # Γ is known from the end of the first period on
    out.put(("samples", "gamma", run.t[keep].tolist(), run.gamma[keep].tolist()))
    out.put(("done", "completed", None, None))


def _preset(spec: dict, scene, out):
    """The scene under the spec's accuracy preset (twin.presets; default standard, the engine's own
    defaults), recorded with the run as a ``preset`` event (settings, k_n, dt)."""
    from twin.presets import apply_preset

    applied = apply_preset(spec.get("preset") or "standard", scene)
    m = applied.scene.materials
    out.put(("event", None, "preset", {"preset": applied.preset, "k_n": m.k_n, "dt_s": applied.dt,
                                       "model": applied.scene.model, "describe": applied.describe()}))
    return applied


def _materials(spec: dict) -> dict:
    """``materials`` of the spec (field overrides of twin.scene.Materials, e.g. a calibration's)."""
    if not spec.get("materials"):
        return {}
    from twin.scene import Materials

    return {"materials": Materials(**spec["materials"])}


@dataclass(frozen=True)
class ResumePoint:
    """Where and how a run continues from its checkpoint.

    mode      "replay": the frame file holds the frames the checkpoint had written, and they are fed
              to the observers again; "state": it does not (the run's folder was carried to another
              machine without its frame file), and the observers' state saved with the checkpoint is
              restored instead — the run goes on without writing frames
    frames    frames the checkpoint had written
    t_frame_s time of the last of them, s (None before any frame was observed)
    """

    mode: str
    frames: int
    t_frame_s: float | None


def resume_point(checkpoint: str | os.PathLike, frames_path: str | os.PathLike | None) -> ResumePoint | None:
    """How the run of ``checkpoint`` continues (None when there is no checkpoint); raises RuntimeError
    when it cannot: no frame file to replay and no observers' state in the checkpoint."""
    from twin.frames import FrameFile, load_checkpoint

    if not os.path.exists(checkpoint):
        return None
    _, arrays = load_checkpoint(checkpoint)
    written = int(arrays["frames_written"][0])
    t_frame = float(arrays["tracker_t_last"][0]) if "tracker_t_last" in arrays else None
    have = len(FrameFile(frames_path)) if frames_path and os.path.exists(frames_path) else 0
    if have >= written:
        return ResumePoint("replay", written, t_frame)
    if "observed_frames" in arrays and int(arrays["observed_frames"][0]) == written:
        return ResumePoint("state", written, t_frame)
    raise RuntimeError(f"{checkpoint}: the frame file {frames_path} holds {have} of the {written} frames "
                       "the checkpoint had written, and the checkpoint carries no observers' state to "
                       "continue without them; delete the checkpoint to run from the start")


def observer_arrays(state: dict) -> dict:
    """The escape tracker's and melting detector's state, saved with each checkpoint (keys prefixed
    ``tracker_`` and ``melting_``; ``observed_frames``: how many frames they have read)."""
    if state["tracker"] is None:
        return {}
    arrays = {f"tracker_{k}": v for k, v in state["tracker"].state().items()}
    arrays.update({f"melting_{k}": v for k, v in state["det"].state().items()})
    arrays["observed_frames"] = np.array([state["k"]])
    return arrays


def _resumed(simulation, spec: dict, point: ResumePoint, on_frame, state: dict):
    """The run continued from its checkpoint. Replayed: the frames the checkpoint had written are read
    back from the frame file and fed to ``on_frame`` first, so the observables (escape tracker,
    melting detector) and the messages restart exactly where an uninterrupted run would be. From
    state: the observers are restored from the checkpoint, the messages go on from there, and no
    frames are written (the frame file's first part is not here to continue)."""
    from twin.frames import FrameFile, load_checkpoint

    checkpoint = spec["checkpoint_path"]
    extra = lambda: observer_arrays(state)  # noqa: E731 - read at each checkpoint
    if point.mode == "replay":
        for k, frame in enumerate(FrameFile(spec["frames_path"])):
            if k >= point.frames:
                break
            on_frame(frame)
        return simulation.resume(checkpoint, on_frame=on_frame, frames_path=spec["frames_path"],
                                 threads=spec.get("threads"), checkpoint_extra=extra)
    _, arrays = load_checkpoint(checkpoint)
    sim = simulation.resume(checkpoint, on_frame=on_frame, frames_path=None, threads=spec.get("threads"),
                            checkpoint_extra=extra)
    obs, tracker, det = frame_observers(sim.frame())
    tracker.restore({k.removeprefix("tracker_"): v for k, v in arrays.items() if k.startswith("tracker_")})
    det.restore({k.removeprefix("melting_"): v for k, v in arrays.items() if k.startswith("melting_")})
    state.update(obs=obs, tracker=tracker, det=det, k=point.frames, t_last=point.t_frame_s,
                 melted=det.value_s is not None, frames=False)
    return sim


def floor_gamma(plate, protocol, t: float, points: int = 64) -> float:
    """Γ of the twin's floor, (max a − min a) / 2g over the plate period that ends at t (s): what an
    ideal accelerometer on the twin's container would report, switch transients included."""
    from drivers.protocol import G

    period = 1.0 / protocol.segment_at(t).f_hz
    _, _, a = plate.state(np.linspace(t - period, t, points))
    return float((a.max() - a.min()) / (2.0 * G))


def frame_observers(frame):
    """(LayerObservables, EscapeTracker, MeltingDetector) for the frames of one run, as the worker sets
    them up from the run's first frame (anything replaying a frame file must use the same)."""
    from twin.observables import EscapeTracker, LayerObservables, MeltingDetector

    return (LayerObservables(side=frame.side, box=frame.box, r_max=rdf_range(frame.side, frame.box)),
            EscapeTracker(side=frame.side), MeltingDetector())


def rdf_range(side: float, box) -> float:
    """g(r) range, m: 10 d, or less in a box too small for it (the edge correction is exact only up to
    the smaller side of the region the centres can reach, box − d)."""
    return min(10.0 * side, 0.999 * (min(box) - side))


def _tau(state: dict, protocol) -> dict | None:
    det = state["det"]
    if det is None or state["t_last"] is None:
        return None
    return det.result(state["t_last"]).to_dict()
