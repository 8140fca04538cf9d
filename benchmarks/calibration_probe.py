"""Calibration probe: which cube–cube contact parameter moves a quenched layer (Γ_f = 4.25 unless told)
towards melting.

    .venv/bin/python benchmarks/calibration_probe.py --grid 0.3:0.47 0.6:0.47 0.9:0.47 0.3:0.235 \\
        0.6:0.235 0.9:0.235 --seeds 0 --duration 10
    .venv/bin/python benchmarks/calibration_probe.py --lattice 30 --duration 6   # the study's 30 × 30
    .venv/bin/python benchmarks/calibration_probe.py --table     # the table of the results so far
    .venv/bin/python benchmarks/calibration_probe.py --markdown  # the same as a Markdown table
    .venv/bin/python benchmarks/calibration_probe.py --lattice 16 --duration 8 --prep-s 5   # Γ₀ first
    .venv/bin/python benchmarks/calibration_probe.py --lattice 16 --duration 8 --margin 0.16  # 98 % full

Each point ``restitution:friction[:k_n]`` (twin.scene.Materials ``restitution_cube`` : ``friction_cube``
: ``k_n``; every other field at its default) × seed is one run of an N × N lattice (``--lattice``,
default 10) with the standard preset (its step follows k_n), straight from the study's initial lattice
to Γ_f (``--gamma-f``, default 4.25) at 60 Hz (``QuenchProtocol.quench(0, Γ_f, prep_s=0, f_hz=60,
duration_s=...)``) — or after ``--prep-s`` s at Γ₀ = 1.68 (60 Hz, the amplitude switched as in the study's
simulation), frames before the quench not analysed — in a box ``--margin`` λ / d wider than the lattice
(default the study's 0.3), on ``threads=2``, cut at ``--duration`` s of simulated time or as soon as the
MeltingDetector (its defaults: Φ_s ≤ 0.2 held for 2 s) confirms τ_m.

Not every cube Φ_s counts out of the crystal is liquid: with low cube–cube friction whole rows slip by
part of a site along their neighbours and stay upright and aligned with the lattice, their bonds no
longer square (ψ₄ < 0.7). Each frame also records ``n_slip``, the cubes the observables call slipped
(twin.observables: in the layer, upright and aligned, not solid) — slipped rather than molten.

Frames are taken every 1/29 s, deliberately *not* commensurate with the 60 Hz shaking (a 1/30 s
frame interval is exactly two plate periods, so every frame would see the same phase of the
shaking). Per run: Φ_s(t) and N_c(t) (twin.observables.EscapeTracker) at every frame, τ_m or its
censored lower bound, τ_{N_c} for N_c = 1 … 6, wall time and the settings. The table also gives the
mean Φ_s over the last 2 s of the run, a number that still moves when τ_m is censored.

Results: benchmarks/results/calibration_probe.jsonl (one line per run, appended; a rerun skips the
points already there, keyed by every setting); ``--runs FILE`` reads another results file of the same
form. The files calibration_probe_v1.jsonl and _v2.jsonl beside it come from older versions of the
observables and of the engine (an N_c that counted cubes jumping in place and layer regions in flight;
a tangential spring without its averaged onset, twin.kernels.contacts.onset_spring) and are not
comparable with current runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from drivers.protocol import QuenchProtocol  # noqa: E402
from server.commands.sweep import parse_materials  # noqa: E402
from twin.engine import NumericalInstability, Simulation  # noqa: E402
from twin.observables import EscapeTracker, LayerObservables, MeltingDetector  # noqa: E402
from twin.presets import apply_preset  # noqa: E402
from twin.scene import Materials, Scene  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
RUNS = RESULTS / "calibration_probe.jsonl"
GAMMA_F = 4.25
GAMMA_0 = 1.68
F_HZ = 60.0
FRAME_S = 1.0 / 29.0
THREADS = 2
TAIL_S = 2.0


@dataclass(frozen=True)
class Probe:
    """One probe's settings, all but the seed and the duration. ``others``: other Materials fields as
    sorted (name, value) pairs; ``prep_s``: seconds at Γ₀ = GAMMA_0 (60 Hz) before the quench, 0 for the
    study's straight start; ``margin``: λ / d, the box's slack (N d + λ wide)."""

    restitution: float
    friction: float
    k_n: float = Materials.k_n
    lattice: int = 10
    model: str = "spherocube"
    gamma_f: float = GAMMA_F
    others: tuple = ()
    prep_s: float = 0.0
    margin: float = Scene.margin

    def key(self, seed: int, duration_s: float) -> str:
        # the first runs were all 10 × 10 spherocubes and keyed without the settings added since
        size = "" if self.lattice == 10 else f":L{self.lattice}"
        shape = "" if self.model == "spherocube" else f":{self.model}"
        stiff = "" if self.k_n == Materials.k_n else f":k{self.k_n:g}"
        shaking = "" if self.gamma_f == GAMMA_F else f":G{self.gamma_f:g}"
        rest = "".join(f":{k}={v:g}" for k, v in self.others)
        prep = "" if self.prep_s == 0 else f":P{self.prep_s:g}"
        box = "" if self.margin == Scene.margin else f":M{self.margin:g}"
        return (f"e{self.restitution:g}:mu{self.friction:g}:s{seed}:d{duration_s:g}"
                f"{size}{shape}{stiff}{shaking}{rest}{prep}{box}")


def one_run(probe: Probe, seed: int, duration_s: float) -> dict:
    mat = Materials(restitution_cube=probe.restitution, friction_cube=probe.friction, k_n=probe.k_n,
                    **dict(probe.others))
    applied = apply_preset("standard", Scene(lattice=(probe.lattice, probe.lattice), materials=mat,
                                             model=probe.model, margin=probe.margin))
    scene = applied.scene
    d = scene.materials.side_m
    obs = LayerObservables(side=d, box=scene.box, r_max=min(3 * d, 0.999 * (min(scene.box) - d)))
    tracker = EscapeTracker(side=d)
    det = MeltingDetector()
    t_list, phi, n_c, n_slip = [], [], [], []

    def on_frame(f):
        t = float(f.t)
        if t < 0.0:
            return  # preparing at Γ₀: escapes and melting count from the quench
        r = obs.compute(f)
        tracker.update(f, r)
        t_list.append(t)
        phi.append(float(r.phi_s))
        n_c.append(int(tracker.n_c))
        n_slip.append(int(r.slipped_mask.sum()))
        det.update(t, float(r.phi_s))

    protocol = QuenchProtocol.quench(GAMMA_0, probe.gamma_f, f0_hz=F_HZ, f_hz=F_HZ, prep_s=probe.prep_s,
                                     duration_s=duration_s)
    sim = Simulation(scene, protocol, seed=seed, dt=applied.dt, threads=THREADS, frame_interval_s=FRAME_S,
                     on_frame=on_frame)
    rec = {"key": probe.key(seed, duration_s),
           "restitution_cube": probe.restitution, "friction_cube": probe.friction, "seed": seed,
           "lattice": probe.lattice, "model": probe.model, "gamma_f": probe.gamma_f, "f_hz": F_HZ,
           "prep_s": probe.prep_s, "gamma_0": GAMMA_0, "margin": probe.margin,
           "duration_s": duration_s, "frame_interval_s": FRAME_S, "threads": THREADS, "dt": applied.dt,
           "preset": "standard", "materials": asdict(scene.materials),
           "melting_detector": {"phi_liquid": det.phi_liquid, "phi_recover": det.phi_recover,
                                "hold_s": det.hold_s}}
    rec["frame_interval_actual_s"] = sim.steps_per_frame * sim.dt
    w0 = time.perf_counter()
    try:
        summ = sim.run(should_stop=lambda: det.value_s is not None)
        rec["steps"] = summ.steps
    except NumericalInstability as exc:
        rec["failed"] = str(exc)
    rec["wall_s"] = time.perf_counter() - w0
    rec["t_end_s"] = t_list[-1] if t_list else 0.0
    rec["t"], rec["phi_s"], rec["n_c"], rec["n_slip"] = t_list, phi, n_c, n_slip
    rec["tau_m"] = det.result(rec["t_end_s"]).to_dict()
    rec["tau_nc"] = {str(k): tracker.tau_nc(k) for k in range(1, 7)}
    return rec


def row_of(r: dict) -> dict:
    t = np.asarray(r["t"], float)
    phi = np.asarray(r["phi_s"], float)
    tail = phi[t >= t[-1] - TAIL_S] if t.size else phi
    tau = r["tau_m"]
    return {"restitution_cube": r["restitution_cube"], "friction_cube": r["friction_cube"], "seed": r["seed"],
            "lattice": r["lattice"], "model": r.get("model", "spherocube"), "k_n": r["materials"]["k_n"],
            "gamma_f": r["gamma_f"],
            "t_end_s": round(r["t_end_s"], 3),
            "tau_m_s": tau["value_s"], "tau_m_lower_s": tau["lower_bound_s"],
            "phi_s_tail_mean": float(tail.mean()) if tail.size else None,
            "n_c_end": r["n_c"][-1] if r["n_c"] else None,
            "n_slip_tail_mean": (float(np.asarray(r["n_slip"], float)[t >= t[-1] - TAIL_S].mean())
                                 if r.get("n_slip") else None),
            "tau_nc": r["tau_nc"], "wall_s": round(r["wall_s"], 1), "failed": r.get("failed")}


def sort_key(r: dict) -> tuple:
    return (r["lattice"], r["gamma_f"], r.get("model", "spherocube"), r["materials"]["k_n"],
            r["restitution_cube"], r["friction_cube"], r["seed"])


def model_of(r: dict) -> str:
    """The shape model, any Materials field other than ε, μ_m and k_n that differs from default, a
    preparation at Γ₀ and a box other than the study's."""
    default = asdict(Materials())
    others = [f"{k} = {v:g}" for k, v in r["materials"].items()
              if k not in ("restitution_cube", "friction_cube", "k_n") and v != default[k]]
    if r.get("prep_s"):
        others.append(f"{r['prep_s']:g} s at Γ₀ = {r['gamma_0']:g} first")
    if r.get("margin", Scene.margin) != Scene.margin:
        others.append(f"λ = {r['margin']:g} d")
    return ", ".join([r.get("model", "spherocube"), *others])


