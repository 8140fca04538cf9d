"""numba kernels of the twin: neighbour lists, contact forces, time integration.

Plain functions over NumPy arrays (float64, SI units), compiled once into numba's on-disk cache.
The engine (twin/engine.py) owns the arrays; nothing here keeps state of its own.

How OpenMP threads wait between the two parallel loops of each time step is chosen once, when this
package is first imported (unless OMP_WAIT_POLICY or GOMP_SPINCOUNT is set already, which then wins):
- cores free (over 50 ms at import, /proc/stat shows at least all cores but half a core idle; the
  1-minute load average where /proc/stat is missing): spin briefly
  (GOMP_SPINCOUNT=30000, tens of µs) before sleeping. On an idle 2-core machine, 900 cubes on
  2 threads ran 3.5-4.1e6 cube-steps/s this way, against 1.9-2.4e6 with passive waiting (side by side,
  benchmarks/twin_speed.py): waking a sleeping thread every loop costs as much as the loop's work.
- cores busy: wait passively (OMP_WAIT_POLICY=PASSIVE). With other work on the cores, spinning threads
  were measured to make each loop up to 100-1000× slower (bounded spinning: 0.45e6 against 1.9e6
  passive with two busy processes on the 2 cores).
"""

import hashlib
import os
from pathlib import Path


def _idle_cores(interval_s: float = 0.05) -> float:
    """Cores left idle by all processes over ``interval_s`` (s), from /proc/stat; else from the load."""
    import time

    def sample():
        with open("/proc/stat") as f:
            fields = [float(x) for x in f.readline().split()[1:]]
        return fields[3] + fields[4], sum(fields)  # idle + iowait, total (clock ticks)

    try:
        idle0, total0 = sample()
        time.sleep(interval_s)
        idle1, total1 = sample()
        return (os.cpu_count() or 1) * (idle1 - idle0) / max(total1 - total0, 1.0)
    except (OSError, ValueError, IndexError):
        try:
            return (os.cpu_count() or 1) - os.getloadavg()[0]
        except OSError:
            return 0.0


def _choose_omp_wait() -> None:
    if "OMP_WAIT_POLICY" in os.environ or "GOMP_SPINCOUNT" in os.environ:
        return
    if _idle_cores() >= (os.cpu_count() or 1) - 0.5:
        os.environ["GOMP_SPINCOUNT"] = "30000"
    else:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"


_choose_omp_wait()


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
P_REBUILD, P_VLIM, P_FADE0, P_FADE1, P_OVLIM = 19, 20, 21, 22, 23
P_KT_WALL = 24
P_SHARE_CUBE, P_SHARE_WALL = 25, 26
N_PRM = 27

EDGE_SLOTS = 12
"""History slots per cube pair for edge–edge crossings (a face-to-face pair twisted by 45° needs 8)."""
VERTEX_SLOTS = 16
"""History slots per cube pair for vertex contacts: 8 vertices of each cube on the other."""
WALL_SLOTS = 40
"""History slots per cube for vertex–plane contacts: 8 vertices × 5 planes (floor, 4 walls)."""
