"""The run manager: executes bench quenches, twin runs and paired runs in the background.

- **bench** runs: one at a time, in a thread, through the bench issue's :class:`QuenchProcedure`; a
  second bench (or paired) request while one is active is refused with :class:`BenchBusy` (→ 409).
  Whatever happens the bench is left safe (``bench.safe()``) and closed.
- **twin** runs: each in a worker process (multiprocessing, spawn; :mod:`server.twin_worker`), at
  most ``SHAKELAB_MAX_TWIN_WORKERS`` at once; the others wait as ``queued``.
- **paired** runs: one request, two linked runs (``linked_run_id`` both ways, kind ``paired``, role
  ``bench`` and ``twin``). The twin takes the bench's *measured* Γ as its drive: it waits until the
  bench has logged Γ for ``DRIVE_WINDOW_S`` after the quench, then runs the same protocol (segments,
  frequencies, durations) with Γ₀ and Γ_f replaced by the medians of the Γ the bench measured during
  the last ``DRIVE_WINDOW_S`` of preparation and the window after the quench. The values used are
  recorded as a ``drive`` event of the twin run and in its protocol (label ``bench-measured``). If
  the bench ends before that window is logged, the twin fails with a message saying so.
- abort: the procedure's ``abort()`` or the worker's stop flag; the run ends ``aborted``, data kept.

Drivers and twin are imported lazily, inside the threads and the worker, so the service runs (and
its storage and API work) on machines without them.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivers.protocol import QuenchProtocol
from server.database import utcnow
from server.settings import Settings
from server.store import Store

log = logging.getLogger("shakelab.runner")

DRIVE_WINDOW_S = 1.0
"""Length of the Γ windows (s) a paired twin's drive is measured over, before and after the quench."""

DRIVE_SKIP_S = 0.1
"""Time after the quench (s) excluded from the measured Γ_f: the relay switch and the cone's transient."""

TWIN_FRAME_INTERVAL_S = 1.0 / 30.0
"""Twin frame interval, s: the study's camera rate (30 frames/s)."""

ABORT_WAIT_S = 20.0


SMALL_SCENE_CUBES = 100
"""Scenes up to this many cubes run on one numba thread: their kernels are too short for threads to
pay (measured here: 16 cubes ran 20× faster on one thread than on two busy cores)."""


