// Calibration studies: every study of the store; the chosen one (?name=) with its trials (parameters,
// state, stage reached, loss, peak height over the layer, reason), its best trial's τ_1 / τ_6 / τ_m against the target's, Optuna's
// parameter importances, Resume / Stop of its process and "save as material set". Data: GET
// /api/calibrations, …/{name}, …/{name}/trials, …/{name}/best; POST …/resume, …/stop, …/save-as (token).
"use strict";

(() => {
  const S = shakelab;
  S.header("calibrate");
  const listBody = document.querySelector("#studies tbody");
  const card = document.getElementById("study");
  const role = (r) => card.querySelector(`[data-role="${r}"]`);
  const errorEl = document.getElementById("studies-error");
  const POLL_MS = 4000;
  let chosen = new URLSearchParams(location.search).get("name") || "";
  const OBS = { tau_1: ["τ_1 (first escape)", "#2563eb"], tau_6: ["τ_6", "#16a34a"], tau_m: ["τ_m (melting)", "#dc2626"] };

  const countsText = (counts) => Object.entries(counts).map(([k, n]) =>
    `<span class="status ${S.esc(k === "complete" ? "completed" : k === "fail" ? "failed" : k)}">${S.esc(k)} ${n}</span>`).join(" ");
  const paramsText = (p) => Object.entries(p || {}).map(([k, v]) =>
    `${k} ${typeof v === "number" ? String(Number(v.toPrecision(4))) : v}`).join(", ");

  function listRow(item) {
    const c = item.config;
    return `<tr${item.name === chosen ? ' class="chosen"' : ""}>
      <td><a href="?name=${encodeURIComponent(item.name)}" data-choose="${S.esc(item.name)}">${S.esc(item.name)}</a></td>
      <td>${c.stages}</td><td>${c.lattice}²</td><td>${S.esc(c.target)}</td><td>${countsText(item.counts)}</td>
      <td>${item.best_value === null ? "–" : S.num(item.best_value, 4)}</td>
      <td>${item.running_here ? "running here" : "–"}</td></tr>`;
  }

  // how near the trial's layer came to losing a cube: the highest a cube got over it, in d, per Γ_f of
  // its last stage (a resting cube 0.5, an escape 1.2 over another cube)
  function peakText(t) {
    const stages = Object.keys(t.stages || {}).sort();
    const peaks = stages.length ? t.stages[stages[stages.length - 1]].peak_height_d || {} : {};
    return Object.entries(peaks).sort((a, b) => +a[0] - +b[0]).map(([g, h]) => `${g}: ${S.num(h, 2)}`).join(", ");
  }

  function trialRow(t) {
    const state = { complete: "completed", fail: "failed", pruned: "aborted" }[t.state] || t.state;
    return `<tr data-trial="${t.number}"><td>${t.number}</td><td><span class="status ${S.esc(state)}">${S.esc(t.state)}</span></td>
      <td>${t.stage_reached ?? "–"}</td><td>${t.value === null ? "–" : S.num(t.value, 4)}</td>
      <td data-role="peak">${S.esc(peakText(t)) || "–"}</td>
      <td class="muted">${S.esc(paramsText(t.params))}</td><td>${S.esc(t.fail_reason || "")}</td></tr>`;
  }

  // the terms of the trial's last stage hold every observable it measured, with the target's
  function lastTerms(best) {
    const stages = Object.keys(best.stages || {}).sort();
    return stages.length ? best.stages[stages[stages.length - 1]].terms || [] : [];
  }

  function drawTau(best, target) {
    const traces = [];
    const terms = best ? lastTerms(best) : [];
    for (const [obs, [label, colour]] of Object.entries(OBS)) {
      const tgt = target && target[obs] ? Object.entries(target[obs]).map(([g, v]) => [+g, v.lo]).sort((a, b) => a[0] - b[0]) : [];
      if (tgt.length) {
        traces.push({ x: tgt.map((p) => p[0]), y: tgt.map((p) => p[1]), mode: "lines", name: `${label}, target`,
          line: { color: colour, dash: "dot" } });
      }
      const mine = terms.filter((t) => t.observable === obs);
      if (mine.length) {
        traces.push({ x: mine.map((t) => t.gamma_f), y: mine.map((t) => t.trial.lo), mode: "markers", name: `${label}, best trial`,
          marker: { color: colour, size: 10, symbol: mine.map((t) => (t.trial.hi === null ? "triangle-up" : "circle")) },
          error_y: { type: "data", symmetric: false, array: mine.map((t) => (t.trial.hi === null ? 0 : t.trial.hi - t.trial.lo)),
            arrayminus: mine.map(() => 0), visible: true } });
      }
    }
    const el = document.getElementById("plot-tau");
    Plotly.react(el, traces, { margin: { t: 10, r: 10 }, xaxis: { title: "Γ_f" },
      yaxis: { title: "τ (s)", type: "log" }, legend: { orientation: "h", y: -0.25 } }, { displaylogo: false });
    el.dataset.points = String(terms.length);
  }

  function drawImportance(imp) {
    const el = document.getElementById("plot-importance");
    const entries = Object.entries(imp || {});
    role("importance-note").textContent = entries.length ? "Optuna's fANOVA importances over the completed trials."
      : "Needs two completed trials.";
    Plotly.react(el, entries.length ? [{ type: "bar", x: entries.map((e) => e[1]), y: entries.map((e) => e[0]), orientation: "h" }] : [],
      { margin: { t: 10, l: 140 }, xaxis: { title: "importance" } }, { displaylogo: false });
    el.dataset.bars = String(entries.length);
  }

  async function showStudy() {
    if (!chosen) { card.hidden = true; return; }
    const [study, trials, best] = await Promise.all([S.get(`/api/calibrations/${encodeURIComponent(chosen)}`),
      S.get(`/api/calibrations/${encodeURIComponent(chosen)}/trials`), S.get(`/api/calibrations/${encodeURIComponent(chosen)}/best`)]);
    card.hidden = false;
    const c = study.config;
    role("title").textContent = study.name;
    role("settings").textContent = `${c.stages} stage(s) · lattice ${c.lattice}² · ${c.realizations} realization(s) · target ${c.target} · `
      + `searched: ${Object.keys(c.space.parameters).join(", ")}; fixed: ${paramsText(c.space.fixed) || "none"} · ${study.done} trial(s) done`;
    if (!role("budget").value) role("budget").value = study.done + 10;
    role("best").textContent = best.best ? `trial ${best.best.number}, loss ${S.num(best.best.value, 4)}: ${paramsText(best.best.params)}`
      : "no completed trial yet";
    drawTau(best.best, best.target);
    drawImportance(best.importances);
    document.querySelector("#trials tbody").innerHTML = trials.items.map(trialRow).join("");
    card.dataset.trials = String(trials.items.length);
  }

  async function refresh() {
    try {
      const list = await S.get("/api/calibrations");
      listBody.innerHTML = list.items.map(listRow).join("");
      document.getElementById("studies-none").hidden = list.items.length > 0;
      await showStudy();
      errorEl.textContent = "";
    } catch (err) {
      errorEl.textContent = String(err.message || err);
    }
  }

  listBody.addEventListener("click", (ev) => {
    const a = ev.target.closest("[data-choose]");
    if (!a) return;
    ev.preventDefault();
    chosen = a.dataset.choose;
    history.replaceState(null, "", `?name=${encodeURIComponent(chosen)}`);
    refresh();
  });

  async function act(button, note, fn) {
    button.disabled = true;
    note.textContent = "…";
    try {
      note.textContent = await fn();
      await refresh();
    } catch (err) {
      note.textContent = String(err.message || err);
    } finally {
      button.disabled = false;
    }
  }

  role("save").addEventListener("click", () => act(role("save"), role("save-note"), async () => {
    const saved = await S.post(`/api/calibrations/${encodeURIComponent(chosen)}/save-as`, { material_set: role("set-name").value.trim() });
    return `saved trial ${saved.origin.trial} as ${saved.name} (shakelab sweep --material-set ${saved.name})`;
  }));
  role("resume").addEventListener("click", () => act(role("resume"), role("control-note"), async () => {
    const r = await S.post(`/api/calibrations/${encodeURIComponent(chosen)}/resume`, { budget: +role("budget").value });
    return r.running ? `started, process ${r.pid}` : "not started";
  }));
  role("stop").addEventListener("click", () => act(role("stop"), role("control-note"), async () => {
    await S.post(`/api/calibrations/${encodeURIComponent(chosen)}/stop`);
    return "stopped; resume continues the stopped trial";
  }));

  const form = document.getElementById("study-form");
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const out = document.getElementById("study-form-error");
    const body = {};
    for (const [k, v] of new FormData(form).entries()) {
      if (v === "") continue;
      if (k === "space") {
        try { body.space = JSON.parse(v); } catch (err) { out.textContent = `space: not JSON (${err.message})`; return; }
      } else body[k] = ["name", "target"].includes(k) ? v.trim() : +v;
    }
    try {
      await S.post("/api/calibrations", body);
      out.textContent = "";
      chosen = body.name;
      history.replaceState(null, "", `?name=${encodeURIComponent(chosen)}`);
      await refresh();
    } catch (err) {
      out.textContent = String(err.message || err);
    }
  });

  refresh();
  setInterval(refresh, POLL_MS);
})();
