"""Speed against accuracy of the twin: each knob's error on the reference scenes and what it costs.

    .venv/bin/python benchmarks/speed_accuracy.py presets      # presets on scenes 1–3 + 900-cube cost
    .venv/bin/python benchmarks/speed_accuracy.py cost         # presets' cost, interleaved rounds
    .venv/bin/python benchmarks/speed_accuracy.py knobs        # dt, stiffness, model, lattice, threads,
                                                               # frame interval (resumable)
    .venv/bin/python benchmarks/speed_accuracy.py chart        # docs/speed_accuracy.html (+ .png)
    .venv/bin/python benchmarks/speed_accuracy.py all --ci     # the reduced version (CI, < 2 min)

Errors are against the converged reference run (twin.presets.REFERENCE: default materials at 1/10 of
the stability bound) on the same scene; the single-cube scenes are twin.accuracy_scenes (drop, incline,
vibrated plate), the layer scene is a 10 × 10 lattice at Γ = 2 for 0.1 s (rattling amplitude, first
g(r) peak; the lattice knob compares with the 16 × 16 lattice instead).
Wall times are medians of ``--repeats`` runs; the numba kernels come from the on-disk cache, so no
first compile is in them. The machine this ran on was shared with other work: absolute figures are
noisy, ratios less so.

Results: benchmarks/results/presets.json and benchmarks/results/speed_accuracy.jsonl (one JSON object
per measured point, appended as it is measured; a rerun skips the points already there).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from drivers.protocol import QuenchProtocol  # noqa: E402
from twin import accuracy_scenes as A  # noqa: E402
from twin.engine import NumericalInstability, Simulation  # noqa: E402
from twin.presets import PRESETS, REFERENCE, Settings  # noqa: E402
from twin.scene import Scene  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
POINTS = RESULTS / "speed_accuracy.jsonl"
PRESETS_JSON = RESULTS / "presets.json"
LAYER_GAMMA = 2.0


def machine() -> dict:
    import os

    return {"machine": platform.platform(), "python": platform.python_version(),
            "cpus": os.cpu_count(), "load_avg_1min": os.getloadavg()[0],
            "note": "machine shared with other engineers' work while measuring"}


# --------------------------------------------------------------------------- single-cube scenes
def measure_scenes(settings: Settings, scenes=("drop", "incline", "plate")) -> dict[str, A.SceneResult]:
    return {name: A.SCENES[name](settings) for name in scenes}


def scene_record(res: dict[str, A.SceneResult]) -> dict:
    return {name: {"values": r.values, "steps": r.steps, "wall_s": r.wall_s, "samples": r.samples}
            for name, r in res.items()}


# --------------------------------------------------------------------------- lattice cost
def lattice_cost(settings: Settings, lattice: int = 30, gamma: float = 4.25, sim_s: float = 0.01,
                 repeats: int = 3, threads: int | None = None, model: str | None = None,
                 frame_interval_s: float = 0.02) -> dict:
    """Cube-steps per wall second and real-time factor of an N × N layer at Γ (median of repeats)."""
    base = Scene(lattice=(lattice, lattice), model=model or "spherocube")
    scene = settings.scene(base)
    dt = settings.dt_for(scene.materials)
    proto = QuenchProtocol.quench(0.0, gamma, prep_s=0, f_hz=60.0, duration_s=1.0)
    rates = []
    for rep in range(repeats):
        sim = Simulation(scene, proto, seed=rep, dt=dt, threads=threads, frame_interval_s=frame_interval_s)
        sim.run(until=0.2 * sim_s)  # first chunks (thread pool start-up) are not timed
        s0, w0 = sim.step, time.perf_counter()
        sim.run(until=1.2 * sim_s)
        rates.append((sim.step - s0) / (time.perf_counter() - w0))
    steps_per_s = statistics.median(rates)
    n = lattice * lattice
    return {"lattice": lattice, "n_cubes": n, "gamma": gamma, "dt": dt, "threads": threads,
            "model": scene.model, "frame_interval_s": frame_interval_s,
            "steps_per_s": steps_per_s, "cube_steps_per_s": steps_per_s * n,
            "real_time_factor": steps_per_s * dt, "repeats": repeats}


# --------------------------------------------------------------------------- presets
def cmd_presets(args) -> dict:
    scenes = ("drop", "incline") if args.ci else ("drop", "incline", "plate")
    t0 = time.perf_counter()
    ref = measure_scenes(REFERENCE, scenes)
    out = {"command": " ".join(sys.argv), **machine(), "reference": {
        "settings": REFERENCE.to_dict(), "scenes": scene_record(ref)}, "presets": {}}
    for name, p in PRESETS.items():
        res = measure_scenes(p.settings, scenes)
        errs = A.errors(res, ref)
        cost = lattice_cost(p.settings, lattice=10 if args.ci else 30, sim_s=0.002 if args.ci else 0.01,
                            repeats=1 if args.ci else args.repeats)
        out["presets"][name] = {"settings": p.settings.to_dict(), "scenes": scene_record(res),
                                "errors": errs, "cost": cost}
        print(f"{name:10s} " + " ".join(f"{k}={v:.3g}" for k, v in errs.items()))
        print(f"{'':10s} {cost['n_cubes']} cubes: {cost['cube_steps_per_s']:.3g} cube-steps/s, "
              f"real-time factor {cost['real_time_factor']:.3g}")
    if "plate" in scenes:
        hops = ref["plate"].samples["hops"]
        out["hop_ks_sampling_5pct"] = {
            n: A.ks_sampling(len(hops), len(r["scenes"]["plate"]["samples"]["hops"]))
            for n, r in out["presets"].items()}
    out["elapsed_s"] = time.perf_counter() - t0
    if not args.ci:
        PRESETS_JSON.write_text(json.dumps(out, indent=1))
        print(f"wrote {PRESETS_JSON}")
    return out


def cmd_cost(args) -> dict:
    """Each preset's cost on a 30 × 30 layer at Γ = 4.25: ``--repeats`` rounds with the presets
    interleaved, so that the shared machine's load falls on all of them alike; medians."""
    rows = {n: [] for n in PRESETS}
    for _ in range(args.repeats):
        for n, p in PRESETS.items():
            rows[n].append(lattice_cost(p.settings, lattice=30, sim_s=0.01, repeats=1))
    out = {"command": " ".join(sys.argv), **machine(), "presets": {}}
    for n, rs in rows.items():
        rate = statistics.median(r["cube_steps_per_s"] for r in rs)
        out["presets"][n] = {"dt": rs[0]["dt"], "cube_steps_per_s_median": rate,
                             "cube_steps_per_s_all": [r["cube_steps_per_s"] for r in rs],
                             "real_time_factor": rate / 900 * rs[0]["dt"]}
        print(n, out["presets"][n])
    (RESULTS / "presets_cost.json").write_text(json.dumps(out, indent=1))
    return out


