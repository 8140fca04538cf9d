"""The speed–accuracy chart: error against wall time (log–log), one curve per knob, the Pareto front,
and where each accuracy preset sits. Reads benchmarks/results/speed_accuracy.jsonl and presets.json.

    .venv/bin/python benchmarks/speed_accuracy_chart.py

Writes docs/speed_accuracy.html (interactive; plotly.js from web/), docs/figures/speed_accuracy.png
(headless Chromium screenshot, when /usr/bin/chromium is there) and web/speed_accuracy.json, the
compact data the dashboard's "Speed vs accuracy" page (web/speed_accuracy.html) draws.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PANELS = (("cube", "restitution"), ("cube", "contact_time"), ("cube", "takeoff_phase"),
          ("cube", "hop_ks"), ("layer", "rattle"), ("layer", "g1_peak"))
"""(scene family, observable) of each panel. Creep and sliding acceleration are left out: every
setting measured gets them exactly (errors < 1e-10), which a log axis cannot show."""
FLOOR = 1e-6


RAW_WALL_KNOBS = ("threads", "frame_interval")
"""Knobs whose cost is not in the step count: plotted at their measured wall time."""


def _cube_steps(p: dict) -> float:
    lat = p["value"] if p["knob"] == "lattice" else (10 if p["family"] == "layer" else 1)
    return p["steps"] * lat * lat


def load() -> dict:
    """Points and presets with ``cost_s``: the work (cube-steps) at the family's median measured rate —
    the machine was shared (load 13–18 on 2 cores) and raw wall times scatter by 2× for the same work —
    except for threads and frame interval, whose measured wall time is the point."""
    points = []
    path = RESULTS / "speed_accuracy.jsonl"
    if path.exists():
        points = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    points = [p for p in points if "errors" in p]
    rate = {}
    for fam in ("cube", "layer"):
        rs = sorted(_cube_steps(p) / p["wall_s"] for p in points if p["family"] == fam)
        rate[fam] = rs[len(rs) // 2] if rs else None
    for p in points:
        p["cost_s"] = p["wall_s"] if p["knob"] in RAW_WALL_KNOBS else _cube_steps(p) / rate[p["family"]]
    # the dt = 0.1 point and the 16 × 16 lattice are the references themselves (zero error)
    points = [p for p in points if not ((p["knob"] == "dt" and p["value"] == 0.1)
                                        or (p["knob"] == "lattice" and p["value"] == 16))]
    pj = RESULTS / "presets.json"
    presets = json.loads(pj.read_text()) if pj.exists() else {}
    compact_presets = {}
    for name, p in presets.get("presets", {}).items():
        steps = sum(s["steps"] for s in p["scenes"].values())
        compact_presets[name] = {"settings": p["settings"], "errors": p["errors"], "cost": p["cost"],
                                 "wall_s": sum(s["wall_s"] for s in p["scenes"].values()),
                                 "cost_s": steps / rate["cube"] if rate["cube"] else None}
    cost_file = RESULTS / "presets_cost.json"
    if cost_file.exists():  # the interleaved cost rounds replace the single runs of ``presets``
        for name, c in json.loads(cost_file.read_text())["presets"].items():
            if name in compact_presets:
                old = compact_presets[name]["cost"]
                compact_presets[name]["cost"] = {
                    **old, "cube_steps_per_s": c["cube_steps_per_s_median"],
                    "steps_per_s": c["cube_steps_per_s_median"] / old["n_cubes"],
                    "real_time_factor": c["real_time_factor"], "repeats": len(c["cube_steps_per_s_all"])}
    return {"points": [{k: v for k, v in p.items() if k != "values"} for p in points],
            "presets": compact_presets, "machine": presets.get("machine"), "rates": rate,
            "note": "cost = cube-steps at the median measured rate (threads, frame interval: measured "
                    "wall time); machine shared while measuring"}


def pareto(xy: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Points not beaten on both cost and error, by increasing cost."""
    front, best = [], float("inf")
    for x, y in sorted(xy):
        if y < best:
            front.append((x, y))
            best = y
    return front


def figure(data: dict):
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=2, cols=3, subplot_titles=[f"{obs} ({fam} scenes)" for fam, obs in PANELS],
                        horizontal_spacing=0.07, vertical_spacing=0.14)
    palette = {"dt": "#1565c0", "stiffness": "#c62828", "model": "#6a1b9a", "lattice": "#2e7d32",
               "threads": "#ef6c00", "frame_interval": "#00838f"}
    shown = set()
    for i, (fam, obs) in enumerate(PANELS):
        row, col = i // 3 + 1, i % 3 + 1
        pts = [p for p in data["points"] if p["family"] == fam and "errors" in p and obs in p["errors"]]
        for knob, colour in palette.items():
            sel = sorted((p for p in pts if p["knob"] == knob), key=lambda p: p["cost_s"])
            if not sel:
                continue
            fig.add_trace(go.Scatter(
                x=[p["cost_s"] for p in sel], y=[max(p["errors"][obs], FLOOR) for p in sel],
                mode="lines+markers", name=knob, legendgroup=knob, showlegend=knob not in shown,
                line={"color": colour}, text=[f"{knob} = {p['value']}" for p in sel],
                hovertemplate="%{text}<br>cost %{x:.3g} s<br>error %{y:.3g}"), row=row, col=col)
            shown.add(knob)
        front = pareto([(p["cost_s"], max(p["errors"][obs], FLOOR)) for p in pts])
        if front:
            fig.add_trace(go.Scatter(x=[f[0] for f in front], y=[f[1] for f in front], mode="lines",
                                     line={"color": "#000", "dash": "dot", "shape": "hv"},
                                     name="Pareto front",
                                     legendgroup="pareto", showlegend="pareto" not in shown),
                          row=row, col=col)
            shown.add("pareto")
        if fam == "cube":
            for name, p in data["presets"].items():
                if obs not in p["errors"]:
                    continue
                fig.add_trace(go.Scatter(
                    x=[p["cost_s"]], y=[max(p["errors"][obs], FLOOR)], mode="markers+text",
                    marker={"symbol": "star", "size": 14, "color": "#212121"}, text=[name],
                    textposition="top center", name="presets", legendgroup="presets",
                    showlegend="presets" not in shown), row=row, col=col)
                shown.add("presets")
    fig.update_xaxes(type="log", title_text="wall time, s (work at the median rate)")
    fig.update_yaxes(type="log", title_text="error")
    fig.update_layout(title="Twin: error against wall time (errors vs the converged reference run; "
                      "machine shared while measuring)", height=820, width=1250)
    return fig


def write_chart() -> Path:
    data = load()
    (ROOT / "web" / "speed_accuracy.json").write_text(json.dumps(data))
    fig = figure(data)
    html = ROOT / "docs" / "speed_accuracy.html"
    fig.write_html(html, include_plotlyjs="../web/plotly.min.js")
    chromium = shutil.which("chromium") or "/usr/bin/chromium"
    if Path(chromium).exists():
        png = ROOT / "docs" / "figures" / "speed_accuracy.png"
        png.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                        "--virtual-time-budget=5000", f"--screenshot={png}", "--window-size=1270,840",
                        html.as_uri()], capture_output=True, timeout=120, check=False)
    print(f"wrote {html}")
    return html


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    write_chart()
