"""A cube laid on another, shifted so that one vertex sphere sits over the face opening: the scene
that shows the wireframe model's geometric failure (docs/speed_accuracy.md, benchmarks/wireframe_failure.py).

    stacked_height("wireframe")   # {"height_d": ..., "min_height_d": ..., "t_s": 0.1}
"""

from __future__ import annotations

import numpy as np

from drivers.protocol import QuenchProtocol
from twin.engine import Simulation
from twin.scene import CubeState, Scene

SHIFT_D = (0.25, 0.25)
"""Offset of the upper cube from the lower one, in d."""


def stacked_height(model: str, t_s: float = 0.1, shift_d=SHIFT_D) -> dict:
    """Height of the upper cube's centre above the lower one's (in d) after ``t_s`` s, and the lowest
    it reached, for shape ``model``. Both start at rest, flat, the upper one 1.001 d above the lower."""
    scene = Scene(lattice=(1, 2), model=model, walls=False, box_m=(0.2, 0.2), v0_m_s=0.0, w0_rad_s=0.0)
    d = scene.materials.side_m
    pos = np.array([[0.1, 0.1, 0.5005 * d],
                    [0.1 + shift_d[0] * d, 0.1 + shift_d[1] * d, 1.5015 * d]])
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
    heights = []
    sim = Simulation(scene, QuenchProtocol.quench(0.0, 0.0, prep_s=0, f_hz=60.0, duration_s=t_s), seed=0,
                     threads=1, frame_interval_s=1e-3, initial=CubeState(pos, quat, np.zeros((2, 3)),
                                                                          np.zeros((2, 3))),
                     on_frame=lambda f: heights.append((f.positions[1, 2] - f.positions[0, 2]) / d))
    sim.run()
    return {"model": model, "t_s": t_s, "height_d": float(heights[-1]), "min_height_d": float(min(heights)),
            "shift_d": list(shift_d)}
