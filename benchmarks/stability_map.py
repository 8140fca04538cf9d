"""Where the explicit integrator fails: the stable region of (dt, stiffness, damping) on scenes 1, 4, 5.

    .venv/bin/python benchmarks/stability_map.py            # full map (resumable), then the figure
    .venv/bin/python benchmarks/stability_map.py --ci       # a few points, < 1 min, writes nothing
    .venv/bin/python benchmarks/stability_map.py --chart    # redraw docs/stability_map.html only

Axes: dt as a fraction of the engine's refusal bound for those materials (twin.stability.step_bound,
the dense lattice's step map), the stiffness as a multiple of the default k_n, and the damping
through the restitutions (ε_wall, ε_cube): (1, 1) no dashpots, (0.8, 0.6) the default ones,
(0.3, 0.3) heavy damping. Every run is forced (``force_dt``) so that the region beyond the bound is
measured rather than refused.

Scenes: ``drop`` (scene 1: one cube dropped flat from 2 mm, 45 ms), ``crystal`` (scene 4: 10 × 10 at
Γ = 2) and ``melt`` (scene 5: 10 × 10 at Γ = 4.25), both 20 ms from the lattice with the study's
random velocities. Outcome of a point:

- ``refused``: even forced, the engine refuses the step: a cube at its speed limit (5 m/s) would move
  beyond the overlap limit (0.5 r_s) in one step (dt ≥ 50 µs whatever the stiffness);
- ``blow-up``: the engine stopped with NumericalInstability (a cube NaN or faster than 5 m/s);
- ``overlap``: the engine stopped because an overlap passed 0.5 r_s;
- ``overlap>bar``: ran, but the largest overlap passed the bar of 0.1 r_s (0.5 % of d);
- ``drift``: ran, but the energy is wrong — drop: restitution off its converged value by more than
  0.05; layers: mean kinetic energy per cube off the converged run (dt = 0.1 bound) by more than 30 %;
- ``stable`` otherwise.

Results: benchmarks/results/stability_map.jsonl (one line per point, appended as measured).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from drivers.protocol import QuenchProtocol  # noqa: E402
from twin import accuracy_scenes as A  # noqa: E402
from twin.engine import NumericalInstability, Simulation, StepTooLarge  # noqa: E402
from twin.presets import Settings  # noqa: E402
from twin.scene import Materials, Scene  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
MAP = RESULTS / "stability_map.jsonl"
OVERLAP_BAR = 0.1
"""Largest acceptable overlap as a fraction of r_s."""
DAMPINGS = ((1.0, 1.0), (0.8, 0.6), (0.3, 0.3))
LAYER_GAMMA = {"crystal": 2.0, "melt": 4.25}
LAYER_SIM_S = 0.02


def drop_point(dt_fraction: float, k_scale: float, damping: tuple[float, float],
               ref_restitution: float | None) -> dict:
    s = _DampedSettings(k_scale=k_scale, dt_fraction=dt_fraction, force_dt=True, damping=damping)
    r = A.measure_drop(s)
    out = {"restitution": r.values["restitution"], "max_overlap_m": r.values["peak_overlap"],
           "wall_s": r.wall_s, "steps": r.steps}
    if ref_restitution is not None:
        out["drift"] = abs(r.values["restitution"] - ref_restitution)
    return out


def layer_point(scene_name: str, dt_fraction: float, k_scale: float, damping: tuple[float, float],
                ref_ke: float | None) -> dict:
    s = _DampedSettings(k_scale=k_scale, dt_fraction=dt_fraction, force_dt=True, damping=damping)
    scene = s.scene(Scene(lattice=(10, 10)))
    dt = s.dt_for(scene.materials)
    ke = []
    sim = Simulation(scene, QuenchProtocol.quench(0.0, LAYER_GAMMA[scene_name], prep_s=0, f_hz=60.0,
                                                  duration_s=LAYER_SIM_S),
                     seed=0, dt=dt, threads=1, frame_interval_s=LAYER_SIM_S / 40, force_dt=True,
                     on_frame=lambda f: ke.append(float((f.velocities ** 2).sum())))
    summ = sim.run()
    m = scene.materials
    mean_ke = 0.5 * m.mass_kg * float(np.mean(ke[len(ke) // 2:])) / scene.n
    out = {"mean_ke_j": mean_ke, "max_overlap_m": summ.max_overlap_m, "wall_s": summ.wall_s,
           "steps": summ.steps}
    if ref_ke is not None:
        out["drift"] = abs(mean_ke - ref_ke) / ref_ke
    return out


@dataclass(frozen=True)
class _DampedSettings(Settings):
    """Settings whose materials also carry the restitutions (ε_wall, ε_cube) of the damping axis."""

    damping: tuple[float, float] = (0.8, 0.6)

    def materials(self, base: Materials) -> Materials:
        return super().materials(replace(base, restitution_wall=self.damping[0],
                                          restitution_cube=self.damping[1]))


def classify(scene_name: str, rec: dict, r_s: float) -> str:
    if "refused" in rec:
        return "refused"
    if "failed" in rec:
        return "overlap" if "overlap" in rec["failed"] else "blow-up"
    if rec["max_overlap_m"] > OVERLAP_BAR * r_s:
        return "overlap>bar"
    limit = 0.05 if scene_name == "drop" else 0.3
    if rec.get("drift", 0.0) > limit:
        return "drift"
    return "stable"


def grid(ci: bool):
    if ci:
        return [("drop", f, 1.0, (0.8, 0.6)) for f in (0.8, 6.0)] + [("crystal", 1.5, 1.0, (0.8, 0.6))]
    # the machine is shared: the layer scenes are mapped at the calibrated stiffness (k ×4 at the
    # calibrated damping only); the bound scales as 1/√k_n, which the drop checks over k
    pts = []
    for damping in DAMPINGS:
        for k in (1.0, 4.0):
            for f in (1.0, 2.0, 3.0, 4.0, 6.0, 8.0):
                pts.append(("drop", f, k, damping))
    for name in ("crystal", "melt"):
        for damping in ((0.8, 0.6), (1.0, 1.0)):
            for f in (1.0, 1.5, 2.0, 2.5, 3.0):
                pts.append((name, f, 1.0, damping))
        for f in (1.0, 2.0, 3.0):
            pts.append((name, f, 4.0, (0.8, 0.6)))
    return pts


def _key(name, f, k, damping) -> str:
    return f"{name}:dt={f}:k={k}:eps={damping[0]},{damping[1]}"


def run_map(ci: bool) -> list[dict]:
    done = set()
    if not ci and MAP.exists():
        done = {json.loads(line)["key"] for line in MAP.read_text().splitlines() if line.strip()}
    refs: dict[tuple, float] = {}
    out = []
    r_s = Materials().r_s
    for name, f, k, damping in grid(ci):
        key = _key(name, f, k, damping)
        if key in done:
            continue
        ref_key = (name, k, damping)
        if ref_key not in refs:
            if name == "drop":
                refs[ref_key] = drop_point(0.1, k, damping, None)["restitution"]
            else:
                refs[ref_key] = layer_point(name, 0.1, k, damping, None)["mean_ke_j"]
        rec = {"key": key, "scene": name, "dt_fraction": f, "k_scale": k, "eps": list(damping)}
        t0 = time.perf_counter()
        try:
            if name == "drop":
                rec.update(drop_point(f, k, damping, refs[ref_key]))
            else:
                rec.update(layer_point(name, f, k, damping, refs[ref_key]))
        except NumericalInstability as exc:
            rec["failed"] = str(exc).split(" Use a smaller")[0]
            rec["wall_s"] = time.perf_counter() - t0
        except StepTooLarge as exc:  # even forced: one step at the speed limit passes 0.5 r_s
            rec["refused"] = str(exc)
        rec["outcome"] = classify(name, rec, r_s)
        print(f"{key:42s} {rec['outcome']:12s} " + (f"drift {rec['drift']:.3g}" if "drift" in rec else ""))
        out.append(rec)
        if not ci:
            RESULTS.mkdir(parents=True, exist_ok=True)
            with MAP.open("a") as fh:
                fh.write(json.dumps(rec) + "\n")
    return out


COLOURS = {"refused": "#9e9e9e", "stable": "#2e7d32", "drift": "#f9a825", "overlap>bar": "#ef6c00",
           "overlap": "#c62828",
           "blow-up": "#4a148c"}


def write_chart(path: Path = ROOT / "docs" / "stability_map.html") -> Path:
    """One panel per (scene, damping): dt / dt_bound across, k_n multiple up, colour = outcome."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    recs = [json.loads(line) for line in MAP.read_text().splitlines() if line.strip()]
    for r in recs:  # the damping axis, read from the key (early records lack "eps")
        r["eps"] = [float(v) for v in r["key"].split("eps=")[1].split(",")]
    scenes = ("drop", "crystal", "melt")
    fig = make_subplots(rows=len(scenes), cols=len(DAMPINGS),
                        subplot_titles=[f"{s}, ε = {d[0]}/{d[1]}" for s in scenes for d in DAMPINGS])
    shown = set()
    for i, s in enumerate(scenes):
        for j, d in enumerate(DAMPINGS):
            for outcome, colour in COLOURS.items():
                sel = [r for r in recs if r["scene"] == s and tuple(r["eps"]) == d
                       and r["outcome"] == outcome]
                if not sel:
                    continue
                fig.add_trace(go.Scatter(
                    x=[r["dt_fraction"] for r in sel], y=[r["k_scale"] for r in sel], mode="markers",
                    marker={"color": colour, "size": 11, "symbol": "square"}, name=outcome,
                    legendgroup=outcome, showlegend=outcome not in shown,
                    text=[r.get("failed", f"overlap {r.get('max_overlap_m', 0) * 1e6:.1f} µm") for r in sel],
                    hovertemplate="dt/bound %{x}, k×%{y}<br>%{text}"), row=i + 1, col=j + 1)
                shown.add(outcome)
            fig.add_vline(x=1.0, line_dash="dash", line_color="#555", row=i + 1, col=j + 1)
    fig.update_xaxes(type="log", range=[-0.15, 0.95], tickvals=[1, 1.5, 2, 3, 4, 6, 8])
    fig.update_yaxes(type="log", range=[-0.3, 0.85], tickvals=[0.25, 1, 4])
    fig.update_xaxes(title_text="dt / refusal bound", row=len(scenes))
    fig.update_yaxes(title_text="k_n / calibrated", col=1)
    fig.update_layout(title="Stability map of the explicit integrator (dashed: the engine's refusal bound; "
                      "empty: not mapped)",
                      height=900, width=1100)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.write_html(path, include_plotlyjs="../web/plotly.min.js")
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ci", action="store_true", help="a few points, writes nothing")
    ap.add_argument("--chart", action="store_true", help="only redraw the figure")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if not args.chart:
        run_map(args.ci)
    if not args.ci:
        print(f"wrote {write_chart()}")
    print(f"elapsed {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
