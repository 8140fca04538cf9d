"""The twin's orchestrator: runs a quench protocol on a scene and hands out frames.

    from twin.scene import Scene
    from twin.engine import Simulation
    from drivers.protocol import QuenchProtocol
    sim = Simulation(Scene(lattice=(10, 10)), QuenchProtocol.quench(1.68, 3.5, prep_s=0, f_hz=60,
                     duration_s=2.0), seed=0, frames_path="run.frames", on_frame=print)
    sim.run()

The engine owns the state arrays; the numba kernels in twin/kernels/ advance them. It emits a Frame
every ``frame_interval_s`` (rounded to whole steps), polls ``should_stop`` between chunks of at most
~0.2 s wall time, writes checkpoints from which ``Simulation.resume`` continues the identical
trajectory, and stops with ``NumericalInstability`` when the numbers go wrong.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np

from drivers.protocol import QuenchProtocol, plate_state
from twin import kernels as K
from twin.frame import Frame
from twin.frames import FrameWriter, load_checkpoint, save_checkpoint
from twin.kernels.integrate import STATUS_BAD, STATUS_REBUILD, advance, forces, poses
from twin.kernels.neighbours import build_pairs, carry_history, pairs_of_cubes
from twin.scene import CubeState, Scene
from twin.shapes import check_model
from twin.stability import StepBound, step_bound

OVERLAP_LIMIT = 0.5
"""An overlap beyond this fraction of r_s (0.05 d) is taken for a numerical failure."""
SPEED_LIMIT_M_S = 5.0
"""A cube faster than this (m/s; ~30× the fastest plate at Γ = 6, 60 Hz) means energy is growing."""
SKIN = 0.3
"""Neighbour-list skin as a fraction of d. The cut-off 2 (√3 h + r_s) + skin = 1.89 d still leaves out
the lattice's neighbours at 2 d, and hopping cubes (which count as moving) trigger a rebuild a third as
often as with 0.1 d (hot 30 × 30 on 2 threads: 4.4-4.9e6 against 3.7-4.1e6 cube-steps/s, one noisy
round side by side). Listed pairs that do not touch add exact zeros: the skin does not change a
trajectory."""
PARALLEL_MIN_CUBES = 64
"""Below this many cubes the serial kernels run: starting threads would cost more than they save."""


class NumericalInstability(RuntimeError):
    """The integration went wrong; the message names the likely cause and the step to use."""


class StepTooLarge(ValueError):
    """A time step beyond the stability bound was requested without ``force_dt``."""


@dataclass
class RunSummary:
    t_s: float
    """Time reached, s from the quench."""
    steps: int
    stopped: bool
    """True when should_stop ended the run early."""
    max_overlap_m: float
    wall_s: float


CHECKPOINT_ARRAYS = ("pos", "vel", "quat", "omg", "frc", "trq", "whist", "wov", "ref", "pairs", "vhist",
                     "ekey", "ehist", "pact", "pov", "ov_past")
"""The engine's state arrays in a checkpoint (with ``step`` and ``frames_written``)."""


