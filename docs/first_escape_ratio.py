"""How soon the first cube escapes, against the melting time: the twin's τ_{N_c=1} / τ_m beside the bench's.

    .venv/bin/python docs/first_escape_ratio.py docs/melting_kt0004_e099_30x30.md docs/melting_kt0008.md

A ratio of two times of one run: a change that rescales every time of the twin alike (as ε and k_t / k_n do
near the calibrated point, docs/calibration.md) leaves it where it is, so it tests the order of events
— first escapes, then melting — rather than the time scale. Reads the run-by-run table of each report
(docs/melting_report.py writes one, with τ_{N_c=1} and τ_m, where a report compares two frictions) and
prints per report, Γ_f and μ_m the median of the runs' ratios, the median τ_{N_c=1} over the bench's law
for it (physics.md: 1.4 (Γ_f − 3.245)^−1.35 s) and the bench's own ratio, the two laws' quotient.
Runs that did not melt, or had no escape, are left out (their row holds no number there).
"""

from __future__ import annotations

import re
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_ratio_from_reports import bench_law_s  # noqa: E402
from melting_report import EXPERIMENT_NC  # noqa: E402
from threshold_shift_from_reports import friction_table_rows  # noqa: E402


def bench_tau_1(gamma_f: float) -> float:
    """The bench's first-escape law τ_{N_c=1}(Γ_f), s (physics.md)."""
    e = EXPERIMENT_NC[1]
    return e["a"] * (gamma_f - e["gamma"]) ** -e["nu"]


def runs(path: Path) -> list[tuple[float, str, float, float]]:
    """(Γ_f, μ_m, τ_{N_c=1} s, τ_m s) of every melted run with an escape in the report's run-by-run table."""
    out = []
    for row in friction_table_rows(path):
        try:
            out.append((float(row["Γ_f"]), row["μ_m"], float(row["τ_{N_c=1}, s"]), float(row["τ_m, s"])))
        except ValueError:  # "—" or a bound: not melted, or no escape
            pass
    return out


def main(paths: list[str]) -> int:
    if not paths:
        raise SystemExit("first_escape_ratio: give one or more reports (docs/melting*.md)")
    print("| report | lattice | Γ_f | μ_m | runs | twin τ_{N_c=1} / τ_m | twin τ_{N_c=1} / bench's law "
          "| bench's τ_{N_c=1} / τ_m |")
    print("|---|---|---|---|---|---|---|---|")
    for path in paths:
        try:
            found = runs(Path(path))
        except ValueError:
            raise SystemExit(f"first_escape_ratio: {path} has no run table of τ_{{N_c=1}} and τ_m (docs/"
                             "melting_report.py writes one where a report compares two frictions)") from None
        lattice = re.search(r"Lattice \*\*(\d+) ×", Path(path).read_text(encoding="utf-8"))
        groups: dict[tuple[float, str], list[tuple[float, float]]] = {}
        for gamma_f, mu, t1, tm in found:
            groups.setdefault((gamma_f, mu), []).append((t1, tm))
        for (gamma_f, mu), pairs in sorted(groups.items()):
            if gamma_f <= EXPERIMENT_NC[1]["gamma"]:
                continue  # the bench's laws give no time there
            ratio = statistics.median(t1 / tm for t1, tm in pairs)
            early = statistics.median(t1 for t1, _ in pairs) / bench_tau_1(gamma_f)
            bench = bench_tau_1(gamma_f) / bench_law_s(gamma_f)
            print(f"| {Path(path).name} | {lattice.group(1) if lattice else '?'} | {gamma_f:g} | {mu} "
                  f"| {len(pairs)} | {ratio:.3f} | {early:.3f} | {bench:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
