// τ_m (or τ_{N_c=k}) against Γ_f: points from every finished run, censored ones as lower bounds,
// the service's censored power-law fit with its band, Γ_c and ν with intervals, the alternative law
// and AIC, over all runs or one sweep's. Data: GET /api/fits/melting-time; when the fit is not
// identifiable (422) the points still come from GET /api/runs so the operator sees what there is.
// Beside them, one pool of the reference twin runs shipped with the package (GET /api/reference/points).
"use strict";

(() => {
  const S = shakelab;
  S.header("melting");
  const form = document.getElementById("filters");
  const summary = document.getElementById("fit-summary");
  const PLOT_CONFIG = { responsive: true, displaylogo: false };
  const FINISHED = new Set(["completed", "aborted", "interrupted"]);
  const REFRESH_MS = 4000;
  const MAX_EVENT_READS = 200;  // τ_{N_c} without a fit reads each run's events: keep that bounded
  let lastKey = "";

  const params = new URLSearchParams(location.search);

  // A sweep is one set of materials (e.g. full against halved friction): its options name them.
  async function sweepOptions() {
    const list = await S.get("/api/sweeps").catch(() => ({ items: [] }));
    for (const s of list.items) {
      const label = `${s.name} (${S.materialsText(s.spec.materials)})`;
      for (const select of [form.elements.sweep, form.elements.compare]) select.add(new Option(label, s.name));
    }
  }

  function selection() {
    const f = Object.fromEntries([...form.elements].filter((e) => e.name).map((e) => [e.name, e.value]));
    form.querySelector('[data-role="k-label"]').hidden = f.n_c !== "custom";
    const n_c = f.n_c === "custom" ? f.k : f.n_c;
    return { kind: f.kind, model: f.model, lattice: f.lattice, n_c, sweep: f.sweep, compare: f.compare,
      reference: f.reference };
  }

  async function pointsFromRuns(sel) {
    // the same rule as the service's fit (server/routes/fits.py): finished runs; a run without τ_m
    // is a lower bound; τ_{N_c=k} is the k-th escape, censored at the time the run covered
    const items = [];
    for (let offset = 0; ; offset += 500) {
      const page = await S.get(`/api/runs${S.query({ kind: sel.kind, limit: 500, offset })}`);
      items.push(...page.items);
      if (items.length >= page.total || !page.items.length) break;
    }
    const pts = [];
    const members = sel.sweep
      ? new Set((await S.get(`/api/sweeps/${encodeURIComponent(sel.sweep)}`)).runs.map((r) => r.run_id)) : null;
    // reference twin runs imported into the store are not the lab's (the service's fit leaves them out too)
    const chosen = items.filter((r) => !(r.protocol && r.protocol.reference) && (!sel.model || r.model === sel.model)
      && (!sel.lattice || String(r.lattice) === String(sel.lattice)) && (!members || members.has(r.id)));
    if (sel.n_c) {
      const k = +sel.n_c;
      const finished = chosen.filter((r) => FINISHED.has(r.status)).slice(0, MAX_EVENT_READS);
      const lists = await Promise.all(finished.map((r) => S.get(`/api/runs/${r.id}/events`).catch(() => ({ items: [] }))));
      finished.forEach((r, i) => {
        const esc = lists[i].items.filter((e) => e.kind === "cube_escaped" && e.t_s != null).map((e) => e.t_s).sort((a, b) => a - b);
        if (esc.length >= k) pts.push({ run_id: r.id, gamma_f: r.gamma_f, tau_s: esc[k - 1], censored: false, role: roleOf(r) });
        else {
          const covered = (r.progress && r.progress.t_s) || (r.tau_m && r.tau_m.lower_bound_s) || r.duration;
          pts.push({ run_id: r.id, gamma_f: r.gamma_f, tau_s: covered, censored: true, role: roleOf(r) });
        }
      });
      return pts;
    }
    for (const r of chosen) {
      const tau = r.tau_m || {};
      if (!FINISHED.has(r.status) && tau.value_s == null) continue;
      if (tau.value_s != null) pts.push({ run_id: r.id, gamma_f: r.gamma_f, tau_s: tau.value_s, censored: false, role: roleOf(r) });
      else if (tau.lower_bound_s != null) pts.push({ run_id: r.id, gamma_f: r.gamma_f, tau_s: tau.lower_bound_s, censored: true, role: roleOf(r) });
    }
    return pts;
  }

  // The fit is expensive for the service (profile likelihoods, band draws): ask for it only when the
  // selection or the finished runs changed, and never twice at once.
  let inFlight = false;
  let lastSignature = "";

  async function runsSignature(sel) {
    const page = await S.get(`/api/runs${S.query({ kind: sel.kind, limit: 500 })}`);
    return JSON.stringify([sel, page.total, page.items.filter((r) => FINISHED.has(r.status) || (r.tau_m && r.tau_m.value_s != null))
      .map((r) => [r.id, r.status, r.tau_m, r.n_escaped])]);
  }

  async function refresh(force = false) {
    if (inFlight) return;
    inFlight = true;
    try {
      const sel = selection();
      const signature = await runsSignature(sel);
      if (force || signature !== lastSignature) {
        await load();
        lastSignature = signature;
      }
    } catch (e) {
      summary.textContent = `could not read the runs: ${e.message}`;
    } finally {
      inFlight = false;
    }
  }

  async function load() {
    const sel = selection();
    history.replaceState(null, "", `${location.pathname}${S.query(Object.fromEntries(
      [...form.elements].filter((e) => e.name && e.value && !e.disabled).map((e) => [e.name, e.value])))}`);
    const sets = [await fitted(sel, sel.sweep, STYLES[0])];
    if (sel.compare && sel.compare !== sel.sweep) sets.push(await fitted(sel, sel.compare, STYLES[1]));
    if (sel.reference) sets.push(await referenceSet(sel));
    const key = JSON.stringify([sel, sets]);
    if (key === lastKey) return;   // nothing new: keep the user's zoom and hover
    lastKey = key;
    render(sel, sets);
  }

  // The drawn set first, the one it is compared with second, each in its own colours.
  const STYLES = [{ point: "#2563eb", bound: "#b54708", line: "#d92d20", band: "rgba(217,45,32,.13)" },
    { point: "#079455", bound: "#7a2e0e", line: "#6927da", band: "rgba(105,39,218,.13)" }];

  /** One set of runs (all, or one sweep's): the service's fit and its points, or why there is none. */
  async function fitted(sel, sweep, style) {
    const one = { ...sel, sweep, compare: undefined };  // S.query leaves out what is undefined
    const label = sweep || "the lab's runs";
    try {
      const fit = await S.get(`/api/fits/melting-time${S.query(one)}`);
      return { label, style, fit, points: fit.points, why: null };
    } catch (e) {
      const why = e.detail && typeof e.detail === "string" ? e.detail : e.message;
      return { label, style, fit: null, points: await pointsFromRuns(one).catch(() => []), why };
    }
  }

  // The reference twin runs of one pool (GET /api/reference/points: read from the dataset shipped with
  // the package, whether or not they were imported), with their own fit, in their own grey.
  const REFERENCE_STYLE = { point: "#667085", bound: "#475467", line: "#344054", band: "rgba(52,64,84,.12)" };

  async function referenceOptions() {
    const list = await S.get("/api/reference").catch(() => ({ pools: [] }));
    for (const p of list.pools) form.elements.reference.add(new Option(`${p.name} (${p.runs} runs: ${p.setting})`, p.name));
    return list.pools;
  }

  async function referenceSet(sel) {
    const label = `reference twin runs (${sel.reference})`;
    try {
      const r = await S.get(`/api/reference/points${S.query({ pool: sel.reference, n_c: sel.n_c })}`);
      return { label, style: REFERENCE_STYLE, fit: r.fit, points: r.points, why: r.why, reference: true };
    } catch (e) {
      return { label, style: REFERENCE_STYLE, fit: null, points: [], why: e.message, reference: true };
    }
  }

  function interval(ci, name) {
    const v = ci && ci[name];
    if (!v) return "";
    // an end the likelihood does not close within the search range is reported open (null)
    const end = (x, side) => (x == null ? `open ${side}` : S.num(x, 4));
    return `[${end(v[0], "below")}, ${end(v[1], "above")}]`;
  }

  function render(sel, sets) {
    const what = sel.n_c ? `τ_{N_c=${sel.n_c}}` : "τ_m";
    const [first, second] = sets.filter((set) => !set.reference);
    const ref = sets.find((set) => set.reference);
    document.body.dataset.referencePoints = ref ? String(ref.points.length) : "";
    document.body.dataset.points = String(first.points.length);
    document.body.dataset.censored = String(first.points.filter((p) => p.censored).length);
    document.body.dataset.comparePoints = second ? String(second.points.length) : "";
    summary.className = "";
    summary.innerHTML = sets.map((set) => `<div data-set="${S.esc(set.label)}">${sets.length > 1
      ? `<b style="color:${set.style.point}">${S.esc(set.label)}</b>` : ""}${summaryHtml(what, set)}</div>`).join("");
    drawLinear(what, sets);
    drawLogLog(what, sets);
  }

  function summaryHtml(what, { fit, points, why }) {
    const nCens = points.filter((p) => p.censored).length;
    if (fit) {
      const alt = fit.alternative || {};
      const altParams = alt.params ? Object.entries(alt.params).map(([k, v]) => `${k} = ${S.num(v, 4)}`).join(", ") : "–";
      const dAic = alt.aic != null && fit.aic != null ? alt.aic - fit.aic : null;
      return `<table class="fit-table">
        <tr><td>${what} power law</td><td>Γ_c = <b data-role="gamma-c">${S.num(fit.gamma_c, 4)}</b> ${interval(fit.ci, "gamma_c")}</td>
          <td>ν = <b data-role="nu">${S.num(fit.nu, 3)}</b> ${interval(fit.ci, "nu")}</td>
          <td>A = <b>${S.num(fit.A, 3)}</b> s ${interval(fit.ci, "A")}</td>
          <td>corr(Γ_c, ν) = ${S.num(fit.corr_gamma_c_nu, 2)}</td><td>AIC ${S.num(fit.aic, 4)}</td></tr>
        <tr><td>alternative</td><td colspan="3">${S.esc(alt.name || "–")}: ${S.esc(altParams)}</td>
          <td>AIC ${S.num(alt.aic, 4)}</td>
          <td>${dAic === null ? "" : dAic > 0 ? `power law preferred (ΔAIC = ${S.num(dAic, 3)})` : `alternative preferred (ΔAIC = ${S.num(-dAic, 3)})`}</td></tr>
        <tr><td colspan="6" class="hint">${points.length} runs, ${nCens} censored (lower bounds); intervals are the fit's confidence intervals</td></tr>
        </table>`;
    }
    return `<p class="muted"><span data-role="no-fit">no fit: ${S.esc(why)}</span>
      <br><span class="hint">${points.length} run${points.length === 1 ? "" : "s"} shown, ${nCens} censored</span></p>`;
  }

  // bench and twin runs by marker: the twin's melted runs are circles, the bench's diamonds; their
  // lower bounds an arrow with a bar (twin) or without (bench)
  const MARKERS = { twin: { melted: "circle", bound: "arrow-bar-up" }, bench: { melted: "diamond", bound: "arrow-up" } };
  function roleOf(r) { return r.role || (r.kind === "twin" ? "twin" : "bench"); }

  function pointTraces(points, xOf, style = STYLES[0], prefix = "") {
    const hover = (p) => `run ${p.run_id} (${p.role || "run"})<br>Γ_f = ${S.num(p.gamma_f, 4)}<br>τ ${p.censored ? "≥" : "="} ${S.seconds(p.tau_s)}`;
    const traces = [];
    for (const role of ["twin", "bench"]) {
      const mine = points.filter((p) => (p.role || "twin") === role);
      if (!mine.length) continue;
      const melted = mine.filter((p) => !p.censored), cens = mine.filter((p) => p.censored);
      const m = MARKERS[role];
      traces.push(
        { x: melted.map(xOf), y: melted.map((p) => p.tau_s), mode: "markers", name: `${prefix}${role}: melted (${melted.length})`,
          marker: { size: role === "bench" ? 10 : 8, symbol: m.melted, color: style.point }, text: melted.map(hover), hoverinfo: "text",
          customdata: melted.map((p) => p.run_id), meta: { role, censored: false } },
        { x: cens.map(xOf), y: cens.map((p) => p.tau_s), mode: "markers", name: `${prefix}${role}: not melted, lower bound (${cens.length})`,
          marker: { size: 14, symbol: m.bound, color: style.bound, line: { width: 1.5, color: style.bound } },
          text: cens.map(hover), hoverinfo: "text", customdata: cens.map((p) => p.run_id), meta: { role, censored: true } });
    }
    return traces;
  }

  function fitTraces(fit, xOf, keep = () => true, style = STYLES[0], prefix = "") {
    if (!fit || !fit.curve) return [];
    const c = fit.curve;
    const idx = c.gamma_f.map((_, i) => i).filter((i) => keep(c.gamma_f[i]) && c.tau_s[i] > 0);
    const x = idx.map((i) => xOf(c.gamma_f[i]));
    const traces = [];
    if (c.lo && c.hi) {
      traces.push({ x, y: idx.map((i) => c.hi[i]), mode: "lines", line: { width: 0 }, showlegend: false, hoverinfo: "skip" });
      traces.push({ x, y: idx.map((i) => c.lo[i]), mode: "lines", line: { width: 0 }, fill: "tonexty",
        fillcolor: style.band, name: `${prefix}confidence band`, hoverinfo: "skip" });
    }
    traces.push({ x, y: idx.map((i) => c.tau_s[i]), mode: "lines", line: { color: style.line, width: 2 },
      name: `${prefix}fit: ${S.num(fit.A, 3)} (Γ_f − ${S.num(fit.gamma_c, 4)})^−${S.num(fit.nu, 3)}` });
    return traces;
  }

  function layout(title, xtitle, ytitle, extra = {}) {
    return { title: { text: title, font: { size: 14 }, x: 0.02 }, margin: { l: 60, r: 15, t: 32, b: 45 },
      xaxis: { title: { text: xtitle } }, yaxis: { title: { text: ytitle } },
      showlegend: true, legend: { orientation: "h", y: -0.22, font: { size: 11 } }, ...extra };
  }

  const prefixOf = (set, sets) => (sets.length > 1 ? `${set.label}: ` : "");

  function drawLinear(what, sets) {
    const traces = [], shapes = [];
    for (const set of sets) {
      const { fit, points, style } = set;
      traces.push(...fitTraces(fit, (g) => g, () => true, style, prefixOf(set, sets)),
        ...pointTraces(points, (p) => p.gamma_f, style, prefixOf(set, sets)));
      if (!fit || fit.gamma_c == null) continue;
      const ci = fit.ci && fit.ci.gamma_c;
      // an interval with an open end has no edge to shade to
      if (ci && ci[0] != null && ci[1] != null) shapes.push({ type: "rect", xref: "x", yref: "paper", x0: ci[0], x1: ci[1],
        y0: 0, y1: 1, fillcolor: sets.length > 1 ? style.band : "rgba(102,112,133,.15)", line: { width: 0 }, layer: "below" });
      shapes.push({ type: "line", xref: "x", yref: "paper", x0: fit.gamma_c, x1: fit.gamma_c, y0: 0, y1: 1,
        line: { color: sets.length > 1 ? style.line : "#667085", dash: "dash" } });
    }
    const el = document.getElementById("plot-linear");
    // the law diverges at Γ_c: scale to the runs, not to the curve's climb
    const top = Math.max(0, ...sets.flatMap((set) => set.points.map((p) => p.tau_s)));
    const yaxis = { title: { text: `${what} (s)` }, rangemode: "tozero" };
    if (top > 0) yaxis.range = [0, 1.25 * top];
    Plotly.react(el, traces, layout(`${what} against Γ_f (linear)`, "Γ_f", `${what} (s)`, { shapes, yaxis }), PLOT_CONFIG);
  }

  function drawLogLog(what, sets) {
    const el = document.getElementById("plot-loglog");
    const note = document.getElementById("loglog-note");
    if (sets.every((set) => set.fit && set.fit.gamma_c != null)) {
      // against Γ_f − Γ_c the power law is a straight line of slope −ν; each set against its own Γ_c
      const traces = [];
      let hidden = 0;
      for (const set of sets) {
        const gc = set.fit.gamma_c;
        const above = set.points.filter((p) => p.gamma_f > gc);
        hidden += set.points.length - above.length;
        traces.push(...fitTraces(set.fit, (g) => g - gc, (g) => g > gc, set.style, prefixOf(set, sets)),
          ...pointTraces(above, (p) => p.gamma_f - gc, set.style, prefixOf(set, sets)));
      }
      note.textContent = hidden
        ? `${hidden} run(s) at Γ_f ≤ Γ_c not shown here (no melting expected there; see the linear plot).` : "";
      const xtitle = sets.length > 1 ? "Γ_f − Γ_c (each set's own Γ_c)" : `Γ_f − Γ_c (Γ_c = ${S.num(sets[0].fit.gamma_c, 4)})`;
      Plotly.react(el, traces, layout(`${what} against Γ_f − Γ_c (log–log)`, xtitle, `${what} (s)`,
        { xaxis: { type: "log", title: { text: xtitle } }, yaxis: { type: "log", title: { text: `${what} (s)` } } }),
      PLOT_CONFIG);
    } else {
      note.textContent = "Without a fitted Γ_c the log–log view is against Γ_f itself.";
      const traces = sets.flatMap((set) => pointTraces(set.points, (p) => p.gamma_f, set.style, prefixOf(set, sets)));
      Plotly.react(el, traces, layout(`${what} against Γ_f (log–log)`, "Γ_f", `${what} (s)`,
        { xaxis: { type: "log", title: { text: "Γ_f" } }, yaxis: { type: "log", title: { text: `${what} (s)` } } }), PLOT_CONFIG);
    }
  }

  for (const id of ["plot-linear", "plot-loglog"]) {
    const el = document.getElementById(id);
    Plotly.newPlot(el, [], layout("", "", ""), PLOT_CONFIG);
    // a point opens its run
    el.on("plotly_click", (ev) => {
      const p = ev.points && ev.points[0];
      if (p && p.customdata !== undefined) location.href = `/web/run.html?id=${encodeURIComponent(p.customdata)}`;
    });
  }
  form.addEventListener("input", () => { lastSignature = ""; refresh(); });
  Promise.all([sweepOptions(), referenceOptions(), S.get("/api/runs?limit=1").catch(() => ({ total: 1 }))]).then(([, pools, runs]) => {
    // a service with no runs of its own shows a pool of the reference twin runs until one is chosen
    if (!params.has("reference") && !runs.total && pools.length) form.elements.reference.value = pools[0].name;
    // the address's filters, the sweep among them, once its options exist
    for (const el of form.elements) if (el.name && params.has(el.name)) el.value = params.get(el.name);
    refresh();
    setInterval(refresh, REFRESH_MS);
  });
})();
