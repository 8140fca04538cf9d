"""The single-cube reference scenes of the speed–accuracy study (issue 8) and what each one measures,
and the 4-cube box of the energy-conservation check (:func:`tumbling_box`).

    from twin.accuracy_scenes import measure_drop, SCENES
    res = measure_drop(settings)            # settings: twin.presets.Settings (k_n, dt, model)
    res.values["restitution"], res.steps, res.wall_s

Scenes (one cube, no walls, a floor that moves as drivers.protocol says, initial v = ω = 0 so the runs
are deterministic):

1. ``drop``     the cube falls flat from 2 mm (gap between its vertex spheres and the floor) onto a still
                floor. Observables: ``restitution`` √(h₁/h₀) from the rebound apex (independent of the
                step), ``contact_time`` (s, the time its vertex spheres overlap the floor), ``peak_overlap``
                (m, the engine's largest overlap).
2. ``incline``  gravity tilted by θ about y (an inclined floor); μ_w = 0.2, so the friction angle is
                11.3°. Below it (θ = 8°): ``creep`` (mean downhill speed over 0.05–0.15 s, m/s, ideally 0).
                Above it (θ = 16°): ``slide_accel`` (m/s², least-squares parabola over 0.05–0.15 s; a rigid
                block gives g (sin θ − μ cos θ)).
3. ``plate``    the cube on the floor shaken at 60 Hz. Γ = 1.2: ``takeoff_phase`` (rad, plate phase ωt mod
                2π at which the cube leaves the floor, mean over the hops after 0.1 s; a rigid contact
                gives asin(1/Γ) = 0.985). Γ = 3.5: hop heights (apex of the cube's lowest point above the
                plate's mean level, m) over 0.1–1.5 s from two
                starting heights (0 and 1 mm), summarised as ``hop_mean`` and compared as a
                distribution (Kolmogorov–Smirnov distance) with its sampling error.

Every function returns a :class:`SceneResult` holding the observables, the steps and wall time it cost
(first numba compile excluded: the engine's kernels are cached on disk) and the raw hop samples where
there are any.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drivers.protocol import G, QuenchProtocol
from twin.engine import Simulation
from twin.scene import CubeState, Materials, Scene, cubes_at
from twin.shapes import vertices

DROP_GAP_M = 2e-3
"""Initial gap between the cube's lowest point and the floor in the drop scene, m."""
INCLINE_BELOW_DEG = 8.0
INCLINE_ABOVE_DEG = 16.0
PLATE_F_HZ = 60.0
GAMMA_TAKEOFF = 1.2
GAMMA_HOPS = 3.5
HOP_WINDOW_S = (0.1, 1.5)
HOP_START_GAPS_M = (0.0, 1e-3)
"""Initial gaps of the hop realizations, m: two starts, so the distribution is not one orbit's."""
TAKEOFF_WINDOW_S = (0.1, 0.2)
INCLINE_WINDOW_S = (0.05, 0.15)
OPEN_BOX_M = (1.0, 1.0)
"""Box of the single-cube scenes (no walls): wide enough that nothing reaches its edge."""


def tumbling_box(seed: int = 3) -> tuple[Scene, CubeState]:
    """The energy-conservation scene (twin issue): 4 cubes tumbling in a closed 3.2 d box under gravity,
    ε = 1 and μ = 0 everywhere, random velocities (≤ 0.3 m/s) and spins (≤ 40 rad/s) from ``seed``
    (the test's is 3)."""
    d = Materials().side_m
    mat = Materials(restitution_wall=1.0, restitution_cube=1.0, friction_wall=0.0, friction_cube=0.0)
    scene = Scene(lattice=(2, 2), materials=mat, box_m=(3.2 * d, 3.2 * d))
    rng = np.random.default_rng(seed)
    pos = [[1.0 * d, 1.0 * d, 1.0 * d], [2.2 * d, 1.0 * d, 1.2 * d], [1.0 * d, 2.2 * d, 1.4 * d],
           [2.2 * d, 2.2 * d, 1.6 * d]]
    state = cubes_at(pos, velocities=rng.uniform(-0.3, 0.3, (4, 3)),
                     angular_velocities=rng.uniform(-40, 40, (4, 3)))
    return scene, state