# --------------------------------------------------------------------------- layer scene (scene 4)
def layer_scene(settings: Settings, lattice: int = 10, sim_s: float = 0.1, threads: int | None = 1,
                frame_interval_s: float = 0.005, model: str | None = None, seed: int = 0) -> dict:
    """Scene 4 (shortened): an N × N layer at Γ = 2. Rattling amplitude (rms in-plane distance from each
    cube's mean position over the second half, m), first g(r) peak height, wall time."""
    from twin.observables import LayerObservables

    base = Scene(lattice=(lattice, lattice), model=model or "spherocube")
    scene = settings.scene(base)
    dt = settings.dt_for(scene.materials)
    frames = []
    sim = Simulation(scene, QuenchProtocol.quench(0.0, LAYER_GAMMA, prep_s=0, f_hz=60.0, duration_s=sim_s),
                     seed=seed, dt=dt, threads=threads, frame_interval_s=frame_interval_s,
                     on_frame=frames.append, force_dt=settings.force_dt)
    summ = sim.run()
    late = [f for f in frames if f.t >= 0.5 * sim_s]
    xy = np.stack([f.positions[:, :2] for f in late])
    rattle = float(np.sqrt(((xy - xy.mean(axis=0)) ** 2).sum(axis=2).mean()))
    d = scene.materials.side_m
    obs = LayerObservables(side=d, box=scene.box, r_max=min(3.0 * d, 0.999 * (min(scene.box) - d)))
    peaks = []
    for f in late[:: max(1, len(late) // 10)]:
        r = obs.compute(f)
        near = (r.rdf_r > 0.8 * d) & (r.rdf_r < 1.2 * d)
        peaks.append(float(r.rdf_g[near].max()))
    return {"rattle": rattle, "g1_peak": float(np.mean(peaks)), "steps": summ.steps, "wall_s": summ.wall_s,
            "dt": dt, "max_overlap_m": summ.max_overlap_m}


# --------------------------------------------------------------------------- knobs
def _done_keys() -> set[str]:
    if not POINTS.exists():
        return set()
    return {json.loads(line)["key"] for line in POINTS.read_text().splitlines() if line.strip()}


def _append(rec: dict) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    with POINTS.open("a") as fh:
        fh.write(json.dumps(rec) + "\n")


def knob_points(ci: bool) -> list[dict]:
    """The study's points: (knob, value, scene family, settings, layer options)."""
    pts = []
    dt_fracs = (0.2, 0.8) if ci else (0.1, 0.2, 0.4, 0.6, 0.8, 0.95)
    k_scales = (0.25, 1.0) if ci else (0.0625, 0.25, 0.5, 1.0, 2.0)
    for f in dt_fracs:
        pts.append({"knob": "dt", "value": f, "family": "cube", "settings": Settings(dt_fraction=f)})
    for k in k_scales:
        pts.append({"knob": "stiffness", "value": k, "family": "cube",
                    "settings": Settings(k_scale=k, dt_fraction=0.8)})
    if not ci:
        for f in (0.2, 0.8):
            pts.append({"knob": "dt", "value": f, "family": "layer", "settings": Settings(dt_fraction=f)})
        for k in (0.25, 1.0):
            pts.append({"knob": "stiffness", "value": k, "family": "layer",
                        "settings": Settings(k_scale=k, dt_fraction=0.8)})
        for model in ("spherocube", "wireframe"):
            pts.append({"knob": "model", "value": model, "family": "layer",
                        "settings": Settings(model=model)})
        for lat in (6, 10, 16):
            pts.append({"knob": "lattice", "value": lat, "family": "layer", "settings": Settings(),
                        "layer": {"lattice": lat}})
        for th in (1, 2):
            pts.append({"knob": "threads", "value": th, "family": "layer", "settings": Settings(),
                        "layer": {"threads": th}})
        for fi in (0.02, 0.005, 0.001):
            pts.append({"knob": "frame_interval", "value": fi, "family": "layer", "settings": Settings(),
                        "layer": {"frame_interval_s": fi}})
    for p in pts:
        p["key"] = f"{p['family']}:{p['knob']}={p['value']}" + (":ci" if ci else "")
    return pts


def cmd_knobs(args) -> list[dict]:
    done = set() if args.ci else _done_keys()
    layer_sim_s = 0.1
    ref_cube = ref_layer = ref_lattice = None
    out = []
    for p in knob_points(args.ci):
        if p["key"] in done:
            print(f"skip {p['key']} (already in {POINTS.name})")
            continue
        rec = {"key": p["key"], "knob": p["knob"], "value": p["value"], "family": p["family"],
               "settings": p["settings"].to_dict(), "load_avg_1min": machine()["load_avg_1min"]}
        try:
            if p["family"] == "cube":
                scenes = ("drop", "incline") if args.ci else ("drop", "incline", "plate")
                if ref_cube is None:
                    ref_cube = measure_scenes(REFERENCE, scenes)
                res = measure_scenes(p["settings"], scenes)
                rec["errors"] = A.errors(res, ref_cube)
                rec["steps"] = sum(r.steps for r in res.values())
                rec["wall_s"] = sum(r.wall_s for r in res.values())
                rec["values"] = {n: r.values for n, r in res.items()}
            else:
                opts = p.get("layer", {})
                lat = opts.get("lattice", 10)
                if p["knob"] == "lattice":
                    # finite size: against the largest lattice of the knob, at the same settings
                    if ref_lattice is None:
                        ref_lattice = layer_scene(Settings(), lattice=16, sim_s=layer_sim_s)
                    ref = ref_lattice
                else:
                    if ref_layer is None:
                        ref_layer = layer_scene(REFERENCE, sim_s=layer_sim_s)
                    ref = ref_layer
                got = layer_scene(p["settings"], sim_s=layer_sim_s, **opts)
                rec["errors"] = {"rattle": abs(got["rattle"] - ref["rattle"]) / ref["rattle"],
                                 "g1_peak": abs(got["g1_peak"] - ref["g1_peak"]) / ref["g1_peak"]}
                rec.update({k: got[k] for k in ("steps", "wall_s", "dt", "rattle", "g1_peak")})
                rec["cube_steps_per_s"] = got["steps"] * lat * lat / got["wall_s"]
        except (NumericalInstability, RuntimeError) as exc:
            # RuntimeError: a scene that could not measure its observable (e.g. no take-off from rest
            # when the cube chatters); recorded as failed, left out of the chart
            rec["failed"] = str(exc)
        print(f"{p['key']:32s} " + (rec.get("failed", "")[:60] or
              f"wall {rec['wall_s']:.2f} s  " + " ".join(f"{k}={v:.3g}" for k, v in rec["errors"].items())))
        out.append(rec)
        if not args.ci:
            _append(rec)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("presets", "cost", "knobs", "chart", "all"))
    ap.add_argument("--ci", action="store_true", help="reduced version (< 2 min); writes no results")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.what in ("presets", "all"):
        cmd_presets(args)
    if args.what == "cost":
        cmd_cost(args)
    if args.what in ("knobs", "all"):
        cmd_knobs(args)
    if args.what in ("chart", "all") and not args.ci:
        from benchmarks.speed_accuracy_chart import write_chart

        write_chart()
    print(f"elapsed {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

