"""The contact law's validation scenes: one cube landing flat, on an edge or on a vertex, on the floor
or on the top face of another cube, and its restitution (docs/contact_law.md).

    from twin.contact_scenes import restitution
    restitution("floor", "vertex", Materials(shared_contacts=True), dt=None, phase=0.0)

Every landing puts the face, edge or vertex straight under the falling cube's centre, so the impact is
central and the rebound purely normal; there is no gravity, so the rebound speed is the restitution
without a correction for the flight. ``phase`` in [0, 1) shifts where in a step the contact begins: at
the recommended step a contact lasts a few steps only and one impact's restitution depends on it.

Units: SI (m, s, m/s).
"""

from __future__ import annotations

import math

import numpy as np

from drivers.protocol import QuenchProtocol, Segment
from twin.engine import Simulation
from twin.scene import Materials, Scene, cubes_at

V_IMPACT = 0.3
"""Impact speed, m/s: a hard landing in the shaken layer (the plate's peak speed at Γ 4 and 78 Hz is
0.08 m/s; cubes falling back from a hop of a few mm land at 0.2–0.3 m/s)."""

LANDINGS = ("flat", "edge", "vertex")
TARGETS = ("floor", "cube")


def still(duration_s: float) -> QuenchProtocol:
    """A floor at rest at z = 0 for ``duration_s`` s."""
    return QuenchProtocol((Segment(0.0, 60.0, duration_s),), quench_index=0)


def landing_pose(landing: str, mat: Materials) -> tuple[np.ndarray, float]:
    """The quaternion (w, x, y, z) that puts a cube's face, edge or vertex straight under its centre,
    and the height of the centre above the cube's lowest point in that pose, m."""
    h, r = mat.half_core, mat.r_s
    if landing == "flat":
        return np.array([1.0, 0.0, 0.0, 0.0]), h + r
    if landing == "edge":  # 45° about x: an edge along x is lowest
        a = math.pi / 4
        return np.array([math.cos(a / 2), math.sin(a / 2), 0.0, 0.0]), h * math.sqrt(2) + r
    if landing == "vertex":  # the body diagonal (1, 1, 1) turned onto −z
        axis = np.cross([1.0, 1.0, 1.0], [0.0, 0.0, -1.0])
        axis /= np.linalg.norm(axis)
        a = math.acos(-1 / math.sqrt(3))
        return np.r_[math.cos(a / 2), math.sin(a / 2) * axis], h * math.sqrt(3) + r
    raise ValueError(f"landing={landing!r}: allowed {', '.join(LANDINGS)}")


def recommended_dt(mat: Materials) -> float:
    """The engine's recommended step for ``mat``, s."""
    return Simulation(Scene(lattice=(1, 1), materials=mat), still(0.01)).dt


def restitution(target: str, landing: str, mat: Materials, dt: float | None = None,
                phase: float = 0.0) -> float:
    """Rebound speed over impact speed of a cube landing (``landing``) on the floor or on a free,
    aligned cube far from the floor (``target``: the relative speeds). ``dt`` None: the recommended
    step."""
    if target not in TARGETS:
        raise ValueError(f"target={target!r}: allowed {', '.join(TARGETS)}")
    if not 0.0 <= phase < 1.0:
        raise ValueError(f"phase={phase}: allowed 0 ≤ phase < 1")
    dt = recommended_dt(mat) if dt is None else dt
    q, height = landing_pose(landing, mat)
    gap = 1e-4 + phase * V_IMPACT * dt
    if target == "floor":
        scene = Scene(lattice=(1, 1), box_m=(0.03, 0.03), gravity=(0.0, 0.0, 0.0), materials=mat)
        initial = cubes_at([[0.015, 0.015, height + gap]], [q], velocities=[[0, 0, -V_IMPACT]])
    else:
        scene = Scene(lattice=(2, 1), box_m=(0.1, 0.1), gravity=(0.0, 0.0, 0.0), walls=False,
                      materials=mat)
        z_low = 0.03
        initial = cubes_at([[0.05, 0.05, z_low], [0.05, 0.05, z_low + 0.5 * mat.side_m + height + gap]],
                           [[1.0, 0.0, 0.0, 0.0], q], velocities=[[0, 0, 0], [0, 0, -V_IMPACT]])
    sim = Simulation(scene, still(0.01), dt=dt, initial=initial)
    sim.run()
    if sim.max_overlap_m <= 0:
        raise RuntimeError(f"{target}/{landing}: the cube never touched")
    v = sim.vel[0, 2] if target == "floor" else sim.vel[1, 2] - sim.vel[0, 2]
    return float(v / V_IMPACT)


__all__ = ["LANDINGS", "TARGETS", "V_IMPACT", "landing_pose", "recommended_dt", "restitution", "still"]
