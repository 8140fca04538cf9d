"""Energy drift of the undamped, frictionless twin against the time step, and which contacts cause it.

    .venv/bin/python benchmarks/energy_drift.py                 # dt = recommended / 1, 1.25, 1.5, 2, 3
    .venv/bin/python benchmarks/energy_drift.py --divisors 1 4
    .venv/bin/python benchmarks/energy_drift.py --divisors 1 --seeds 0 1 2 3 4 5 6 7 8 9 10 11

The scene of tests/test_twin_dynamics.py::test_energy_is_conserved_without_damping_and_friction
(twin.accuracy_scenes.tumbling_box): 4 cubes tumbling in a closed 3.2 d box under gravity, ε = 1 and
μ = 0 everywhere, 1 s. For each step dt = recommended / divisor it reports the relative energy error
(kinetic + gravitational + elastic, taken when nothing touches) every 0.1 s, and splits the run into
contact episodes (maximal runs of steps in which anything touches): the energy change of each
episode, its length in steps and what touched (vertex–shape pair terms and how many at once,
edge–edge crossings, vertex–wall contacts). The largest episodes say which contacts the integrator
resolves worst. ``--seeds`` runs other starting states of the same scene (the test's is 3): the
lattice of contacts is chaotic, so one state is one sample of the error. The summary gives, per step,
the median and largest worst error over the states in the first 0.5 s (the test's span) and in 1 s.

Writes benchmarks/results/energy_drift.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))


from drivers.protocol import QuenchProtocol, Segment  # noqa: E402
from twin.accuracy_scenes import tumbling_box  # noqa: E402
from twin.engine import Simulation  # noqa: E402

DURATION_S = 1.0


def one(divisor: float, seed: int) -> dict:
    scene, state = tumbling_box(seed)
    still = QuenchProtocol((Segment(0.0, 60.0, DURATION_S),), quench_index=0)
    dt = Simulation(scene, still, initial=state).dt / divisor
    sim = Simulation(scene, still, initial=state, dt=dt, frame_interval_s=dt)
    e_ref = sim.energy()["total"]
    episodes, samples = [], []
    cur = None
    e_before = e_ref

    def on_frame(_f):
        nonlocal cur, e_before
        e = sim.energy()["total"]
        touching = (sim.pact > 0).any() or (sim.wact > 0).any()
        if touching:
            if cur is None:
                cur = {"t_s": sim.t, "e0": e_before, "steps": 0, "vertex_terms_max": 0, "edge": False,
                       "wall_vertices_max": 0}
            cur["steps"] += 1
            for a in sim.pact[sim.pact > 0]:
                cur["vertex_terms_max"] = max(cur["vertex_terms_max"], bin(int(a) & 0xFFFF).count("1"))
                cur["edge"] = cur["edge"] or bool(int(a) >> 16)
            for w in sim.wact[sim.wact > 0]:
                cur["wall_vertices_max"] = max(cur["wall_vertices_max"], bin(int(w)).count("1"))
        else:
            if cur is not None:
                cur["de_rel"] = (e - cur.pop("e0")) / e_ref
                episodes.append(cur)
                cur = None
            e_before = e
            if not samples or sim.t >= 0.1 * (len(samples) + 1) - 0.5 * dt:
                samples.append({"t_s": sim.t, "error_rel": (e - e_ref) / e_ref})

    sim.on_frame = on_frame
    w0 = time.perf_counter()
    sim.run(until=DURATION_S)
    episodes.sort(key=lambda c: -abs(c["de_rel"]))
    return {"divisor": divisor, "seed": seed, "dt": dt, "episodes": len(episodes),
            "worst_error_rel": max(abs(s["error_rel"]) for s in samples), "samples": samples,
            "largest_episodes": episodes[:10], "wall_s": time.perf_counter() - w0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--divisors", type=float, nargs="+", default=[1, 1.25, 1.5, 2, 3])
    ap.add_argument("--seeds", type=int, nargs="+", default=[3])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "energy_drift.json")
    args = ap.parse_args(argv)
    rows = []
    for div, seed in ((d, s) for d in args.divisors for s in args.seeds):
        r = one(div, seed)
        rows.append(r)
        print(f"seed {seed}, dt = recommended/{div:g} = {r['dt']:.3g} s: worst |ΔE|/E "
              f"{r['worst_error_rel']:.2e} over {DURATION_S:g} s, {r['episodes']} contact episodes; largest:",
              flush=True)
        for c in r["largest_episodes"][:5]:
            what = ", ".join(x for x, on in (
                (f"{c['vertex_terms_max']} vertex term(s)", c["vertex_terms_max"]),
                ("edge crossing", c["edge"]),
                (f"{c['wall_vertices_max']} wall vertex(es)", c["wall_vertices_max"])) if on)
            print(f"    t = {c['t_s']:.4f} s  ΔE/E {c['de_rel']:+.2e}  {c['steps']} steps  {what}")
    for div in args.divisors:
        # the test's measure is the first half second (samples every 0.1 s, between contacts)
        for span in (0.5, DURATION_S):
            worst = [max(abs(x["error_rel"]) for x in r["samples"] if x["t_s"] <= span + 1e-9)
                     for r in rows if r["divisor"] == div]
            print(f"dt = recommended/{div:g}, worst |ΔE|/E in {span:g} s over {len(worst)} state(s): "
                  f"median {statistics.median(worst):.2e}, max {max(worst):.2e}, "
                  f"{sum(w > 1e-3 for w in worst)} above 1e-3")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": "benchmarks/energy_drift.py " + " ".join(argv or sys.argv[1:]),
                                    "rows": rows}, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
