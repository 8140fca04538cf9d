"""numba kernels of the twin: neighbour lists, contact forces, time integration.

Plain functions over NumPy arrays (float64, SI units), compiled once into numba's on-disk cache.
The engine (twin/engine.py) owns the arrays; nothing here keeps state of its own.

OpenMP threads wait passively between parallel loops (unless OMP_WAIT_POLICY is set already): the
engine runs two parallel loops per time step, and on a machine whose cores are shared with other work
(the lab PC serves the dashboards; CI runs tests side by side) spinning threads were measured to make
each loop 100-1000× slower.
"""

import hashlib
import os
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def _sources_hash() -> bytes:
    here = Path(__file__).resolve().parent
    files = sorted(here.glob("*.py")) + [here.parents[1] / "drivers" / "protocol.py"]
    digest = hashlib.sha256()
    for path in files:
        try:
            digest.update(path.read_bytes())
        except OSError:
            digest.update(path.name.encode())
    return digest.digest()


def bind_cache_to_sources(namespace: dict) -> None:
    """numba's on-disk cache knows a compiled function by the hash of its *own* source file, not of
    the files of the functions it calls: the step loops in integrate.py would keep old contact code
    after an edit of contacts.py (or of the plate motion in drivers/protocol.py). Every kernel of this
    package is therefore stamped with the hash of all of them.

    The files are also named after that hash: numba numbers the data files of an index it finds stale
    from 1 again, so two processes running different versions (engineers testing side by side) would
    overwrite each other's compiled code and load the other's — a segmentation fault.
    """
    stamp = _sources_hash()
    tag = stamp.hex()[:12]
    for obj in list(namespace.values()):
        if getattr(getattr(obj, "py_func", None), "__module__", None) != namespace.get("__name__"):
            continue  # only this module's own kernels (not e.g. drivers' plate_state imported here)
        cache = getattr(obj, "_cache", None)
        index = getattr(cache, "_cache_file", None)
        if index is None or not hasattr(index, "_source_stamp") or not hasattr(index, "_index_name"):
            continue
        base = index._index_name[: -len(".nbi")]
        index._source_stamp = stamp
        index._index_name = f"{base}-{tag}.nbi"
        index._index_path = os.path.join(index._cache_path, index._index_name)
        index._data_name_pattern = f"{base}-{tag}" + ".{number:d}.nbc"

# Layout of the float parameter vector ``prm`` every kernel receives (SI units).
P_H, P_RS, P_KN, P_KT = 0, 1, 2, 3
P_GN_CUBE, P_GT_CUBE, P_MU_CUBE = 4, 5, 6
P_GN_WALL, P_GT_WALL, P_MU_WALL = 7, 8, 9
P_MASS, P_INERTIA, P_LX, P_LY = 10, 11, 12, 13
P_GX, P_GY, P_GZ, P_WALLS, P_MODEL = 14, 15, 16, 17, 18
P_REBUILD, P_VLIM, P_FADE0, P_FADE1 = 19, 20, 21, 22
N_PRM = 23

EDGE_SLOTS = 12
"""History slots per cube pair for edge–edge crossings (a face-to-face pair twisted by 45° needs 8)."""
VERTEX_SLOTS = 16
"""History slots per cube pair for vertex contacts: 8 vertices of each cube on the other."""
WALL_SLOTS = 40
"""History slots per cube for vertex–plane contacts: 8 vertices × 5 planes (floor, 4 walls)."""
