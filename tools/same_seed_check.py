"""Do two stored twin runs of the same seed follow the same trajectory? Compares every series the two
share (Φ_s, N_c, Γ, …) sample by sample over the time both cover, and their escape events, and says
where they first part. Two runs of one seed, protocol and materials made by different versions of the
engine (or on different machines) should be identical if neither the dynamics nor its floating-point
order changed — what lets reports of several sessions' runs be pooled as one sweep. Each store is read
from a copy (upgraded to this schema there), never written:

    .venv/bin/python tools/same_seed_check.py data/melt-s32d/shakelab.db 1 old.db 1

An old store can come out of git: ``git show COMMIT:docs/carried/FOLDER/shakelab.db > old.db``.
Exits 0 when the runs agree over their common span, 1 when they part. Times in s from the quench.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.database import read_only_copy  # noqa: E402
from server.store import Store  # noqa: E402


def open_copy(path: str, folder: Path) -> Store:
    return Store(read_only_copy(Path(path), folder / f"{len(list(folder.iterdir()))}.db"))


def escapes(store: Store, run_id: int, t_max: float) -> list[tuple[float, int]]:
    return [(e.t_s, e.detail["cube"]) for e in store.read_events(run_id)
            if e.kind == "cube_escaped" and e.t_s is not None and e.t_s <= t_max]


def compare(a: Store, run_a: int, b: Store, run_b: int) -> tuple[bool, list[str]]:
    """(whether the runs agree over the span both cover, lines saying how)."""
    ra, rb = a.get_run(run_a), b.get_run(run_b)
    lines = [f"- run A {run_a}: Γ_f {ra.gamma_f:g}, seed {ra.seed}, {ra.status}; run B {run_b}: Γ_f "
             f"{rb.gamma_f:g}, seed {rb.seed}, {rb.status}"]
    same = ra.seed == rb.seed and ra.gamma_f == rb.gamma_f and ra.lattice == rb.lattice
    if not same:
        lines.append("- not runs of one seed, Γ_f and lattice: nothing compared")
        return False, lines
    t_common = np.inf
    for name in sorted(set(a.series_names(run_a)) & set(b.series_names(run_b))):
        sa, sb = a.read_series(run_a, name), b.read_series(run_b, name)
        t_end = min(sa.t[-1], sb.t[-1]) if sa.t.size and sb.t.size else -np.inf
        t_common = min(t_common, t_end)
        ka, kb = sa.t <= t_end, sb.t <= t_end
        ta, va, tb, vb = sa.t[ka], sa.v[ka], sb.t[kb], sb.v[kb]
        if ta.size != tb.size or not np.array_equal(ta, tb):
            lines.append(f"- {name}: sample times differ ({ta.size} and {tb.size} samples up to "
                         f"{t_end:.4f} s)")
            same = False
            continue
        differ = np.flatnonzero(va != vb)
        if differ.size:
            i = differ[0]
            lines.append(f"- {name}: {ta.size} samples up to {t_end:.4f} s; first differ at t = {ta[i]:.4f} "
                         f"s ({float(va[i])!r} and {float(vb[i])!r}), max |Δ| {np.max(np.abs(va - vb)):.3g}")
            same = False
        else:
            lines.append(f"- {name}: {ta.size} samples up to {t_end:.4f} s, every one identical")
    ea, eb = escapes(a, run_a, t_common), escapes(b, run_b, t_common)
    lines.append(f"- escapes up to {t_common:.4f} s: {len(ea)} and {len(eb)}, "
                 + ("the same cubes at the same times" if ea == eb else "not the same"))
    return same and ea == eb, lines


def main(argv: list[str]) -> int:
    if len(argv) != 4:
        print(__doc__, file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="same-seed-") as tmp:
        a = open_copy(argv[0], Path(tmp))
        b = open_copy(argv[2], Path(tmp))
        try:
            agree, lines = compare(a, int(argv[1]), b, int(argv[3]))
        finally:
            a.close()
            b.close()
            a.engine.dispose()
            b.engine.dispose()
    print("\n".join(lines))
    print("the two runs agree" if agree else "the two runs part")
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
