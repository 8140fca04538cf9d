"""Where in the lattice the first cubes escape: counts by ring (0 = the row against a wall) over sweeps.

    SHAKELAB_DATA_DIR=data/melt-s8 .venv/bin/python tools/escape_sites.py kt0003-e093-w27 kt0003-e09-w27

A cube's ring is that of its starting site, min(i, j, N−1−i, N−1−j) on the N × N lattice; the first
escapes come long before cubes have wandered from their sites. Prints, per ring, the share of sites
and the shares of the first escape and of the first six escapes of every run, as a Markdown table:
if escapes started at the walls, a small lattice would melt sooner than the study's 30 × 30.
"""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo, for server and twin


def ring(cube: int, n: int) -> int:
    i, j = divmod(cube, n)
    return min(i, j, n - 1 - i, n - 1 - j)


def main(names: list[str]) -> int:
    from server.database import make_engine
    from server.settings import load_settings
    from server.store import Store
    from server.sweep import sweep_runs

    if not names:
        raise SystemExit("escape_sites: give one or more sweep names")
    store = Store(make_engine(load_settings().resolved_database_url))
    sizes = set()
    first, first6, runs = Counter(), Counter(), 0
    for name in names:
        members = sweep_runs(store, name)
        if not members:
            raise SystemExit(f"escape_sites: no sweep named {name!r} in the database")
        n = members[0][1]["spec"]["lattice"]
        sizes.add(n)
        for run, _ in members:
            cubes = [e.detail["cube"] for e in sorted(
                (e for e in store.read_events(run.id) if e.kind == "cube_escaped" and e.t_s is not None),
                key=lambda e: e.t_s)[:6]]
            if not cubes:
                continue
            runs += 1
            first[ring(cubes[0], n)] += 1
            first6.update(ring(c, n) for c in cubes)
    store.close()
    if len(sizes) != 1:
        raise SystemExit(f"escape_sites: the sweeps mix lattice sizes {sorted(sizes)}; give one size")
    n = sizes.pop()
    sites = Counter(ring(c, n) for c in range(n * n))
    print(f"{runs} runs with an escape, {n} × {n}, sweeps {', '.join(names)}\n")
    print("| ring | share of sites | first escape | first six escapes |")
    print("|---|---|---|---|")
    for k in sorted(sites):
        print(f"| {k} | {sites[k] / n ** 2:.3f} | {first[k] / max(runs, 1):.3f} | "
              f"{first6[k] / max(sum(first6.values()), 1):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