@dataclass
class SceneResult:
    scene: str
    values: dict[str, float]
    steps: int
    wall_s: float
    samples: dict[str, list[float]] = field(default_factory=dict)


def _bottom_gap(frame_pos: np.ndarray, quat: np.ndarray, floor_z: float, h: float, r_s: float) -> float:
    """Height of the cube's lowest vertex sphere above the floor, m (negative: overlap)."""
    w, x, y, z = quat
    # third row of the rotation matrix: the z component of each body vertex in the lab
    rz = np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])
    lowest = float((vertices(h) @ rz).min())
    return float(frame_pos[2]) + lowest - r_s - floor_z


class _Recorder:
    """Collects (t, gap, bottom z, floor z) of cube 0 at every frame."""

    def __init__(self, h: float, r_s: float):
        self.h, self.r_s = h, r_s
        self.t: list[float] = []
        self.gap: list[float] = []
        self.bottom: list[float] = []
        self.x: list[float] = []

    def __call__(self, fr) -> None:
        g = _bottom_gap(fr.positions[0], fr.orientations[0], fr.floor_z, self.h, self.r_s)
        self.t.append(fr.t)
        self.gap.append(g)
        self.bottom.append(g + fr.floor_z)
        self.x.append(float(fr.positions[0, 0]))

    def arrays(self):
        return (np.array(self.t), np.array(self.gap), np.array(self.bottom), np.array(self.x))


def _scene(settings, height_d: float = 0.5 + 1e-6, gravity=(0.0, 0.0, -G)) -> Scene:
    return settings.scene(Scene(lattice=(1, 1), walls=False, box_m=OPEN_BOX_M, v0_m_s=0.0, w0_rad_s=0.0,
                                height=height_d, gravity=gravity))


def _run(settings, scene: Scene, protocol: QuenchProtocol, frame_interval_s: float):
    mat = scene.materials
    rec = _Recorder(mat.half_core, mat.r_s)
    sim = Simulation(scene, protocol, seed=0, dt=settings.dt_for(scene.materials), threads=1,
                     frame_interval_s=frame_interval_s, on_frame=rec, force_dt=settings.force_dt)
    summary = sim.run()
    return rec, sim, summary


def _crossings(t: np.ndarray, y: np.ndarray, rising: bool) -> np.ndarray:
    """Times where y crosses 0 upwards (rising) or downwards, linearly interpolated."""
    a, b = y[:-1], y[1:]
    idx = np.where((a <= 0) & (b > 0))[0] if rising else np.where((a > 0) & (b <= 0))[0]
    frac = -a[idx] / (b[idx] - a[idx])
    return t[idx] + frac * (t[idx + 1] - t[idx])


def measure_drop(settings) -> SceneResult:
    """Scene 1: restitution, contact time (s) and peak overlap (m) of a flat drop from 2 mm."""
    base = _scene(settings)
    d = base.materials.side_m
    scene = _scene(settings, height_d=0.5 + DROP_GAP_M / d)
    fall = math.sqrt(2 * DROP_GAP_M / G)
    # to the first rebound's apex (ε = 0.8 rises 0.8 of the fall time) and a little beyond
    proto = QuenchProtocol.quench(0.0, 0.0, prep_s=0, f_hz=PLATE_F_HZ, duration_s=1.9 * fall)
    rec, sim, summ = _run(settings, scene, proto, frame_interval_s=2.5e-6)
    t, gap, _, _ = rec.arrays()
    down = _crossings(t, gap, rising=False)
    up = _crossings(t, gap, rising=True)
    if down.size < 1 or up.size < 1 or up[0] <= down[0]:
        raise RuntimeError("drop: the cube did not bounce off the floor")
    after = t > up[0]
    apex = float(gap[after].max())
    h0 = DROP_GAP_M
    vals = {"restitution": math.sqrt(max(apex, 0.0) / h0), "contact_time": float(up[0] - down[0]),
            "peak_overlap": float(summ.max_overlap_m)}
    return SceneResult("drop", vals, summ.steps, summ.wall_s)


