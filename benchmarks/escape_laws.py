"""First escapes of the 30 × 30 layer under each contact law, against the bench's laws.

    .venv/bin/python benchmarks/escape_laws.py                       # the bench's protocol, both laws
    .venv/bin/python benchmarks/escape_laws.py --protocol study60    # the study's 60 Hz, no preparation
    .venv/bin/python benchmarks/escape_laws.py --laws shared --gamma-f 4.2 --seeds 0 1
    .venv/bin/python benchmarks/escape_laws.py --laws shared --material restitution_cube=0.9

The cheapest observable that tells contact laws apart is the time of the first and the sixth escape
(τ_1, τ_6: seconds of simulated time), not the melting time (minutes near the threshold). Each run is
the lattice (``--lattice``, 30) with the standard preset in the study's box (λ = 0.3 d), under a law:

- ``fixed``: each dashpot set for the flat configuration (Materials.shared_contacts False);
- ``shared``: the dashpots shared among the sub-contacts of one contact (shared_contacts True);

with any other twin.scene.Materials field set by ``--material NAME=VALUE`` (part of the run's key).

Protocols: ``bench`` prepares 5 s at Γ₀ = 1.68 and 125 Hz, then quenches to Γ_f at 78 Hz (the bench's
own); the preparation is run once per law and seed and every Γ_f continues from its checkpoint.
``study60`` goes straight from the lattice to Γ_f at 60 Hz, ``direct78`` at 78 Hz (the bench's
frequency without its preparation). A run stops at its sixth escape or at
``--duration`` s after the quench (τ_6 then a lower bound).

Runs: benchmarks/results/escape_laws.jsonl (one per run, appended; a rerun skips runs already there,
keyed by every setting, so an interrupted sweep resumes). Summary: benchmarks/results/escape_laws.json,
rows ``{gamma_f, f_hz, protocol, law, n_c, median_s, bench_law_s, runs, censored, materials}``: the
median over the runs of τ_{n_c}, where a run with fewer than n_c escapes by its end counts as its end
time, a lower bound (``censored`` true when such a bound lies at or below the median, which is then
itself a lower bound). The table printed sets each median beside the bench's law.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drivers.protocol import QuenchProtocol  # noqa: E402
from server.commands.sweep import parse_materials  # noqa: E402
from twin.engine import NumericalInstability, Simulation  # noqa: E402
from twin.observables import EscapeTracker, LayerObservables  # noqa: E402
from twin.presets import apply_preset  # noqa: E402
from twin.scene import Materials, Scene  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "escape_laws.jsonl"
LAWS = {"fixed": False, "shared": True}
PROTOCOLS = {"bench": {"gamma_0": 1.68, "f0_hz": 125.0, "f_hz": 78.0, "prep_s": 5.0},
             "study60": {"gamma_0": 1.68, "f0_hz": 60.0, "f_hz": 60.0, "prep_s": 0.0},
             "direct78": {"gamma_0": 1.68, "f0_hz": 78.0, "f_hz": 78.0, "prep_s": 0.0}}
FRAME_S = 1.0 / 29.0  # not commensurate with the shaking
THREADS = 2
N_ESCAPES = 6
BENCH_TAU_NC = {1: (1.4, 3.245, 1.35), 6: (1.8, 3.24, 1.6)}  # a (Γ_f − γ)^−ν, s (the study's bench)


def bench_tau_nc(k: int, gamma_f: float) -> float:
    a, gamma, nu = BENCH_TAU_NC[k]
    return a * (gamma_f - gamma) ** -nu if gamma_f > gamma else float("inf")


def key_of(law: str, protocol: str, lattice: int, gamma_f: float, seed: int, duration_s: float,
           materials: dict) -> str:
    others = "".join(f":{k}={v:g}" for k, v in sorted(materials.items()))
    return f"{law}:{protocol}:L{lattice}:G{gamma_f:g}:s{seed}:d{duration_s:g}{others}"


def scene_for(law: str, lattice: int, materials: dict):
    applied = apply_preset("standard", Scene(lattice=(lattice, lattice),
                                             materials=Materials(shared_contacts=LAWS[law], **materials)))
    return applied.scene, applied.dt


def escapes_after(sim: Simulation, scene: Scene, duration_s: float) -> tuple[dict, float]:
    """Run ``sim`` from the quench until its sixth escape or ``duration_s``; τ_1 … τ_6 (None: not
    reached) and the time covered, s."""
    d = scene.materials.side_m
    obs = LayerObservables(side=d, box=scene.box, r_max=min(3 * d, 0.999 * (min(scene.box) - d)))
    tracker = EscapeTracker(side=d)

    def on_frame(f):
        if f.t >= 0.0:
            tracker.update(f, obs.compute(f))

    sim.on_frame = on_frame
    sim.run(until=duration_s, should_stop=lambda: tracker.n_c >= N_ESCAPES)
    return {str(k): tracker.tau_nc(k) for k in range(1, N_ESCAPES + 1)}, float(sim.t)


def run_law(law: str, protocol: str, lattice: int, gammas: list[float], seed: int, duration_s: float,
            materials: dict, done: set[str], out) -> None:
    todo = [g for g in gammas if key_of(law, protocol, lattice, g, seed, duration_s, materials) not in done]
    if not todo:
        return
    p = PROTOCOLS[protocol]
    scene, dt = scene_for(law, lattice, materials)

    def protocol_to(gamma_f):
        return QuenchProtocol.quench(p["gamma_0"], gamma_f, f0_hz=p["f0_hz"], f_hz=p["f_hz"],
                                     prep_s=p["prep_s"], duration_s=duration_s)

    with tempfile.TemporaryDirectory() as tmp:
        prepared = Path(tmp) / "prepared.npz"
        w0 = time.perf_counter()
        sim = Simulation(scene, protocol_to(todo[0]), seed=seed, dt=dt, threads=THREADS,
                         frame_interval_s=FRAME_S)
        if p["prep_s"] > 0:
            sim.run(until=0.0)
        sim.save_checkpoint(prepared)
        prep_wall = time.perf_counter() - w0
        for gamma_f in todo:
            sim = Simulation.resume(prepared, protocol=protocol_to(gamma_f), threads=THREADS,
                                    new_checkpoint_path=Path(tmp) / "run.npz")
            w0 = time.perf_counter()
            row = {"key": key_of(law, protocol, lattice, gamma_f, seed, duration_s, materials), "law": law,
                   "shared_contacts": LAWS[law], "materials": materials, "protocol": protocol, **p,
                   "lattice": lattice,
                   "gamma_f": gamma_f, "seed": seed, "duration_s": duration_s, "dt": dt, "threads": THREADS,
                   "prep_wall_s": round(prep_wall, 1)}
            try:
                row["tau_nc"], row["t_end_s"] = escapes_after(sim, scene, duration_s)
            except NumericalInstability as exc:
                row["failed"] = str(exc)
            row["wall_s"] = round(time.perf_counter() - w0, 1)
            row["max_overlap_d"] = sim.max_overlap_m / scene.materials.side_m
            out.write(json.dumps(row) + "\n")
            out.flush()
            print(f"{row['key']}: τ_nc {row.get('tau_nc')}, wall {row['wall_s']} s", flush=True)


def summary(rows: list[dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if "failed" not in r:
            others = json.dumps(r.get("materials", {}), sort_keys=True)
            groups.setdefault((r["protocol"], r["lattice"], r["gamma_f"], r["law"], others), []).append(r)
    out = []
    for (protocol, lattice, gamma_f, law, others), rs in sorted(groups.items()):
        for k in (1, 6):
            times = [(r["tau_nc"][str(k)], r["t_end_s"]) for r in rs]
            median = statistics.median(t if t is not None else end for t, end in times)
            censored = any(t is None and end <= median for t, end in times)
            out.append({"gamma_f": gamma_f, "f_hz": rs[0]["f_hz"], "protocol": protocol, "lattice": lattice,
                        "law": law, "n_c": k, "median_s": median, "bench_law_s": bench_tau_nc(k, gamma_f),
                        "runs": len(rs), "censored": censored,
                        "materials": {"shared_contacts": rs[0]["shared_contacts"], **json.loads(others)}})
    return out


def table(rows: list[dict]) -> str:
    lines = ["protocol  L   Γ_f   law     N_c  runs  median, s   bench, s  materials"]
    for s in rows:
        shown = ("≥ " if s["censored"] else "") + f"{s['median_s']:.2f}"
        others = ", ".join(f"{k} {v:g}" for k, v in s["materials"].items() if k != "shared_contacts")
        lines.append(f"{s['protocol']:9} {s['lattice']:<3} {s['gamma_f']:<5g} {s['law']:7} {s['n_c']:<4} "
                     f"{s['runs']:<5} {shown:>10}  {s['bench_law_s']:8.2f}  {others}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--laws", nargs="+", choices=sorted(LAWS), default=sorted(LAWS))
    ap.add_argument("--protocol", choices=sorted(PROTOCOLS), default="bench")
    ap.add_argument("--gamma-f", nargs="+", type=float, default=[4.2, 3.9, 3.6])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--lattice", type=int, default=30)
    ap.add_argument("--duration", type=float, default=6.0, help="s after the quench at most")
    ap.add_argument("--material", action="append", default=[], metavar="NAME=VALUE",
                    help="a twin.scene.Materials field for every run (repeatable)")
    ap.add_argument("--runs", type=Path, default=RESULTS, help="the runs file (the summary beside it, .json)")
    ap.add_argument("--table", action="store_true", help="print the table of the rows so far and stop")
    args = ap.parse_args(argv)
    try:
        materials = parse_materials(args.material, exclude=("shared_contacts",))
    except ValueError as exc:
        ap.error(str(exc))
    runs_path = args.runs
    runs_path.parent.mkdir(parents=True, exist_ok=True)
    rows = [json.loads(line) for line in runs_path.read_text().splitlines()] if runs_path.exists() else []
    if not args.table:
        done = {r["key"] for r in rows}
        with runs_path.open("a") as out:
            for seed in args.seeds:
                for law in args.laws:
                    run_law(law, args.protocol, args.lattice, args.gamma_f, seed, args.duration, materials,
                            done, out)
        rows = [json.loads(line) for line in runs_path.read_text().splitlines()]
    rows = summary(rows)
    runs_path.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
