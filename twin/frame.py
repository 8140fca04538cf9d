"""One snapshot of the cube layer: what the engine emits and what the observables read.

Plain data so that frames from the twin, from a file, or from tracked video all look alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Frame:
    """The layer at time ``t`` (s from the quench).

    positions            (N, 3) cube centres in the lab frame, m (x, y inside the box, z absolute)
    orientations         (N, 4) unit quaternions (w, x, y, z), body to lab
    floor_z              floor height at t, m (the cubes' height above the floor is z - floor_z)
    side                 cube side d, m
    box                  (L_x, L_y) inner box size, m; walls at 0 and L
    velocities           (N, 3) m/s, optional
    angular_velocities   (N, 3) rad/s in the lab frame, optional
    """

    t: float
    positions: np.ndarray
    orientations: np.ndarray
    floor_z: float
    side: float
    box: tuple[float, float]
    velocities: np.ndarray | None = None
    angular_velocities: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])