def twin_threads(lattice: int, max_workers: int) -> int:
    """numba threads per twin worker: the cores shared among the workers that may run at once."""
    if lattice * lattice <= SMALL_SCENE_CUBES:
        return 1
    return max(1, (os.cpu_count() or 1) // max_workers)


class BenchBusy(RuntimeError):
    """A bench run is active; ``run_id`` is its id."""

    def __init__(self, run_id: int):
        super().__init__(f"the bench is busy with run {run_id}; abort it or wait until it ends")
        self.run_id = run_id


@dataclass
class _Active:
    run_id: int
    role: str
    abort: threading.Event = field(default_factory=threading.Event)
    done: threading.Event = field(default_factory=threading.Event)
    proc: object | None = None
    stop: object | None = None
    process: object | None = None
    n_escaped: int = 0
    partner: _Active | None = None
    twin_started: bool = False
    clock: tuple[float, float] | None = None  # (t_s, wall s) of a twin's first progress report
    pending: dict | None = None  # the operator's confirmation the procedure waits for

    def signal_stop(self) -> None:
        """Ask the run to end: its procedure, the bench's drive and the twin's worker each see it."""
        self.abort.set()
        if self.proc is not None:
            self.proc.abort()
        if self.stop is not None:
            self.stop.set()


class NothingToConfirm(RuntimeError):
    """The run is not waiting for an operator's confirmation."""


class RunManager:
    """Starts, follows and aborts runs; writes what they produce to the :class:`Store`."""

    def __init__(self, store: Store, settings: Settings):
        self.store = store
        self.settings = settings
        self._lock = threading.Lock()
        self._active: dict[int, _Active] = {}
        self._bench_run: int | None = None
        # the bench as last seen (a run or the start-up opened it): what GET /api/bench reports
        self._bench_seen: dict = {"connected": None, "identities": None, "error": None, "checked_at": None}
        self._twin_slots = threading.Semaphore(settings.max_twin_workers)
        self._shutting_down = False
        self._mp = mp.get_context("spawn")

    # -- starting -----------------------------------------------------------------------------------

    def start(self, request, materials: dict | None = None) -> object:
        """Create the run(s) of a validated :class:`server.schemas.RunRequest` and start them.

        ``materials``: the twin's twin.scene.Materials overrides, resolved from the request's material set
        and ``materials`` (server.sweep.resolve_materials); None: the request's ``materials`` alone. They
        are stored with the twin run (a paired run's twin half) and given to its worker.

        Returns the run to reply with (for ``paired`` the bench half). Raises :class:`BenchBusy`
        before creating anything when the bench is taken."""
        v = request.resolved()
        twin_materials = dict(v["materials"] if materials is None else materials) or None
        protocol = QuenchProtocol.quench(v["gamma0"], v["gamma_f"], v["f0_hz"], v["f_hz"], v["prep_s"],
                                         v["duration"])
        base = {k: v[k] for k in ("gamma0", "gamma_f", "f0_hz", "f_hz", "prep_s", "duration", "lattice",
                                  "model", "preset", "seed")}
        base.update(protocol=protocol.to_dict(), status="queued")
        kind = v["kind"]
        with self._lock:
            if self._shutting_down:
                raise RuntimeError("the service is shutting down")
            if kind in ("bench", "paired") and self._bench_run is not None:
                raise BenchBusy(self._bench_run)
            if kind == "bench":
                rows = [dict(base, kind="bench", role="bench")]
            elif kind == "twin":
                rows = [dict(base, kind="twin", role="twin", materials=twin_materials)]
            else:
                rows = [dict(base, kind="paired", role="bench", linked_to=1),
                        dict(base, kind="paired", role="twin", materials=twin_materials)]
            runs = self.store.create_runs(rows)
            acts = [_Active(r.id, r.role) for r in runs]
            for a in acts:
                self._active[a.run_id] = a
            if kind in ("bench", "paired"):
                self._bench_run = runs[0].id
        if kind == "paired":
            acts[0].partner, acts[1].partner = acts[1], acts[0]
        if kind == "paired":
            self.store.add_event(acts[1].run_id, None, "drive", {
                "waiting_for": f"bench run {acts[0].run_id}",
                "window_s": [DRIVE_SKIP_S, DRIVE_SKIP_S + DRIVE_WINDOW_S]}, "service")
        if kind in ("bench", "paired"):
            self._spawn(self._run_bench, acts[0], protocol)
        else:
            self._spawn(self._run_twin, acts[0], protocol.to_dict())
        return runs[0]

    def _spawn(self, target, *args) -> None:
        threading.Thread(target=target, args=args, name=f"shakelab-run-{args[0].run_id}",
                         daemon=True).start()

    # -- bench --------------------------------------------------------------------------------------

    def _open_bench(self):
        from drivers.bench import BenchConfig, open_bench

        fields = dict(self.settings.bench_config)
        if self.settings.bench == "sim":
            fields["speed"] = self.settings.sim_speedup
        try:
            config = BenchConfig(**fields)
        except TypeError as exc:
            raise ValueError(f"SHAKELAB_BENCH_CONFIG: {exc}; allowed: the fields of "
                             "drivers.bench.BenchConfig") from None
        return open_bench(self.settings.bench, config)

    def safe_after_restart(self, run_ids) -> list[int]:
        """Runs a previous process left active (``run_ids``, marked interrupted at start-up): when any of
        them drove the bench, open the bench, call its safe path (outputs off, relay released) and close
        it, and record a ``safe`` event on each such run (``detail: {problems, status, when}``; problems
        empty: safe). Returns the ids of those runs."""
        runs = [r for r in (self.store.get_run(i) for i in run_ids) if r is not None and r.role == "bench"]
        if not runs:
            return []
        try:
            bench = self._open_bench()
        except Exception as exc:  # noqa: BLE001 - recorded on the runs, and logged
            self._saw_bench(None, f"{type(exc).__name__}: {exc}")
            problems = [f"the bench could not be opened to make it safe: {type(exc).__name__}: {exc}"]
        else:
            self._saw_bench(bench.identities(), None)
            try:
                problems = list(bench.safe() or [])
            finally:
                try:
                    bench.close()
                except Exception as exc:  # noqa: BLE001 - recorded with the rest
                    problems.append(f"bench close: {type(exc).__name__}: {exc}")
        for run in runs:
            self.store.add_event_now(run.id, None, "safe", {"problems": problems, "status": "interrupted",
                                                            "when": "start-up"}, "service")
        if problems:
            log.error("runs %s drove the bench when the service stopped; it may not be safe: %s",
                      [r.id for r in runs], "; ".join(problems))
        else:
            log.warning("runs %s drove the bench when the service stopped: the bench was made safe",
                        [r.id for r in runs])
        return [r.id for r in runs]

    def _run_bench(self, act: _Active, protocol: QuenchProtocol) -> None:
        run_id = act.run_id
        bench = feed = None
        status, error = "failed", None
        measured: list[tuple[np.ndarray, np.ndarray]] = []
        try:
            from drivers.quench import QuenchProcedure

            try:
                bench = self._open_bench()
            except Exception as exc:
                self._saw_bench(None, f"{type(exc).__name__}: {exc}")
                raise
            ids = bench.identities()
            self._saw_bench(ids, None)
            self.store.set_run(run_id, flush_first=False, status="running", started_at=utcnow(),
                               instruments=ids)

            def on_samples(samples) -> None:
                if not samples:
                    return
                t = np.array([x.t_s for x in samples], dtype=float)
                g = np.array([np.nan if x.gamma is None else x.gamma for x in samples], dtype=float)
                sig = np.array([np.nan if x.sigma is None else x.sigma for x in samples], dtype=float)
                self.store.append_samples(run_id, "gamma", t, g, sig)
                flags = np.array([flag_bits(x.flags) for x in samples], dtype=float)
                flagged = flags > 0
                if flagged.any():
                    self.store.append_samples(run_id, "gamma_flags", t[flagged], flags[flagged])
                if act.partner is not None and not act.partner.twin_started:
                    measured.append((t, g))
                    self._maybe_start_paired_twin(act, protocol, measured, ended=False)

            def on_event(kind: str, t_s: float, detail: dict) -> None:
                self.store.add_event(run_id, float(t_s), kind, detail, "bench")

            def on_progress(t_s: float, t_end_s: float, message: str) -> None:
                speed = self.settings.sim_speedup if self.settings.bench == "sim" else 1.0
                self.store.update_run_batched(run_id, progress={
                    "t_s": float(t_s), "t_end_s": float(t_end_s), "rtf": speed,
                    "eta_s": max(0.0, (t_end_s - t_s) / speed), "message": message})

            # manual generators: the operator confirms each setting through the API, unless the
            # simulated bench's own simulated operator is asked to (confirm=None)
            ask = self.settings.bench == "real" or self.settings.operator == "service"
            confirm = (lambda message: self._ask_operator(act, message)) if ask else None
            proc = QuenchProcedure(bench, protocol, on_samples=on_samples, on_event=on_event,
                                   on_progress=on_progress, confirm=confirm)
            act.proc = proc
            feed = self._video_feed(bench, run_id, proc)
            if act.abort.is_set():
                proc.abort()
            result = proc.run()
            status = "aborted" if act.abort.is_set() or result.status == "aborted" else result.status
        except ImportError as exc:
            error = f"the bench drivers are not installed: {exc}"
        except Exception as exc:  # noqa: BLE001 - the run is marked failed with the reason
            status = "aborted" if act.abort.is_set() else "failed"
            error = None if status == "aborted" else f"{type(exc).__name__}: {exc}"
        finally:
            if feed is not None:
                feed.stop()
            if bench is not None:
                for step in (bench.safe, bench.close):
                    try:
                        step()
                    except Exception as exc:  # noqa: BLE001 - reported, the other step still runs
                        log.exception("bench %s failed after run %s", step.__name__, run_id)
                        error = (error + "; " if error else "") + f"bench {step.__name__}: {exc}"
                        status = "failed" if status == "completed" else status
            with self._lock:
                self._bench_run = None
            self.store.flush()  # the last progress holds the time the run covered
            run = self.store.get_run(run_id)
            extra = {}
            if run is not None and run.tau_m_s is None:
                # unmelted: censored at the time it covered after the quench; a run that never got past
                # its quench says nothing about τ_m and gets no bound (fits leave it out)
                covered = (run.progress or {}).get("t_s")
                reached = covered is not None and math.isfinite(covered) and covered > 0
                extra = {"tau_m_censored": reached, "tau_m_lower_s": float(covered) if reached else None}
            self._finish(act, status, error, **extra)
            partner = act.partner
            if partner is not None and not partner.twin_started:
                self._maybe_start_paired_twin(act, protocol, measured, ended=True)

    def _video_feed(self, bench, run_id: int, proc):
        """The camera's recording and analysis during the run (server/video_feed.py), or None."""
        rate = getattr(bench.config, "video_rate_hz", 0.0)
        if getattr(bench, "camera", None) is None or not rate:
            return None
        from server.video_feed import VideoFeed

        run = self.store.get_run(run_id)
        feed = VideoFeed(bench, self.store, run_id, self.settings.data_dir,
                         t_quench=lambda: getattr(proc, "_t_quench", None), rate_hz=rate,
                         camera_height_m=bench.config.camera_height_m,
                         lattice=run.lattice if run is not None else 30,
                         light_azimuth_deg=getattr(bench.config, "camera_light_azimuth_deg", None))
        feed.start()
        return feed

    def _maybe_start_paired_twin(self, act: _Active, protocol: QuenchProtocol, measured, ended: bool):
        twin = act.partner
        with self._lock:
            if twin.twin_started:
                return
            t = np.concatenate([m[0] for m in measured]) if measured else np.empty(0)
            g = np.concatenate([m[1] for m in measured]) if measured else np.empty(0)
            after = (t >= DRIVE_SKIP_S) & (t <= DRIVE_SKIP_S + DRIVE_WINDOW_S) & np.isfinite(g)
            window_done = t.size and t.max() >= DRIVE_SKIP_S + DRIVE_WINDOW_S
            if not window_done and not ended:
                return
            twin.twin_started = True
        if not after.any():
            self._finish(twin, "failed", "the bench run ended before it had measured Γ after the quench "
                                         f"(needs {DRIVE_SKIP_S + DRIVE_WINDOW_S} s); no drive for the twin")
            return
        gamma_f = float(np.median(g[after]))
        before = (t < 0) & (t >= -DRIVE_WINDOW_S) & np.isfinite(g)
        gamma0 = float(np.median(g[before])) if before.any() else protocol.gamma0
        segs = [s for s in protocol.segments]
        values = []
        for i, s in enumerate(segs):
            gam = gamma_f if i >= protocol.quench_index else gamma0
            values.append({"gamma": min(gam, 6.0), "f_hz": s.f_hz, "duration_s": s.duration_s})
        drive = {"segments": values, "quench_index": protocol.quench_index, "settle_s": protocol.settle_s,
                 "label": "bench-measured"}
        self.store.add_event(twin.run_id, None, "drive", {
            "source": f"bench run {act.run_id}", "gamma0": gamma0, "gamma_f": gamma_f,
            "window_s": [DRIVE_SKIP_S, DRIVE_SKIP_S + DRIVE_WINDOW_S]}, "service")
        self.store.set_run(twin.run_id, flush_first=False, protocol=drive)
        self._spawn(self._run_twin, twin, drive)

    # -- twin ---------------------------------------------------------------------------------------

    def _twin_spec(self, run, protocol: dict) -> dict:
        folder = Path(self.settings.data_dir) / "frames"
        folder.mkdir(parents=True, exist_ok=True)
        return {"run_id": run.id, "protocol": protocol, "lattice": run.lattice, "model": run.model,
                "preset": run.preset, "seed": run.seed, "frame_interval_s": TWIN_FRAME_INTERVAL_S,
                "frames_path": str(folder / f"run-{run.id}.frames"),
                "checkpoint_path": str(folder / f"run-{run.id}.checkpoint"),
                "numba_cache_dir": os.environ.get("NUMBA_CACHE_DIR"), "rdf_every": 10,
                "materials": dict(run.materials or {}),
                "threads": twin_threads(run.lattice, self.settings.max_twin_workers)}

    def _run_twin(self, act: _Active, protocol: dict) -> None:
        run_id = act.run_id
        while not self._twin_slots.acquire(timeout=0.2):
            if act.abort.is_set():
                self._finish(act, "aborted", None)
                return
        status, error, tau = "failed", None, None
        try:
            if act.abort.is_set():
                status = "aborted"
                return
            run = self.store.get_run(run_id)
            spec = self._twin_spec(run, protocol)
            out = self._mp.Queue()
            act.stop = self._mp.Event()
            from server.twin_worker import run_twin

            process = self._mp.Process(target=run_twin, args=(spec, out, act.stop),
                                       name=f"shakelab-twin-{run_id}", daemon=True)
            process.start()
            act.process = process
            self.store.set_run(run_id, flush_first=False, status="running", started_at=utcnow(),
                               frames_path=spec["frames_path"])
            done = None
            while done is None:
                try:
                    msg = out.get(timeout=0.25)
                except queue.Empty:
                    if process.is_alive():
                        continue
                    try:
                        msg = out.get(timeout=1.0)
                    except queue.Empty:
                        break
                if msg[0] == "done":
                    done = msg
                else:
                    self._twin_message(act, spec, msg)
            process.join(timeout=10)
            if done is None:
                error = f"the twin worker process ended without a result (exit code {process.exitcode})"
            else:
                _, status, error, tau = done
                if act.abort.is_set() and status != "failed":
                    status = "aborted"
        except Exception as exc:  # noqa: BLE001 - the run is marked failed with the reason
            error = f"{type(exc).__name__}: {exc}"
        finally:
            self._twin_slots.release()
            extra = {}
            if tau is not None:
                extra = {"tau_m_s": tau["value_s"], "tau_m_censored": bool(tau["censored"]),
                         "tau_m_lower_s": tau["lower_bound_s"]}
            self._finish(act, status, error, n_escaped=act.n_escaped, **extra)

    def _twin_message(self, act: _Active, spec: dict, msg: tuple) -> None:
        run_id = act.run_id
        kind = msg[0]
        if kind == "samples":
            _, name, t, v = msg
            self.store.append_samples(run_id, name, t, v)
        elif kind == "event":
            _, t_s, ev_kind, detail = msg
            self.store.add_event(run_id, t_s, ev_kind, detail, "twin")
            if ev_kind == "cube_escaped":
                act.n_escaped += 1
                self.store.update_run_batched(run_id, n_escaped=act.n_escaped)
            elif ev_kind == "melted":
                self.store.update_run_batched(run_id, tau_m_s=float(t_s), tau_m_censored=False,
                                              tau_m_lower_s=None)
        elif kind == "rdf":
            _, t_s, r, g = msg
            self.store.add_rdf(run_id, t_s, r, g)
        elif kind == "frame":
            _, k, t_s = msg
            self.store.add_frame(run_id, k, t_s, spec["frames_path"])
        elif kind == "compiling":
            self.store.update_run_batched(run_id, progress={"t_s": None, "t_end_s": None, "rtf": None,
                                                            "eta_s": None, "message": msg[1],
                                                            "compiling": True})
        elif kind == "progress":
            _, t_s, t_end_s, rtf = msg
            now = time.monotonic()
            if act.clock is None:
                act.clock = (t_s, now)
            # the rate since the first report: the kernels' compilation, before it, does not count
            t_a, wall_a = act.clock
            if now - wall_a > 0.5 and t_s > t_a:
                rtf = (t_s - t_a) / (now - wall_a)
            eta = max(0.0, (t_end_s - t_s) / rtf) if rtf and rtf > 0 and t_s > t_a else None
            self.store.update_run_batched(run_id, progress={"t_s": t_s, "t_end_s": t_end_s, "rtf": rtf,
                                                            "eta_s": eta})

    # -- ending, aborting, marking ------------------------------------------------------------------

    def _finish(self, act: _Active, status: str, error: str | None, **extra) -> None:
        if self._shutting_down and status in ("aborted", "failed") and act.abort.is_set():
            status, error = "interrupted", "the service was shut down while this run was active"
        try:
            self.store.set_run(act.run_id, status=status, error=error, ended_at=utcnow(), **extra)
        finally:
            with self._lock:
                self._active.pop(act.run_id, None)
            act.done.set()

    def abort(self, run_id: int, wait_s: float = ABORT_WAIT_S) -> None:
        """Stop a run (and its partner, for a pair); waits until it has ended, up to ``wait_s``."""
        with self._lock:
            act = self._active.get(run_id)
        if act is None:
            return
        acts = [act] + ([act.partner] if act.partner is not None else [])
        for a in acts:
            a.signal_stop()
        for a in acts:
            if a.role == "twin" and a.partner is not None:
                with self._lock:  # a paired twin still waiting for its drive never starts now
                    never_started, a.twin_started = not a.twin_started, True
                if never_started:
                    self._finish(a, "aborted", None)
        for a in acts:
            a.done.wait(wait_s)

    def mark(self, run_id: int, kind: str, t_s: float | None, text: str):
        """An operator's mark; "melted" sets τ_m and "cube_escaped" counts an escape."""
        ev = self.store.add_event_now(run_id, t_s, kind, {"text": text} if text else None, "operator")
        run = self.store.get_run(run_id)
        if kind == "cube_escaped":
            self.store.set_run(run_id, flush_first=False, n_escaped=(run.n_escaped or 0) + 1)
            with self._lock:
                act = self._active.get(run_id)
            if act is not None:
                act.n_escaped += 1
        elif kind == "melted" and t_s is not None and run.tau_m_s is None and math.isfinite(t_s):
            self.store.set_run(run_id, flush_first=False, tau_m_s=float(t_s), tau_m_censored=False,
                               tau_m_lower_s=None)
        return ev

    def escape_withdrawn(self, run_id: int) -> None:
        """An operator's ``cube_escaped`` mark of a run was withdrawn (server.marks): a live run counts
        one escape fewer from now on."""
        with self._lock:
            act = self._active.get(run_id)
            if act is not None and act.n_escaped > 0:
                act.n_escaped -= 1

    def _ask_operator(self, act: _Active, message: str) -> bool:
        """Block the procedure until the operator answers (``POST /api/runs/{id}/confirm``) or the run
        is aborted. The question is an ``operator_asked`` event and ``progress.awaiting_operator``."""
        answer = threading.Event()
        act.pending = {"message": message, "answer": answer, "ok": False}
        self.store.add_event(act.run_id, None, "operator_asked", {"text": message}, "bench")
        self.store.flush()
        run = self.store.get_run(act.run_id)
        progress = dict((run.progress or {}) if run is not None else {})
        self.store.set_run(act.run_id, flush_first=False, progress=dict(progress, awaiting_operator=message))
        try:
            while not answer.wait(0.2):
                if act.abort.is_set():
                    return False
            return bool(act.pending["ok"])
        finally:
            act.pending = None
            progress.pop("awaiting_operator", None)
            self.store.update_run_batched(act.run_id, progress=progress)

    def answer_operator(self, run_id: int, ok: bool):
        """The operator's answer to the question a bench run waits on; raises NothingToConfirm."""
        with self._lock:
            act = self._active.get(run_id)
            pending = act.pending if act is not None else None
            if pending is None or pending["answer"].is_set():
                raise NothingToConfirm(f"run {run_id} is not waiting for an operator's confirmation")
            pending["ok"] = bool(ok)
        ev = self.store.add_event_now(run_id, None, "operator_answered",
                                      {"text": pending["message"], "ok": bool(ok)}, "operator")
        pending["answer"].set()
        return ev

    def _saw_bench(self, identities: dict | None, error: str | None) -> None:
        self._bench_seen = {"connected": error is None, "identities": identities, "error": error,
                            "checked_at": utcnow()}

    def bench_status(self) -> dict:
        """The bench as last seen, without opening it: opening the bench here (and closing it, which
        makes it safe) could switch off the outputs of a run starting at that moment. ``connected`` is
        True while a run holds it or when it last opened, False when it last failed to open (``error``
        says why), None when it was not opened since the service started; ``checked_at`` says when."""
        with self._lock:
            busy = self._bench_run
            seen = dict(self._bench_seen)
        if busy is not None and seen["connected"] is None:
            seen["connected"] = True  # the run holding it is opening it now
        return {"kind": self.settings.bench, "busy_run_id": busy, **seen}

    def shutdown(self, wait_s: float = 10.0) -> None:
        """Stop every active run (they end ``interrupted``, bench left safe)."""
        with self._lock:
            self._shutting_down = True
            acts = list(self._active.values())
        for a in acts:
            a.signal_stop()
        for a in acts:
            never_started = False
            if a.role == "twin" and a.partner is not None:
                with self._lock:
                    never_started, a.twin_started = not a.twin_started, True
            if never_started or not a.done.wait(wait_s):
                self._finish(a, "interrupted", "the service was shut down while this run was active")


def warm_twin_kernels() -> float:
    """Compile (or load) the twin's numba kernels and the observables' for a small one-thread scene in
    this process, so that worker processes started later find them in numba's on-disk cache.
    Returns the seconds it took (long only on a cold cache)."""
    from server.twin_worker import rdf_range
    from twin.engine import Simulation
    from twin.observables import EscapeTracker, LayerObservables
    from twin.scene import Scene

    t0 = time.perf_counter()
    protocol = QuenchProtocol.quench(1.68, 3.5, prep_s=0.0, f_hz=60.0, duration_s=0.002)
    frames = []
    sim = Simulation(Scene(lattice=(3, 3)), protocol, seed=0, frame_interval_s=0.001, on_frame=frames.append,
                     threads=1)
    sim.run()
    sim._new_pairs()  # the neighbour list's rebuild (carry_history), which a run this short never reaches
    first = frames[0]
    obs = LayerObservables(side=first.side, box=first.box, r_max=rdf_range(first.side, first.box))
    tracker = EscapeTracker(side=first.side)
    for fr in frames:
        tracker.update(fr, obs.compute(fr))
    return time.perf_counter() - t0


GAMMA_FLAGS = ("gap", "overflow", "clipped", "aliasing", "too_few_samples")
"""Bits of the ``gamma_flags`` series (bit i set: flag GAMMA_FLAGS[i]; bit 7: ``f_mismatch``, the
fitted frequency off the commanded one, or any other flag not listed here). The series holds only
windows with at least one flag; see drivers.gamma for their meaning (docs/api.md)."""


def flag_bits(flags) -> int:
    bits = 0
    for f in flags or ():
        bits |= 1 << GAMMA_FLAGS.index(f) if f in GAMMA_FLAGS else 1 << 7
    return bits


__all__ = ["BenchBusy", "NothingToConfirm", "RunManager", "GAMMA_FLAGS", "warm_twin_kernels"]