def _incline(settings, theta_deg: float) -> tuple[np.ndarray, np.ndarray, int, float]:
    th = math.radians(theta_deg)
    grav = (G * math.sin(th), 0.0, -G * math.cos(th))
    scene = _scene(settings, gravity=grav)
    proto = QuenchProtocol.quench(0.0, 0.0, prep_s=0, f_hz=PLATE_F_HZ, duration_s=INCLINE_WINDOW_S[1])
    rec, sim, summ = _run(settings, scene, proto, frame_interval_s=1e-3)
    t, _, _, x = rec.arrays()
    sel = (t >= INCLINE_WINDOW_S[0] - 1e-9) & (t <= INCLINE_WINDOW_S[1] + 1e-9)
    return t[sel], x[sel], summ.steps, summ.wall_s


def measure_incline(settings) -> SceneResult:
    """Scene 2: creep speed below the friction angle (m/s) and sliding acceleration above it (m/s²)."""
    t1, x1, s1, w1 = _incline(settings, INCLINE_BELOW_DEG)
    creep = float((x1[-1] - x1[0]) / (t1[-1] - t1[0]))
    t2, x2, s2, w2 = _incline(settings, INCLINE_ABOVE_DEG)
    accel = float(2.0 * np.polyfit(t2, x2, 2)[0])
    return SceneResult("incline", {"creep": creep, "slide_accel": accel}, s1 + s2, w1 + w2)


def _plate(settings, gamma: float, t_end: float, frame_interval_s: float):
    scene = _scene(settings)
    proto = QuenchProtocol.quench(0.0, gamma, prep_s=0, f_hz=PLATE_F_HZ, duration_s=t_end)
    rec, sim, summ = _run(settings, scene, proto, frame_interval_s=frame_interval_s)
    return rec, summ


def flights(t: np.ndarray, gap: np.ndarray, bottom: np.ndarray, t0: float, min_gap_m: float = 1e-6,
            min_contact_s: float = 0.0):
    """(take-off times, apex heights of the lowest point) of each flight starting after t0. A flight is a
    stretch with the cube's lowest point above the floor reaching at least ``min_gap_m`` (shorter
    separations are the contact's own ringing); with ``min_contact_s`` only flights after a contact at
    least that long count (the take-off from rest, not the chatter after a landing)."""
    air = gap > 0
    starts = np.where(~air[:-1] & air[1:])[0] + 1
    ends = np.where(air[:-1] & ~air[1:])[0] + 1
    takeoffs, apexes = [], []
    last_landing = -np.inf
    for s in starts:
        later = ends[ends > s]
        if later.size == 0:
            break
        e = later[0]
        if gap[s:e].max() < min_gap_m:
            continue
        rested = t[s] - last_landing
        last_landing = t[e]
        if t[s] < t0 or rested < min_contact_s:
            continue
        frac = -gap[s - 1] / (gap[s] - gap[s - 1])
        takeoffs.append(t[s - 1] + frac * (t[s] - t[s - 1]))
        apexes.append(float(bottom[s:e].max()))
    return np.array(takeoffs), np.array(apexes)


