// Γ_f sweeps: every sweep of the store with its runs by status; the chosen one (?name=) run by run,
// with how far each has got and its newest Φ_s and N_c, and Stop / Resume for the sweep's process; a
// form that starts a new one, and one that imports a sweep's runs from another data folder. Data: GET
// /api/sweeps, GET /api/sweeps/{name}; POST /api/sweeps, …/stop, …/resume and …/import (control token).
"use strict";

(() => {
  const S = shakelab;
  S.header("sweeps");
  const listBody = document.querySelector("#sweeps tbody");
  const noneEl = document.getElementById("sweeps-none");
  const errorEl = document.getElementById("sweeps-error");
  const card = document.getElementById("sweep");
  const role = (r) => card.querySelector(`[data-role="${r}"]`);
  const POLL_MS = 3000;
  // a run a sweep will not take on again when resumed (server.sweep.skipped_statuses, no retry)
  const SETTLED = new Set(["completed", "failed"]);
  let chosen = new URLSearchParams(location.search).get("name") || "";
  let busy = false;  // a Stop or Resume is in flight: its reply, not a poll, redraws the card

  const { given, materialsText } = S;
  const gammaText = (values) => values.map(given).join(", ");
  const countsText = (counts) => Object.entries(counts).map(([k, n]) =>
    `<span class="status ${S.esc(k)}">${S.esc(k)} ${n}</span>`).join(" ");
  const total = (counts) => Object.values(counts).reduce((a, n) => a + n, 0);

  // held_by: the pids of the processes holding its runs now (null: one that did not record its pid)
  const elsewhere = (item) => !item.running && (item.held_by || []).length > 0;
  const pidsText = (item) => item.held_by.map((pid) => pid ?? "?").join(", ");

  function processText(item, anyRunning) {
    if (item.running) return "running here";
    if (elsewhere(item)) return `process ${pidsText(item)}, started elsewhere`;
    return anyRunning ? "not started here" : "–";
  }

  function listRow(item) {
    const n = total(item.counts);
    const done = item.counts.completed || 0;
    const sp = item.spec;
    return `<tr data-sweep="${S.esc(item.name)}"${item.name === chosen ? ' class="chosen"' : ""}>
      <td><a href="?name=${encodeURIComponent(item.name)}" data-choose="${S.esc(item.name)}">${S.esc(item.name)}</a></td>
      <td>${S.esc(gammaText(item.gamma_f))}</td><td>${n}</td>
      <td>${S.esc(sp.lattice)}² · ${S.esc(sp.preset)}</td><td>${S.esc(S.seconds(sp.duration_s))}</td>
      <td class="muted">${S.esc(materialsText(sp.materials))}</td><td>${countsText(item.counts)}</td>
      <td>${done} of ${n}</td><td>${S.esc(processText(item, (item.counts.running || 0) > 0))}</td></tr>`;
  }

  function lastText(last, name, digits) {
    const v = last && last[name];
    return v ? `${S.num(v[1], digits)} <span class="muted">at ${S.esc(S.seconds(v[0]))}</span>` : "–";
  }

  // a sweep's run carries τ_m flat; S.tauText reads a Run's tau_m object
  const tauOf = (r) => S.tauText({
    tau_m: { value_s: r.tau_m_s, censored: r.tau_m_censored, lower_bound_s: r.tau_m_lower_s } });

  function runRow(r) {
    const p = r.progress || {};
    const sim = p.t_end_s
      ? (S.ACTIVE.has(r.status) ? `<progress max="1" value="${Math.min(1, (p.t_s ?? 0) / p.t_end_s)}"></progress> ` : "")
        + `${S.esc(S.seconds(p.t_s))} of ${S.esc(S.seconds(p.t_end_s))}`
      : "–";
    return `<tr data-run="${S.esc(r.run_id)}" data-status="${S.esc(r.status)}">
      <td><a href="/web/run.html?id=${encodeURIComponent(r.run_id)}">${S.esc(r.run_id)}</a></td>
      <td>${given(r.gamma_f)}</td><td>${S.esc(r.realization)}</td><td>${S.esc(r.seed)}</td>
      <td><span class="status ${S.esc(r.status)}">${S.esc(r.status)}</span>${r.error ? ` <span class="error" title="${S.esc(r.error)}">!</span>` : ""}</td>
      <td class="tau">${S.esc(tauOf(r))}</td><td>${S.esc(r.n_escaped)}</td><td>${sim}</td>
      <td data-role="phi">${lastText(r.last, "phi_s", 3)}</td><td data-role="nc">${lastText(r.last, "n_c", 4)}</td></tr>`;
  }

  function renderSweep(s) {
    card.hidden = false;
    card.dataset.running = String(s.running);
    role("name").textContent = s.name;
    role("melting-link").href = `/web/melting.html${S.query({ sweep: s.name })}`;
    const sp = s.spec;
    role("spec").innerHTML = [
      ["Γ_f", gammaText([...new Set(s.runs.map((r) => r.gamma_f))].sort((a, b) => a - b))],
      ["lattice", `${sp.lattice}² · ${sp.model}`], ["preset", sp.preset], ["duration", S.seconds(sp.duration_s)],
      ["f", `${S.num(sp.f_hz)} Hz`], ["Γ₀", S.num(sp.gamma0)], ["base seed", sp.seed],
      ["materials", materialsText(sp.materials)], ["stops when melted", sp.stop_when_melted ? "yes" : "no"],
      // stored only where it is not the study's 0.3 (server.sweep.SweepSpec.identity)
      ...(sp.margin !== undefined ? [["box slack λ / d", S.num(sp.margin)]] : []),
    ].map(([k, v]) => `<span><b>${S.esc(k)}</b> ${S.esc(v)}</span>`).join("");
    const n = s.runs.length;
    const done = s.counts.completed || 0;
    role("done").value = n ? done / n : 0;
    role("done-text").textContent = `${done} of ${n} runs completed`
      + (s.counts.failed ? `, ${s.counts.failed} failed` : "")
      + (s.running ? " · running here"
        : elsewhere(s) ? ` · running in process ${pidsText(s)}, started elsewhere (Stop sends it SIGTERM)`
          : (s.counts.running ? " · running, not started here" : ""));
    role("stop").hidden = !(s.running || elsewhere(s));
    // resumable: not running anywhere (a run held by another process shows "running") and something left
    role("resume").hidden = s.running || elsewhere(s) || (s.counts.running || 0) > 0
      || s.runs.every((r) => SETTLED.has(r.status));
    card.querySelector("#sweep-runs tbody").innerHTML = s.runs.map(runRow).join("");
  }

  async function load() {
    try {
      const list = await S.get("/api/sweeps");
      errorEl.textContent = "";
      noneEl.hidden = list.items.length > 0;
      listBody.innerHTML = list.items.map(listRow).join("");
      if (!chosen && list.items.length === 1) chosen = list.items[0].name;
      if (chosen && !busy) renderSweep(await S.get(`/api/sweeps/${encodeURIComponent(chosen)}`));
    } catch (e) {
      errorEl.textContent = e.status === 404 ? `no sweep named ${chosen} in this store`
        : `could not read the sweeps: ${e.message}`;
      if (e.status === 404) card.hidden = true;
    }
  }

  async function act(path) {
    const errEl = role("action-error");
    errEl.textContent = "";
    busy = true;
    role("stop").disabled = role("resume").disabled = true;
    try {
      const reply = await S.post(path, path.endsWith("/stop") ? undefined : {});
      if (reply && reply.runs) renderSweep(reply);
    } catch (e) {
      errEl.textContent = e.message;
    } finally {
      busy = false;
      role("stop").disabled = role("resume").disabled = false;
      load();
    }
  }

  // ---- the new-sweep form: POST /api/sweeps with only the fields filled in ----------------------
  const form = document.getElementById("sweep-form");
  const FIELDS = ["gamma_f", "realizations", "lattice", "duration", "preset", "f_hz", "seed", "materials",
    "margin", "workers", "name", "model", "stop_when_melted"];
  const formErrors = S.fieldErrors(form, FIELDS, document.getElementById("sweep-form-error"));

  /** "k_n=96000, friction_cube=0.235" → {k_n: 96000, friction_cube: 0.235}; null (and the field's
   * error shown) when an entry is not name=number. */
  function materials(text) {
    const out = {};
    for (const entry of text.split(/[\s,;]+/).filter(Boolean)) {
      const m = /^(\w+)=(.+)$/.exec(entry);
      const v = m ? Number(m[2]) : NaN;
      if (!m || !Number.isFinite(v)) {
        formErrors.show("materials", `${entry}: write name=number, e.g. k_n=96000, friction_cube=0.235`);
        return null;
      }
      out[m[1]] = v;
    }
    return out;
  }

  function sweepBody() {
    const out = {};
    for (const name of FIELDS) {
      const el = form.elements[name];
      if (el.type === "checkbox") { if (el.checked) out[name] = true; continue; }
      const raw = el.value.trim();
      if (raw === "") continue;
      if (name === "materials") out[name] = materials(raw);
      else if (el.type === "number") out[name] = Number.isFinite(Number(raw)) ? Number(raw) : raw;
      else out[name] = raw;
    }
    return out;
  }

  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    formErrors.clear();
    for (const el of form.querySelectorAll('input[type="number"]')) {
      if (el.validity.badInput) formErrors.show(el.name, "not a number");
    }
    const body = sweepBody();
    if (form.querySelector(".invalid") || body.materials === null) return;
    const button = document.getElementById("start-sweep");
    button.disabled = true;
    try {
      const started = await S.post("/api/sweeps", body);
      choose(started.name);
    } catch (e) {
      if (e.status === 422) formErrors.showValidation(e.body);
      else formErrors.show("", e.message);
    } finally {
      button.disabled = false;
    }
  });

  // ---- the import form: POST /api/sweeps/{name}/import, then the sweep is shown --------------------
  const importForm = document.getElementById("import-form");
  const importResult = document.getElementById("import-result");
  const importErrors = S.fieldErrors(importForm, ["name", "source"], document.getElementById("import-form-error"));

  importForm.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    importErrors.clear();
    importResult.innerHTML = "";
    const name = importForm.elements.name.value.trim();
    const source = importForm.elements.source.value.trim();
    if (!name) importErrors.show("name", "the sweep's name, as the other folder holds it");
    if (!source) importErrors.show("source", "a data folder: one holding shakelab.db");
    if (!name || !source) return;
    const button = document.getElementById("import-runs");
    button.disabled = true;
    try {
      const done = await S.post(`/api/sweeps/${encodeURIComponent(name)}/import`, { source });
      importResult.innerHTML = `<li>${done.imported} of ${done.runs.length} runs imported from ${S.esc(done.source)}</li>`
        + done.runs.map((r) => `<li>run ${S.esc(r.source_id)} there (Γ_f ${given(r.gamma_f)}, realization `
          + `${S.esc(r.realization)}): ${r.imported ? `imported as run ${S.esc(r.run_id)}, ${S.esc(r.status)}`
            : `left: ${S.esc(r.why)}`}</li>`).join("");
      choose(name);
    } catch (e) {
      if (e.status === 422) importErrors.showValidation(e.body);
      else importErrors.show("", e.message);
    } finally {
      button.disabled = false;
    }
  });

  function choose(name) {
    chosen = name;
    history.replaceState(null, "", `${location.pathname}${S.query({ name })}`);
    load();
  }

  listBody.addEventListener("click", (ev) => {
    const a = ev.target.closest("a[data-choose]");
    if (!a) return;
    ev.preventDefault();
    choose(a.dataset.choose);
  });
  role("stop").addEventListener("click", () => act(`/api/sweeps/${encodeURIComponent(chosen)}/stop`));
  role("resume").addEventListener("click", () => act(`/api/sweeps/${encodeURIComponent(chosen)}/resume`));
  load();
  setInterval(load, POLL_MS);
})();
