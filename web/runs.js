// The runs table: filterable, active runs followed live through their streams.
"use strict";

(() => {
  const S = shakelab;
  S.header("runs");
  const form = document.getElementById("filters");
  const tbody = document.querySelector("#runs tbody");
  const errorEl = document.getElementById("runs-error");
  const countEl = document.getElementById("runs-count");
  const POLL_MS = 3000;
  const MAX_FOLLOWED = 4;  // browsers allow ~6 connections per host; keep some for the REST calls
  let runs = new Map();     // id -> Run, as last seen (list or stream)
  let order = [];
  const followed = new Map();  // id -> stream handle

  // Filters live in the address so a filtered view can be bookmarked or shared.
  const params = new URLSearchParams(location.search);
  for (const el of form.elements) if (el.name && params.has(el.name)) el.value = params.get(el.name);

  function filters() {
    const f = {};
    for (const el of form.elements) if (el.name && el.value !== "") f[el.name] = el.value;
    return f;
  }

  function clientSide(run, f) {
    // a bench-only run has no lattice or model to match
    if (f.model && run.kind === "bench") return false;
    if (f.lattice && run.kind === "bench") return false;
    if (f.model && run.model !== f.model) return false;
    if (f.lattice && String(run.lattice) !== String(f.lattice)) return false;
    return true;
  }

  async function load() {
    const f = filters();
    const server = { kind: f.kind, status: f.status, gamma_f_min: f.gamma_f_min, gamma_f_max: f.gamma_f_max, limit: 200 };
    try {
      const page = await S.get(`/api/runs${S.query(server)}`);
      errorEl.textContent = "";
      runs = new Map();
      order = [];
      for (const r of page.items) {
        if (!clientSide(r, f)) continue;
        runs.set(r.id, r);
        order.push(r.id);
      }
      countEl.textContent = `${order.length} shown of ${page.total}`;
      render();
      followActive();
    } catch (e) {
      errorEl.textContent = `could not read the runs: ${e.message}`;
    }
  }

  function followActive() {
    for (const [id, handle] of followed) {
      const r = runs.get(id);
      if (!r || !S.ACTIVE.has(r.status)) { handle.stop(); followed.delete(id); }
    }
    for (const id of order) {
      if (followed.size >= MAX_FOLLOWED) break;
      const r = runs.get(id);
      if (!S.ACTIVE.has(r.status) || followed.has(id)) continue;
      followed.set(id, S.follow(id, {
        status: (run) => { if (runs.has(run.id)) { runs.set(run.id, run); renderRow(run); } },
        end: () => { followed.delete(id); setTimeout(load, 200); },
      }));
    }
  }

  function rowHtml(r) {
    const twin = (r.role || (r.kind === "twin" ? "twin" : "bench")) === "twin" || r.kind === "paired";
    const p = r.progress || {};
    const frac = p.t_end_s ? Math.max(0, Math.min(1, (p.t_s ?? 0) / p.t_end_s)) : null;
    const compiling = S.ACTIVE.has(r.status) && p.compiling;
    const prog = compiling ? `<span class="compiling">${S.esc(p.message)}</span>`
      : S.ACTIVE.has(r.status) && frac !== null
        ? `<progress max="1" value="${frac}"></progress> ${S.seconds(p.t_s)}` : (frac !== null ? `${Math.round(frac * 100)} %` : "–");
    return `<td><a href="/web/run.html?id=${encodeURIComponent(r.id)}">${S.esc(r.id)}</a></td>
      <td>${S.esc(r.kind)}${r.linked_run_id ? ` <span class="muted">+${S.esc(r.linked_run_id)}</span>` : ""}</td>
      <td><span class="status ${S.esc(r.status)}">${S.esc(r.status)}</span>${r.error ? ` <span class="error" title="${S.esc(r.error)}">!</span>` : ""}</td>
      <td>${S.esc(S.gammaText(r))}</td>
      <td>${S.esc(S.freqText(r))}</td>
      <td>${twin ? `${S.esc(r.lattice)}² · ${S.esc(r.model)}` : "–"}</td>
      <td class="tau">${S.esc(S.tauText(r))}</td>
      <td>${r.n_escaped ?? "–"}</td>
      <td>${prog}</td>
      <td>${S.esc(S.when(r.started_at))}</td>
      <td class="duration">${S.esc(S.seconds(r.duration))}</td>
      <td class="wall">${S.esc(S.seconds(S.durationOf(r)))}</td>`;
  }

  function renderRow(r) {
    const tr = tbody.querySelector(`tr[data-run="${CSS.escape(String(r.id))}"]`);
    if (tr) { tr.innerHTML = rowHtml(r); tr.dataset.status = r.status; }
  }

  function render() {
    tbody.innerHTML = order.map((id) => {
      const r = runs.get(id);
      return `<tr data-run="${S.esc(id)}" data-status="${S.esc(r.status)}">${rowHtml(r)}</tr>`;
    }).join("");
  }

  form.addEventListener("input", () => {
    const f = filters();
    history.replaceState(null, "", `${location.pathname}${S.query(f)}`);
    load();
  });
  load();
  setInterval(load, POLL_MS);
})();