def markdown_table(runs) -> str:
    lines = ["| lattice | Γ_f | model | k_n, N/m | ε_cube | μ_m | seed | dt, µs | simulated, s | N_c at end "
             "| τ_1, s | τ_6, s | Φ_s, last 2 s | slipped, last 2 s | τ_m, s | wall, s |", "|" + "---|" * 16]
    for r in sorted(runs, key=sort_key):
        row = row_of(r)
        tau1, tau6 = row["tau_nc"]["1"], row["tau_nc"]["6"]
        tau = (f"{row['tau_m_s']:.2f}" if row["tau_m_s"] is not None
               else f"> {row['tau_m_lower_s']:.2f}")
        slip = "-" if row["n_slip_tail_mean"] is None else f"{row['n_slip_tail_mean']:.0f}"
        lines.append(
            f"| {r['lattice']} | {r['gamma_f']:g} | {model_of(r)} "
            f"| {r['materials']['k_n']:.3g} "
            f"| {r['restitution_cube']:g} "
            f"| {r['friction_cube']:g} | {r['seed']} "
            f"| {1e6 * r['dt']:g} | {row['t_end_s']:g} | {row['n_c_end']} "
            f"| {'-' if tau1 is None else f'{tau1:.2f}'} | {'-' if tau6 is None else f'{tau6:.2f}'} "
            f"| {row['phi_s_tail_mean']:.2f} | {slip} | {tau} | {row['wall_s']:.0f} |")
    return "\n".join(lines)