class Simulation:
    """A twin run: ``scene`` under ``protocol`` (drivers.protocol.QuenchProtocol), from ``seed``.

    dt                 time step, s; None: the recommended step of twin.stability for the materials
    force_dt           accept a dt beyond the stability bound (for stability tests)
    frame_interval_s   time between frames, s (rounded to whole steps)
    on_frame           callback(Frame) for every frame (the first at the protocol's start)
    frames_path        frame file to write (twin.frames), or None
    checkpoint_path    checkpoint file, written every ``checkpoint_interval_s`` and at the end
    checkpoint_extra   callable() → {name: array} saved with every checkpoint (the state of whatever
                       reads the frames, so that it resumes with the engine; names must not be the
                       engine's own)
    initial            a CubeState to start from instead of the study's lattice
    threads            numba threads (None: numba's default, all cores)
    """

    def __init__(self, scene: Scene, protocol: QuenchProtocol, seed: int = 0, dt: float | None = None,
                 frame_interval_s: float = 0.02, on_frame: Callable[[Frame], None] | None = None,
                 frames_path: str | os.PathLike | None = None,
                 checkpoint_path: str | os.PathLike | None = None,
                 checkpoint_interval_s: float = 1.0, initial: CubeState | None = None,
                 force_dt: bool = False, threads: int | None = None,
                 checkpoint_extra: Callable[[], dict[str, np.ndarray]] | None = None,
                 _resume: dict | None = None):
        if not isinstance(scene, Scene):
            raise TypeError(f"scene: need a twin.scene.Scene, got {type(scene).__name__}")
        if not isinstance(protocol, QuenchProtocol):
            raise TypeError(f"protocol: need a drivers.protocol.QuenchProtocol, got "
                            f"{type(protocol).__name__}")
        if not (isinstance(seed, (int, np.integer)) and seed >= 0):
            raise ValueError(f"seed={seed!r}: must be an integer ≥ 0")
        if not frame_interval_s > 0:
            raise ValueError(f"frame_interval_s={frame_interval_s}: must be > 0 s")
        if threads is not None and not 1 <= threads <= numba.config.NUMBA_NUM_THREADS:
            raise ValueError(f"threads={threads}: allowed 1..{numba.config.NUMBA_NUM_THREADS}")
        self.scene = scene
        self.protocol = protocol
        self.seed = int(seed)
        self.materials = mat = scene.materials
        self.bound: StepBound = step_bound(mat)
        if dt is None:
            dt = self.bound.dt_recommended
        if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt={dt!r}: must be a positive number of seconds")
        if dt > self.bound.dt_bound and not force_dt:
            raise StepTooLarge(f"dt={dt:.3g} s exceeds the stability bound: {self.bound.describe()}. "
                               "Use a smaller dt, or force_dt=True to run it anyway.")
        self.dt = float(dt)
        self.threads = threads
        n_cubes = scene.n if initial is None else initial.n
        self.parallel = threads != 1 and n_cubes >= PARALLEL_MIN_CUBES
        self.on_frame = on_frame
        self.frames_path = frames_path
        self.checkpoint_path = checkpoint_path
        self.checkpoint_interval_s = checkpoint_interval_s
        self.checkpoint_extra = checkpoint_extra
        self.steps_per_frame = max(1, int(round(frame_interval_s / self.dt)))
        self.frame_interval_s = self.steps_per_frame * self.dt
        self.t_origin = protocol.t_start
        self.table = protocol.plate().table()
        self.prm = self._params()
        self._cutoff = 2.0 * (math.sqrt(3.0) * mat.half_core + mat.r_s) + SKIN * mat.side_m

        n = scene.n if initial is None else initial.n
        if _resume is not None:
            n = _resume["pos"].shape[0]
        self.flags = np.zeros(n, dtype=np.int64)
        if _resume is None:
            state = initial if initial is not None else scene.initial_state(self.seed)
            if state.n != n:
                raise ValueError("initial state: cube count differs from the scene")
            self.pos = state.positions.copy()
            self.vel = state.velocities.copy()
            self.quat = state.orientations.copy()
            self.omg = state.angular_velocities.copy()
            self.frc = np.zeros((n, 3))
            self.trq = np.zeros((n, 3))
            self.whist = np.zeros((n, K.WALL_SLOTS, 3))
            self.wact = np.zeros(n, dtype=np.int64)
            self.wov = np.zeros(n)
            self.step = 0
            self.frames_written = 0
            self.ov_past = np.zeros(1)
            self.R = np.empty((n, 3, 3))
            self.ext = np.empty((n, 3))
            poses(self.quat, self.R, self.ext, self.prm)
            self._new_pairs(carry=False)
        else:
            a = _resume
            for name in CHECKPOINT_ARRAYS:
                setattr(self, name, np.ascontiguousarray(a[name]))
            # which wall slots touch: those with a history (clearing a zero history changes nothing)
            slots = (self.whist != 0.0).any(axis=2).astype(np.int64)
            self.wact = (slots << np.arange(K.WALL_SLOTS, dtype=np.int64)).sum(axis=1)
            self.step = int(a["step"][0])
            self.frames_written = int(a["frames_written"][0])
            n = self.pos.shape[0]
            self.R = np.empty((n, 3, 3))
            self.ext = np.empty((n, 3))
            poses(self.quat, self.R, self.ext, self.prm)
            # a fresh list: the checkpoint's may have been built with another skin (older versions)
            self._new_pairs()
        self.n = n
        self.wen = np.zeros(n)
        self._out = np.zeros(3)
        self.floor_z = plate_state(self.table, self.t)[0]
        if _resume is None:
            self._with_threads(self._initial_forces)
        self._writer: FrameWriter | None = None

    # ----------------------------------------------------------------- set-up
    def _params(self) -> np.ndarray:
        m = self.materials
        sc = self.scene
        prm = np.zeros(K.N_PRM)
        prm[K.P_H] = m.half_core
        prm[K.P_RS] = m.r_s
        prm[K.P_KN] = m.k_n
        prm[K.P_KT] = m.k_t
        prm[K.P_GN_CUBE] = m.damping_cube
        prm[K.P_GT_CUBE] = m.damping_t_cube
        prm[K.P_MU_CUBE] = m.friction_cube
        prm[K.P_GN_WALL] = m.damping_wall
        prm[K.P_KT_WALL] = m.k_t_wall
        prm[K.P_GT_WALL] = m.damping_t_wall
        prm[K.P_MU_WALL] = m.friction_wall
        if m.shared_contacts:
            prm[K.P_SHARE_CUBE] = m.cube_contacts_face
            prm[K.P_SHARE_WALL] = m.wall_contacts_flat
        prm[K.P_MASS] = m.mass_kg
        prm[K.P_INERTIA] = m.inertia
        prm[K.P_LX], prm[K.P_LY] = sc.box
        prm[K.P_GX], prm[K.P_GY], prm[K.P_GZ] = sc.gravity
        prm[K.P_WALLS] = 1.0 if sc.walls else 0.0
        prm[K.P_MODEL] = check_model(sc.model)
        # a step that carries a cube at the speed limit past the overlap limit enters contacts too deep
        # to be resolved: refused even when forced (dt ≥ 50 µs for the study's cubes)
        if SPEED_LIMIT_M_S * self.dt >= OVERLAP_LIMIT * m.r_s:
            raise StepTooLarge(f"dt={self.dt:.3g} s: a cube at the speed limit would move "
                               f"{SPEED_LIMIT_M_S * self.dt:.3g} m in one step, beyond the overlap limit "
                               f"{OVERLAP_LIMIT * m.r_s:.3g} m; use dt < "
                               f"{OVERLAP_LIMIT * m.r_s / SPEED_LIMIT_M_S:.3g} s")
        # rebuild before any cube has moved skin/2: leave room for one more step at the speed limit
        prm[K.P_REBUILD] = 0.5 * SKIN * m.side_m - SPEED_LIMIT_M_S * self.dt
        prm[K.P_VLIM] = SPEED_LIMIT_M_S
        prm[K.P_OVLIM] = OVERLAP_LIMIT * m.r_s
        prm[K.P_FADE0] = 0.02
        prm[K.P_FADE1] = m.r_s / (2.0 * m.half_core)
        return prm

    def _alloc_pair_scratch(self) -> None:
        p = self.pairs.shape[0]
        self.pf = np.zeros((p, 3))
        self.pti = np.zeros((p, 3))
        self.ptj = np.zeros((p, 3))
        self.pen = np.zeros(p)
        self.nb_start, self.nb_entry = pairs_of_cubes(self.pairs, self.pos.shape[0])

    def _new_pairs(self, carry: bool = True) -> None:
        lx, ly = self.scene.box
        pairs = build_pairs(self.pos, self._cutoff, lx, ly)
        p = pairs.shape[0]
        vhist = np.zeros((p, K.VERTEX_SLOTS, 3))
        ekey = np.full((p, K.EDGE_SLOTS), -1, dtype=np.int64)
        ehist = np.zeros((p, K.EDGE_SLOTS, 3))
        pact = np.zeros(p, dtype=np.int64)
        pov = np.zeros(p)
        if carry:
            carry_history(self.pairs, pairs, self.pos.shape[0], self.vhist, self.ekey, self.ehist,
                          self.pact, vhist, ekey, ehist, pact)
            if self.pov.size:
                self.ov_past[0] = max(self.ov_past[0], float(self.pov.max()))
        self.pairs, self.vhist, self.ekey, self.ehist, self.pact, self.pov = (
            pairs, vhist, ekey, ehist, pact, pov)
        self.ref = self.pos.copy()
        self._alloc_pair_scratch()

    def _with_threads(self, fn, *args):
        if self.threads is None:
            return fn(*args)
        before = numba.get_num_threads()
        numba.set_num_threads(self.threads)
        try:
            return fn(*args)
        finally:
            numba.set_num_threads(before)

    def _initial_forces(self) -> None:
        self.floor_z = forces(self.t, self.dt, self.pos, self.vel, self.omg, self.frc, self.trq,
                              self.R, self.ext, self.pairs, self.nb_start, self.nb_entry, self.vhist,
                              self.ekey, self.ehist, self.pact, self.pf, self.pti, self.ptj, self.pov,
                              self.pen, self.whist, self.wact, self.wov, self.wen,
                              self.prm, self.table, self.flags)

    # ----------------------------------------------------------------- state
    @property
    def t(self) -> float:
        """Current time, s from the quench."""
        return self.t_origin + self.step * self.dt

    @property
    def max_overlap_m(self) -> float:
        """Largest overlap seen so far (cube–cube or cube–wall), m."""
        return max(float(self.pov.max()) if self.pov.size else 0.0, float(self.ov_past[0]),
                   float(self.wov.max()))

    def frame(self) -> Frame:
        return Frame(t=self.t, positions=self.pos.copy(), orientations=self.quat.copy(),
                     floor_z=float(self.floor_z), side=self.materials.side_m, box=self.scene.box,
                     velocities=self.vel.copy(), angular_velocities=self.omg.copy())

    def energy(self) -> dict[str, float]:
        """Kinetic, gravitational (relative to z = 0, along the scene's gravity) and elastic energy, J,
        at the current step (elastic: springs of the last force evaluation)."""
        m = self.materials
        g = np.asarray(self.scene.gravity)
        kin = 0.5 * m.mass_kg * float((self.vel**2).sum()) + 0.5 * m.inertia * float((self.omg**2).sum())
        pot = -m.mass_kg * float((self.pos @ g).sum())
        el = float(self.pen.sum() + self.wen.sum())
        return {"kinetic": kin, "gravity": pot, "elastic": el, "total": kin + pot + el}

    # ----------------------------------------------------------------- running
    def run(self, until: float | None = None, should_stop: Callable[[], bool] = lambda: False,
            on_progress: Callable[[float, float, float], None] | None = None) -> RunSummary:
        """Advance to time ``until`` (s from the quench; default: the protocol's end)."""
        t_end = self.protocol.t_end if until is None else float(until)
        if not math.isfinite(t_end):
            raise ValueError(f"until={until!r}: must be a finite time in s")
        end_step = int(math.floor((t_end - self.t_origin) / self.dt + 1e-9))
        wall0 = time.perf_counter()
        sim0 = self.t
        self._open_frames()
        if self.step == 0 and self.frames_written == 0:
            self._emit_frame()
        next_ckpt = self.t + self.checkpoint_interval_s
        chunk = 50
        stopped = False
        last_progress = wall0
        try:
            while self.step < end_step:
                if should_stop():
                    stopped = True
                    break
                to_frame = self.steps_per_frame - (self.step % self.steps_per_frame)
                n = min(chunk, to_frame, end_step - self.step)
                c0 = time.perf_counter()
                done = self._with_threads(self._advance, n)
                elapsed = time.perf_counter() - c0
                if done == n and elapsed > 0:
                    # aim for ~0.1 s of wall time per chunk: should_stop answers within ~0.2 s
                    chunk = int(min(max(chunk * min(2.0, 0.1 / elapsed), 10), 200000))
                if self.step % self.steps_per_frame == 0:
                    self._emit_frame()
                    if self.checkpoint_path is not None and self.t >= next_ckpt - 0.5 * self.dt:
                        self.save_checkpoint(self.checkpoint_path)
                        next_ckpt = self.t + self.checkpoint_interval_s
                now = time.perf_counter()
                if on_progress is not None and (now - last_progress > 0.2 or self.step >= end_step):
                    rtf = (self.t - sim0) / (now - wall0) if now > wall0 else 0.0
                    on_progress(self.t, t_end, rtf)
                    last_progress = now
            if self.checkpoint_path is not None:
                self.save_checkpoint(self.checkpoint_path)
        finally:
            if self._writer is not None:
                self._writer.close()
                self._writer = None
        wall = time.perf_counter() - wall0
        if on_progress is not None:
            on_progress(self.t, t_end, (self.t - sim0) / wall if wall > 0 else 0.0)
        return RunSummary(self.t, self.step, stopped, self.max_overlap_m, wall)

    def _advance(self, n: int) -> int:
        """n steps (fewer if the neighbour list must be rebuilt); raises NumericalInstability."""
        done_total = 0
        while done_total < n:
            advance(n - done_total, self.step, self.t_origin, self.dt, self.pos, self.vel, self.quat,
                    self.omg, self.frc, self.trq, self.R, self.ext, self.ref, self.pairs, self.nb_start,
                    self.nb_entry, self.vhist, self.ekey, self.ehist, self.pact, self.pf, self.pti,
                    self.ptj, self.pov, self.pen, self.whist, self.wact, self.wov,
                    self.wen, self.prm, self.table, self.flags, self._out,
                    numba.get_num_threads() if self.parallel else 0)
            done, status, zf = int(self._out[0]), int(self._out[1]), self._out[2]
            self.step += done
            done_total += done
            self.floor_z = zf
            self._check(status)
            if status == STATUS_REBUILD:
                self._new_pairs()
        return done_total

    def _check(self, status: int) -> None:
        rs = self.materials.r_s
        limit = OVERLAP_LIMIT * rs
        ov = self.max_overlap_m
        advice = (f"Use a smaller dt (now {self.dt:.3g} s; {self.bound.describe()}) or a stiffer k_n "
                  f"with a correspondingly smaller dt.")
        if status == STATUS_BAD or not np.isfinite(self.pos).all():
            bad = np.where(self.flags == STATUS_BAD)[0]
            which = f"cube {bad[0]}" if bad.size else "a cube"
            raise NumericalInstability(
                f"t = {self.t:.6f} s: {which} became NaN or faster than {SPEED_LIMIT_M_S} m/s — the "
                f"energy is growing, the integration is unstable. {advice}")
        if ov > limit:
            raise NumericalInstability(
                f"t = {self.t:.6f} s: overlap {ov * 1e6:.1f} µm exceeds {OVERLAP_LIMIT} r_s = "
                f"{limit * 1e6:.0f} µm — contacts too soft for the impact speeds or the step too "
                f"large for the stiffness. {advice}")

    # ----------------------------------------------------------------- output
    def _open_frames(self) -> None:
        if self.frames_path is None or self._writer is not None:
            return
        meta = {"scene": self.scene.to_dict(), "protocol": self.protocol.to_dict(), "seed": self.seed,
                "dt": self.dt, "frame_interval_s": self.frame_interval_s}
        self._writer = FrameWriter(self.frames_path, self.pos.shape[0], self.materials.side_m,
                                   self.scene.box, meta=meta, keep=self.frames_written)

    def _emit_frame(self) -> None:
        fr = self.frame()
        if self._writer is not None:
            self._writer.append(fr)
        self.frames_written += 1
        if self.on_frame is not None:
            self.on_frame(fr)

    def save_checkpoint(self, path: str | os.PathLike) -> None:
        """Everything needed to continue the identical trajectory (state, neighbour list, contact
        histories, step count)."""
        meta = {"scene": self.scene.to_dict(), "protocol": self.protocol.to_dict(), "seed": self.seed,
                "dt": self.dt, "frame_interval_s": self.frame_interval_s,
                "checkpoint_interval_s": self.checkpoint_interval_s}
        arrays = {name: getattr(self, name) for name in CHECKPOINT_ARRAYS}
        arrays["step"] = np.array([self.step])
        arrays["frames_written"] = np.array([self.frames_written])
        if self.checkpoint_extra is not None:
            extra = self.checkpoint_extra()
            clash = sorted(set(extra) & set(arrays))
            if clash:
                raise ValueError(f"checkpoint_extra: {clash} are the engine's own checkpoint arrays")
            arrays.update(extra)
        save_checkpoint(path, meta, arrays)

    @classmethod
    def resume(cls, checkpoint_path: str | os.PathLike, on_frame: Callable[[Frame], None] | None = None,
               frames_path: str | os.PathLike | None = None,
               new_checkpoint_path: str | os.PathLike | None = None, threads: int | None = None,
               protocol: QuenchProtocol | None = None,
               checkpoint_extra: Callable[[], dict[str, np.ndarray]] | None = None) -> Simulation:
        """Continue a run from its checkpoint. The frame file (if given) is cut back to the frames the
        checkpoint had written and continued; checkpoints go on to ``new_checkpoint_path`` (default:
        the same file)."""
        meta, arrays = load_checkpoint(checkpoint_path)
        scene = Scene.from_dict(meta["scene"])
        proto = protocol or QuenchProtocol.from_dict(meta["protocol"])
        return cls(scene, proto, seed=meta["seed"], dt=meta["dt"],
                   frame_interval_s=meta["frame_interval_s"],
                   on_frame=on_frame, frames_path=frames_path,
                   checkpoint_path=new_checkpoint_path or checkpoint_path,
                   checkpoint_interval_s=meta["checkpoint_interval_s"], force_dt=True, threads=threads,
                   checkpoint_extra=checkpoint_extra, _resume=arrays)
