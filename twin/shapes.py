"""The cube's geometry in its own (body) frame: the core cube, its 8 vertices and 12 edges.

Both shape models share one skeleton: a core cube of half-side h = d/2 - r_s whose 8 vertices carry
spheres of radius r_s = 0.1 d and whose 12 edges (length 2h = 0.8 d) carry cylinders of the same radius.

- ``spherocube``: the Minkowski sum of the core cube and a sphere of radius r_s, i.e. the skeleton's
  spheres and cylinders *plus* flat faces at distance h + r_s = d/2 from the centre. Nothing can pass
  through a face.
- ``wireframe`` (the study's model): only the spheres and cylinders. Each face has an opening 2h - 2r_s
  = 0.6 d wide, wider than a vertex sphere.

Numbering (used by the kernels): vertex k has body coordinates h·(2b₀-1, 2b₁-1, 2b₂-1) where b_a is bit
a of k. Edge e runs along body axis a = e // 4 between vertices that differ only in bit a; its other two
coordinates are fixed at ±h (m = e % 4 encodes their signs: bit 0 for axis (a+1) % 3, bit 1 for (a+2) % 3).
"""

from __future__ import annotations

import numpy as np

MODELS = ("spherocube", "wireframe")
"""Shape models the engine accepts."""

MODEL_CODES = {"spherocube": 0, "wireframe": 1}


def vertices(h: float) -> np.ndarray:
    """(8, 3) body coordinates of the core cube's vertices, m, for half-side h (m)."""
    k = np.arange(8)
    bits = np.stack([(k >> a) & 1 for a in range(3)], axis=1)
    return h * (2.0 * bits - 1.0)


def edges() -> np.ndarray:
    """(12, 2) vertex indices (start, end) of each edge, start at -h along the edge's axis."""
    out = np.empty((12, 2), dtype=np.int64)
    for e in range(12):
        a, m = divmod(e, 4)
        o1, o2 = (a + 1) % 3, (a + 2) % 3
        base = ((m & 1) << o1) | (((m >> 1) & 1) << o2)
        out[e] = (base, base | (1 << a))
    return out


def check_model(model: str) -> int:
    """The kernel code of a shape model name; a clear error for anything else."""
    if model not in MODEL_CODES:
        raise ValueError(f"model={model!r}: allowed shape models are {', '.join(MODELS)}")
    return MODEL_CODES[model]