def load(path: Path) -> dict:
    if not path.exists():
        return {}
    return {json.loads(line)["key"]: json.loads(line) for line in path.read_text().splitlines() if line}


def parse_point(s: str) -> tuple[float, float, float]:
    """``restitution:friction`` or ``restitution:friction:k_n`` (N/m; default Materials.k_n)."""
    parts = s.split(":")
    if len(parts) not in (2, 3):
        raise SystemExit(f"calibration_probe: point {s!r}: need restitution:friction[:k_n]")
    return float(parts[0]), float(parts[1]), float(parts[2]) if len(parts) == 3 else Materials.k_n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--grid", nargs="+", default=["0.6:0.47"],
                    help="points restitution:friction[:k_n], k_n in N/m")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (at most)")
    ap.add_argument("--lattice", type=int, default=10, help="N of the N × N lattice")
    ap.add_argument("--gamma-f", type=float, default=GAMMA_F, help="Γ_f of the quench")
    ap.add_argument("--material", action="append", default=[], metavar="FIELD=VALUE",
                    help="another twin.scene.Materials field for every point, e.g. friction_wall=0.35 "
                         "(ε, μ_m and k_n go in the points)")
    ap.add_argument("--model", default="spherocube", choices=["spherocube", "wireframe"],
                    help="cube shape (the study's own is wireframe)")
    ap.add_argument("--prep-s", type=float, default=0.0,
                    help=f"seconds at Γ₀ = {GAMMA_0} (60 Hz) before the quench (default 0: straight to Γ_f)")
    ap.add_argument("--margin", type=float, default=Scene.margin,
                    help="λ / d, the box's slack: N d + λ wide (the study's 0.3 fills 98 %% of a 30 × 30 "
                         "floor; the same filling on 16 × 16 is 0.16)")
    ap.add_argument("--runs", type=Path, default=RUNS, help="the JSONL file of results (appended to)")
    ap.add_argument("--table", action="store_true", help="only print the table of the results so far")
    ap.add_argument("--markdown", action="store_true", help="that table in Markdown")
    args = ap.parse_args(argv)
    try:
        others = parse_materials(args.material, exclude=("restitution_cube", "friction_cube", "k_n"))
    except ValueError as exc:
        ap.error(str(exc))
    if not (args.prep_s >= 0 and args.margin >= 0):
        ap.error(f"--prep-s {args.prep_s}, --margin {args.margin}: both must be ≥ 0")
    done = load(args.runs)
    if args.markdown:
        print(markdown_table(done.values()))
        return 0
    if not args.table:
        for seed in args.seeds:
            for point in args.grid:
                e, mu, k_n = parse_point(point)
                probe = Probe(e, mu, k_n, args.lattice, args.model, args.gamma_f,
                              tuple(sorted(others.items())), args.prep_s, args.margin)
                key = probe.key(seed, args.duration)
                if key in done:
                    continue
                rec = one_run(probe, seed, args.duration)
                args.runs.parent.mkdir(parents=True, exist_ok=True)
                with args.runs.open("a") as fh:
                    fh.write(json.dumps(rec) + "\n")
                done[key] = rec
                print(json.dumps(row_of(rec)), flush=True)
    for r in sorted(done.values(), key=sort_key):
        print(json.dumps(row_of(r)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
