"""Finite size of the melting layer: Φ_s(t) and τ_m after a quench (Γ_f = 4.25 unless told) for N × N
lattices, over seeds.

    .venv/bin/python benchmarks/finite_size.py --lattices 10 16 20 30 --seeds 3 --duration 3
    .venv/bin/python benchmarks/finite_size.py --table           # the table from the results so far
    .venv/bin/python benchmarks/finite_size.py --ci              # 6 × 6, one seed, 0.3 s (< 1 min)
    .venv/bin/python benchmarks/finite_size.py --lattices 10 16 20 --seeds 2 --duration 20 \
        --material friction_cube=0.05                                # a material pair that melts
    .venv/bin/python benchmarks/finite_size.py --lattices 10 16 20 30 --seeds 3 --duration 8 \
        --gamma-f 8                                      # where the default materials melt

Each (lattice, seed) is one run with the standard preset from the study's initial lattice straight at
Γ_f (``--gamma-f``, 60 Hz), cut at ``--duration`` s or when it has melted; ``--material FIELD=VALUE``
overrides the default materials (twin.scene.Materials). Per run: Φ_s every 20 ms, the
half-melting time t½ (first time the 0.2 s running mean of Φ_s is ≤ 0.5), and τ_m from
twin.observables.MeltingDetector with its defaults except ``hold_s`` = 0.5 s (the runs are short); a
run that has not melted gives a censored lower bound. The table compares each lattice's mean t½ and
Φ_s(t) with the largest lattice measured, with the sampling error over seeds.

Results: benchmarks/results/finite_size.jsonl (one line per run, appended; a rerun skips done runs).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from drivers.protocol import QuenchProtocol  # noqa: E402
from server.commands.sweep import parse_materials  # noqa: E402
from twin.engine import NumericalInstability, Simulation  # noqa: E402
from twin.observables import LayerObservables, MeltingDetector  # noqa: E402
from twin.presets import apply_preset  # noqa: E402
from twin.scene import Materials, Scene  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
RUNS = RESULTS / "finite_size.jsonl"
GAMMA_F = 4.25
FRAME_S = 0.02


def material_key(materials: dict) -> str:
    """"" for the default materials (the first runs were keyed without), else ":field=value,…"."""
    return "".join(f":{k}={v:g}" for k, v in sorted(materials.items()))


def run_key(lattice: int, seed: int, duration_s: float, materials: dict, gamma_f: float) -> str:
    # the first runs were all at Γ_f = 4.25 and keyed without it
    shaking = "" if gamma_f == GAMMA_F else f":G{gamma_f:g}"
    return f"{lattice}:{seed}:{duration_s}{material_key(materials)}{shaking}"


def one_run(lattice: int, seed: int, duration_s: float, threads: int | None = None,
            materials: dict | None = None, gamma_f: float = GAMMA_F) -> dict:
    materials = materials or {}
    applied = apply_preset("standard", Scene(lattice=(lattice, lattice), materials=Materials(**materials)))
    scene = applied.scene
    d = scene.materials.side_m
    obs = LayerObservables(side=d, box=scene.box, r_max=min(3 * d, 0.999 * (min(scene.box) - d)))
    det = MeltingDetector(hold_s=0.5)
    t_list, phi = [], []

    def on_frame(f):
        r = obs.compute(f)
        t_list.append(float(f.t))
        phi.append(float(r.phi_s))
        det.update(float(f.t), float(r.phi_s))

    sim = Simulation(scene, QuenchProtocol.quench(0.0, gamma_f, prep_s=0, f_hz=60.0, duration_s=duration_s),
                     seed=seed, dt=applied.dt, threads=threads, frame_interval_s=FRAME_S, on_frame=on_frame)
    rec = {"key": run_key(lattice, seed, duration_s, materials, gamma_f), "lattice": lattice,
           "seed": seed, "gamma_f": gamma_f, "duration_s": duration_s, "dt": applied.dt,
           "materials": materials}
    w0 = time.perf_counter()
    try:
        summ = sim.run(should_stop=lambda: det.value_s is not None)
        rec["steps"] = summ.steps
    except NumericalInstability as exc:
        rec["failed"] = str(exc)
    rec["wall_s"] = time.perf_counter() - w0
    rec["t"], rec["phi_s"] = t_list, phi
    rec["t_half_s"] = t_half(t_list, phi)
    rec["tau_m"] = det.result(t_list[-1]).to_dict()
    return rec


SMOOTH_S = 0.2
"""Φ_s is averaged over this window before t½ is read: at Γ = 4.25 a frame that catches the layer in
flight shows it tilted and Φ_s flickers between ~0.2 and 1 from one 20 ms frame to the next."""


def smoothed(phi: list[float]) -> np.ndarray:
    w = max(1, int(round(SMOOTH_S / FRAME_S)))
    return np.convolve(np.asarray(phi, float), np.ones(w) / w, mode="valid")


def t_half(t: list[float], phi: list[float]) -> float | None:
    """First time the running mean of Φ_s (window SMOOTH_S, stamped at its end) is ≤ 0.5, s."""
    sm = smoothed(phi)
    below = np.where(sm <= 0.5)[0]
    return float(t[below[0] + len(t) - sm.size]) if below.size else None


def table(recs: list[dict]) -> list[dict]:
    """Per lattice: runs, mean t½ (censored runs counted at the run's end, flagged), Φ_s at the end,
    and their differences from the largest lattice."""
    rows = []
    for n in sorted({r["lattice"] for r in recs}):
        rs = [r for r in recs if r["lattice"] == n and "failed" not in r]
        for r in rs:
            r["t_half_s"] = t_half(r["t"], r["phi_s"])
        halves = [r["t_half_s"] if r["t_half_s"] is not None else r["duration_s"] for r in rs]
        cens = sum(r["t_half_s"] is None for r in rs)
        melted = [r["tau_m"]["value_s"] for r in rs if not r["tau_m"]["censored"]]
        t_end = min(r["t"][-1] for r in rs)  # a run stops early once it has melted
        phi_end = [float(smoothed([p for t, p in zip(r["t"], r["phi_s"], strict=True) if t <= t_end])[-1])
                   for r in rs]
        rows.append({"lattice": n, "duration_s": rs[0]["duration_s"], "runs": len(rs),
                     "t_half_mean_s": float(np.mean(halves)),
                     "t_half_sem_s": float(np.std(halves, ddof=1) / math.sqrt(len(rs))) if len(rs) > 1
                     else None, "t_half_censored": cens, "tau_m_melted": len(melted),
                     "tau_m_mean_s": float(np.mean(melted)) if melted else None,
                     "tau_m_sem_s": float(np.std(melted, ddof=1) / math.sqrt(len(melted)))
                     if len(melted) > 1 else None,
                     "phi_s_end_mean": float(np.mean(phi_end)), "t_end_s": t_end,
                     "cube_steps_per_s": float(np.median([n * n * r["steps"] / r["wall_s"] for r in rs]))})
    big = rows[-1]
    for row in rows:
        row["t_half_rel_diff"] = abs(row["t_half_mean_s"] - big["t_half_mean_s"]) / big["t_half_mean_s"]
        row["phi_s_end_abs_diff"] = abs(row["phi_s_end_mean"] - big["phi_s_end_mean"])
        every_run_melted = row["tau_m_melted"] == row["runs"] and big["tau_m_melted"] == big["runs"]
        row["tau_m_rel_diff"] = (abs(row["tau_m_mean_s"] - big["tau_m_mean_s"]) / big["tau_m_mean_s"]
                                 if every_run_melted else None)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lattices", type=int, nargs="+", default=[10, 16, 20, 30])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    ap.add_argument("--gamma-f", type=float, default=GAMMA_F, help="Γ_f of the quench")
    ap.add_argument("--table", action="store_true", help="only print the table of the results so far")
    ap.add_argument("--ci", action="store_true", help="6 × 6, one seed, 0.3 s; writes nothing")
    ap.add_argument("--material", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a calibrated material, e.g. friction_cube=0.05 (repeatable)")
    args = ap.parse_args(argv)
    try:
        materials = parse_materials(args.material)
    except ValueError as exc:
        ap.error(str(exc))
    if args.ci:
        rec = one_run(6, 0, 0.3)
        print(json.dumps({k: rec[k] for k in ("lattice", "t_half_s", "tau_m", "wall_s")}))
        return 0
    done = {}
    if RUNS.exists():
        done = {json.loads(line)["key"]: json.loads(line) for line in RUNS.read_text().splitlines() if line}
    if not args.table:
        for n in args.lattices:
            for seed in range(args.seeds):
                key = run_key(n, seed, args.duration, materials, args.gamma_f)
                if key in done:
                    continue
                rec = one_run(n, seed, args.duration, materials=materials, gamma_f=args.gamma_f)
                print(f"{n}×{n} seed {seed}: t½ {rec['t_half_s']}, τ_m {rec['tau_m']}, "
                      f"wall {rec['wall_s']:.0f} s", flush=True)
                RESULTS.mkdir(parents=True, exist_ok=True)
                with RUNS.open("a") as fh:
                    fh.write(json.dumps(rec) + "\n")
                done[key] = rec
    rows = []
    groups = {(r["gamma_f"], r["duration_s"], material_key(r.get("materials", {}))) for r in done.values()}
    for gamma_f, dur, mat in sorted(groups):
        part = table([r for r in done.values() if r["gamma_f"] == gamma_f and r["duration_s"] == dur
                      and material_key(r.get("materials", {})) == mat])
        rows += [{**row, "gamma_f": gamma_f, "materials": mat.lstrip(":")} for row in part]
    (RESULTS / "finite_size_table.json").write_text(json.dumps(rows, indent=1))
    for r in rows:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