def measure_plate(settings) -> SceneResult:
    """Scene 3: take-off phase at Γ = 1.2 (rad) and the hop-height distribution at Γ = 3.5 (m)."""
    rec, s1 = _plate(settings, GAMMA_TAKEOFF, TAKEOFF_WINDOW_S[1], frame_interval_s=1e-5)
    t, gap, bottom, _ = rec.arrays()
    period = 1.0 / PLATE_F_HZ
    tk, _ = flights(t, gap, bottom, TAKEOFF_WINDOW_S[0], min_gap_m=1e-7, min_contact_s=0.1 * period)
    if tk.size == 0:
        raise RuntimeError(f"plate: no take-off from rest at Γ = {GAMMA_TAKEOFF} (none after a contact of "
                           f"at least 0.1 period, from {TAKEOFF_WINDOW_S[0]} s): the cube never left the "
                           f"floor, or it chattered without resting")
    omega = 2 * math.pi * PLATE_F_HZ
    phase = np.mod(omega * tk, 2 * math.pi)
    steps, wall = s1.steps, s1.wall_s
    hops = []
    for gap0 in HOP_START_GAPS_M:
        d = settings.scene(Scene(lattice=(1, 1))).materials.side_m
        scene = _scene(settings, height_d=0.5 + gap0 / d)
        proto = QuenchProtocol.quench(0.0, GAMMA_HOPS, prep_s=0, f_hz=PLATE_F_HZ, duration_s=HOP_WINDOW_S[1])
        rec, _, summ = _run(settings, scene, proto, frame_interval_s=1e-4)
        t, gap, bottom, _ = rec.arrays()
        hops.extend(flights(t, gap, bottom, HOP_WINDOW_S[0])[1].tolist())
        steps += summ.steps
        wall += summ.wall_s
    hops = np.array(hops)
    if hops.size < 3:
        raise RuntimeError(f"plate: fewer than 3 hops at Γ = {GAMMA_HOPS}")
    vals = {"takeoff_phase": float(phase.mean()), "hop_mean": float(hops.mean()),
            "hop_sem": float(hops.std(ddof=1) / math.sqrt(hops.size))}
    return SceneResult("plate", vals, steps, wall, samples={"hops": hops.tolist(),
                                                            "takeoff_phase": phase.tolist()})


SCENES = {"drop": measure_drop, "incline": measure_incline, "plate": measure_plate}
"""Scene name → measuring function (settings → SceneResult)."""

OBSERVABLES = {
    # name: (scene, kind of error, unit of the value) — "abs": |x − x_ref|, "rel": |x − x_ref| / |x_ref|
    "restitution": ("drop", "abs", ""),
    "contact_time": ("drop", "rel", "s"),
    "peak_overlap": ("drop", "rel", "m"),
    "creep": ("incline", "abs", "m/s"),
    "slide_accel": ("incline", "rel", "m/s²"),
    "takeoff_phase": ("plate", "abs", "rad"),
    "hop_mean": ("plate", "rel", "m"),
    "hop_ks": ("plate", "ks", ""),
}
"""Observable → (scene, error measure, unit)."""


def ks_distance(a, b) -> float:
    """Two-sample Kolmogorov–Smirnov distance (largest gap between the empirical CDFs)."""
    a, b = np.sort(np.asarray(a, float)), np.sort(np.asarray(b, float))
    grid = np.concatenate([a, b])
    fa = np.searchsorted(a, grid, side="right") / a.size
    fb = np.searchsorted(b, grid, side="right") / b.size
    return float(np.abs(fa - fb).max())


def ks_sampling(n_a: int, n_b: int) -> float:
    """KS distance that two samples of one distribution exceed with 5 % chance (asymptotic)."""
    return 1.358 * math.sqrt((n_a + n_b) / (n_a * n_b))


def errors(results: dict[str, SceneResult], reference: dict[str, SceneResult]) -> dict[str, float]:
    """Each observable's error against the reference results (see OBSERVABLES for the measure)."""
    out = {}
    for name, (scene, kind, _) in OBSERVABLES.items():
        if scene not in results or scene not in reference:
            continue
        if kind == "ks":
            out[name] = ks_distance(results[scene].samples["hops"], reference[scene].samples["hops"])
            continue
        x, ref = results[scene].values[name], reference[scene].values[name]
        out[name] = abs(x - ref) if kind == "abs" else abs(x - ref) / abs(ref)
    return out
