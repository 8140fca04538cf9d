"""How large a time step the explicit integrator can take, from the contact stiffness and the cube's
mass and inertia.

Velocity Verlet is stable for a linear oscillator of angular frequency ω and damping ratio ζ when
dt < (2/ω)(√(1+ζ²) - ζ). The stiffest motion of the monolayer is that of the dense, face-aligned
lattice: each cube touches its 4 neighbours with 8 vertex contacts per face (4 of its own corners, 4 of
the neighbour's) and the floor with 4, all springs (k_n normal, k_t in both tangential directions) in
parallel, with rotations coupled through the lever arms. ``lattice_omega_max`` builds the stiffness
matrix of that lattice (a periodic 2 × 2 cell, which holds the fastest, checkerboard mode; 6 degrees
of freedom per cube) and returns its highest mass-weighted frequency.

With dashpots the bound is lower: ``step_bound`` writes one engine step (half kick, drift, forces with
the half-step velocities, half kick) as a linear map on that lattice's (x, v, F) and finds by bisection
the largest dt at which the map's spectral radius stays ≤ 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from twin.scene import Materials


def _skew(r: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def _lattice(side: float, mass: float, inertia: float, h: float, k_n: float, k_t_wall: float,
             k_t_cube: float, g_wall: float, gt_wall: float, g_cube: float, gt_cube: float):
    n = 2  # periodic: each cube's ±x (±y) neighbours are one cube, the checkerboard mode k = π
    cubes = n * n
    dof = 6 * cubes
    K = np.zeros((dof, dof))
    C = np.zeros((dof, dof))

    def add(a: int | None, ra: np.ndarray, b: int, rb: np.ndarray, normal: int) -> None:
        # relative displacement of b's material point rb against a's ra: u = x_b + θ_b×r_b - x_a - θ_a×r_a
        for axis in range(3):
            if a is None:
                k, g = (k_n, g_wall) if axis == normal else (k_t_wall, gt_wall)
            else:
                k, g = (k_n, g_cube) if axis == normal else (k_t_cube, gt_cube)
            e = np.zeros(3)
            e[axis] = 1.0
            row = np.zeros(dof)
            row[6 * b: 6 * b + 3] += e
            row[6 * b + 3: 6 * b + 6] += -(e @ _skew(rb))
            if a is not None:
                row[6 * a: 6 * a + 3] -= e
                row[6 * a + 3: 6 * a + 6] -= -(e @ _skew(ra))
            outer = np.outer(row, row)
            K[:, :] += k * outer
            C[:, :] += g * outer

    half = 0.5 * side
    for ix in range(n):
        for iy in range(n):
            c = ix * n + iy
            for sx in (-1, 1):
                for sy in (-1, 1):
                    add(None, np.zeros(3), c, np.array([sx * h, sy * h, -half]), 2)
            for axis, nb in ((0, ((ix + 1) % n) * n + iy), (1, ix * n + (iy + 1) % n)):
                other = 1 - axis
                for s1 in (-1, 1):
                    for s2 in (-1, 1):
                        r = np.zeros(3)
                        r[axis] = half
                        r[other] = s1 * h
                        r[2] = s2 * h
                        rb = r.copy()
                        rb[axis] = -half
                        for _ in range(2):  # the corner of each cube: two springs per corner
                            add(c, r, nb, rb, axis)
    minv = np.tile(np.array([1 / mass] * 3 + [1 / inertia] * 3), cubes)
    s = np.sqrt(minv)
    w2 = np.linalg.eigvalsh(K * np.outer(s, s))
    return float(math.sqrt(w2.max())), K, C, minv


def _growth(dt: float, K: np.ndarray, C: np.ndarray, minv: np.ndarray) -> float:
    """Spectral radius of one engine step (half kick, drift, force with the half-step velocity, half
    kick) on the linearised lattice: state (x, v, F) ↦ (x', v', F')."""
    dof = K.shape[0]
    eye = np.eye(dof)
    Mi = np.diag(minv)
    # vh = v + dt/2 M⁻¹ F ; x' = x + dt vh ; F' = -K x' - C vh ; v' = vh + dt/2 M⁻¹ F'
    vh = np.hstack([np.zeros((dof, dof)), eye, 0.5 * dt * Mi])
    xp = np.hstack([eye, np.zeros((dof, dof)), np.zeros((dof, dof))]) + dt * vh
    fp = -K @ xp - C @ vh
    vp = vh + 0.5 * dt * Mi @ fp
    step = np.vstack([xp, vp, fp])
    return float(np.max(np.abs(np.linalg.eigvals(step))))


@lru_cache(maxsize=32)
def _bound(*key) -> tuple[float, float]:
    omega, K, C, minv = _lattice(*key)
    lo, hi = 0.1 / omega, 2.0 / omega
    for _ in range(30):  # bisection on the step where the largest eigenvalue leaves the unit circle
        mid = 0.5 * (lo + hi)
        if _growth(mid, K, C, minv) <= 1.0 + 1e-9:
            lo = mid
        else:
            hi = mid
    return omega, lo


def _key(m: Materials) -> tuple:
    return (m.side_m, m.mass_kg, m.inertia, m.half_core, m.k_n, m.k_t_wall, m.k_t, m.damping_wall,
            m.damping_t_wall, m.damping_cube, m.damping_t_cube)


@dataclass(frozen=True)
class StepBound:
    """Time-step figures of a material set (s, rad/s)."""

    omega_max: float
    """Highest undamped frequency of the dense lattice, rad/s (2/ω_max: the undamped bound)."""
    dt_bound: float
    """Largest step at which the engine's step map on the damped lattice is stable, s; a larger one is
    refused unless forced."""
    dt_recommended: float
    """The step the engine uses by default (0.8 of the bound, rounded down), s."""
    contact_time: float
    """Duration of a single-vertex floor impact, s."""

    def describe(self) -> str:
        return (f"stable bound dt < {self.dt_bound:.3g} s (ω_max = {self.omega_max:.4g} rad/s), "
                f"recommended dt = {self.dt_recommended:.3g} s, "
                f"contact time {self.contact_time:.3g} s")


def _round_down(x: float) -> float:
    exp = math.floor(math.log10(x))
    mant = x / 10**exp
    for nice in (5.0, 4.0, 3.0, 2.5, 2.0, 1.5, 1.0):
        if mant >= nice:
            return nice * 10**exp
    return 10**exp


def step_bound(materials: Materials) -> StepBound:
    """Stability bound and recommended step of the engine for these materials."""
    omega, bound = _bound(*_key(materials))
    return StepBound(omega, bound, _round_down(0.8 * bound), materials.contact_time())
