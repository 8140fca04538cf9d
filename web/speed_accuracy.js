// Speed vs accuracy: reads /web/speed_accuracy.json (benchmarks/speed_accuracy_chart.py) and draws, per
// observable, error against wall time for each knob, the Pareto front and the presets; above them the
// presets' cost (900 cubes) and errors.
"use strict";

(() => {
  const S = shakelab;
  S.header("speed");
  const PANELS = [["cube", "restitution"], ["cube", "contact_time"], ["cube", "takeoff_phase"],
    ["cube", "hop_ks"], ["layer", "rattle"], ["layer", "g1_peak"]];
  const COLOURS = { dt: "#1565c0", stiffness: "#c62828", model: "#6a1b9a", lattice: "#2e7d32",
    threads: "#ef6c00", frame_interval: "#00838f" };
  const FLOOR = 1e-6;
  const status = document.getElementById("status");

  function pareto(xy) {
    const out = [];
    let best = Infinity;
    for (const [x, y] of xy.slice().sort((a, b) => a[0] - b[0])) {
      if (y < best) { out.push([x, y]); best = y; }
    }
    return out;
  }

  function presetTable(presets) {
    const names = Object.keys(presets);
    const table = document.getElementById("presets-table");
    if (!names.length) { status.textContent = "no preset measurements yet"; return; }
    const obs = Object.keys(presets[names[0]].errors);
    table.querySelector("thead").innerHTML = `<tr><th>preset</th><th>cube-steps/s</th><th>real-time factor
      (${S.esc(presets[names[0]].cost.n_cubes)} cubes)</th>${obs.map((o) => `<th>${S.esc(o)}</th>`).join("")}</tr>`;
    table.querySelector("tbody").innerHTML = names.map((n) => {
      const p = presets[n];
      return `<tr><td>${S.esc(n)}</td><td>${p.cost.cube_steps_per_s.toPrecision(3)}</td>
        <td>${p.cost.real_time_factor.toPrecision(3)}</td>${obs.map((o) => `<td>${p.errors[o].toPrecision(2)}</td>`).join("")}</tr>`;
    }).join("");
  }

  function panel(data, fam, obs) {
    const div = document.createElement("section");
    div.className = "card";
    div.innerHTML = `<div class="plot" style="height:400px"></div>`;
    document.getElementById("panels").appendChild(div);
    const pts = data.points.filter((p) => p.family === fam && p.errors && obs in p.errors);
    const traces = [];
    for (const [knob, colour] of Object.entries(COLOURS)) {
      const sel = pts.filter((p) => p.knob === knob).sort((a, b) => a.cost_s - b.cost_s);
      if (!sel.length) continue;
      traces.push({ x: sel.map((p) => p.cost_s), y: sel.map((p) => Math.max(p.errors[obs], FLOOR)),
        mode: "lines+markers", name: knob, line: { color: colour }, text: sel.map((p) => `${knob} = ${p.value}`),
        hovertemplate: "%{text}<br>cost %{x:.3g} s<br>error %{y:.3g}<extra></extra>" });
    }
    const front = pareto(pts.map((p) => [p.cost_s, Math.max(p.errors[obs], FLOOR)]));
    if (front.length) traces.push({ x: front.map((f) => f[0]), y: front.map((f) => f[1]), mode: "lines",
      name: "Pareto front", line: { color: "#000", dash: "dot", shape: "hv" } });
    if (fam === "cube") {
      const names = Object.keys(data.presets).filter((n) => obs in data.presets[n].errors);
      traces.push({ x: names.map((n) => data.presets[n].cost_s),
        y: names.map((n) => Math.max(data.presets[n].errors[obs], FLOOR)), mode: "markers+text", text: names,
        textposition: "top center", name: "presets", marker: { symbol: "star", size: 14, color: "#212121" } });
    }
    // drawn once the card has its width in the grid (the first panel overflowed otherwise)
    requestAnimationFrame(() => Plotly.newPlot(div.querySelector(".plot"), traces, {
      title: { text: `${obs} (${fam} scenes)` }, margin: { t: 40, r: 10, b: 100, l: 60 },
      xaxis: { type: "log", title: { text: "wall time, s (work at the median rate)" } }, yaxis: { type: "log", title: { text: "error" } },
      legend: { orientation: "h", y: -0.35 } }, { responsive: true, displaylogo: false }));
  }

  fetch("/web/speed_accuracy.json").then((r) => {
    if (!r.ok) throw new Error(`speed_accuracy.json: HTTP ${r.status}`);
    return r.json();
  }).then((data) => {
    presetTable(data.presets || {});
    for (const [fam, obs] of PANELS) panel(data, fam, obs);
    status.textContent = `${data.points.length} measured points; ${data.note || ""}`;
  }).catch((err) => { status.textContent = `could not load the study's results: ${err.message}`; });
})();
