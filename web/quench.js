// The new-quench form: POST /api/runs with only the fields the operator filled in; the service's
// validation replies (422) are shown next to the fields they name, a busy bench (409) links the
// running run, success opens the run's live page.
"use strict";

(() => {
  const S = shakelab;
  S.header("quench");
  const form = document.getElementById("quench");
  const formError = document.getElementById("form-error");
  const FIELDS = ["kind", "gamma_f", "gamma0", "f0_hz", "f_hz", "prep_s", "duration", "lattice", "model", "preset", "seed"];
  const INTEGER = new Set(["lattice", "seed"]);
  const TWIN_ONLY = new Set(["lattice", "model", "preset", "seed"]);

  const kind = () => form.querySelector('input[name="kind"]:checked').value;

  function showKindDefaults() {
    const k = kind();
    for (const el of form.querySelectorAll("[data-default-twin]")) el.placeholder = el.dataset[`default${k[0].toUpperCase()}${k.slice(1)}`];
    // a bench run has no lattice or model: those fields only matter when a twin runs
    for (const el of form.querySelectorAll(".twin-only")) el.style.visibility = k === "bench" ? "hidden" : "visible";
  }

  const errors = S.fieldErrors(form, FIELDS, formError);

  function body() {
    const out = { kind: kind() };
    for (const name of FIELDS) {
      if (name === "kind") continue;
      if (TWIN_ONLY.has(name) && out.kind === "bench") continue;
      const el = form.elements[name];
      const raw = el.value.trim();
      if (raw === "") continue;
      if (el.type === "number") {
        // send what was typed as a number when it is one, else as typed: the service names the problem
        const n = Number(raw);
        out[name] = Number.isFinite(n) ? n : raw;
        if (INTEGER.has(name) && Number.isFinite(n) && !Number.isInteger(n)) out[name] = n;
      } else out[name] = raw;
    }
    return out;
  }

  // the demo: a small twin run that melts quickly (twin.presets.RUN_PRESETS["demo"]); the other fields emptied
  document.getElementById("demo").addEventListener("click", (ev) => {
    const fields = JSON.parse(ev.currentTarget.dataset.fields);
    errors.clear();
    for (const name of FIELDS) {
      if (name === "kind") continue;
      const el = form.elements[name];
      el.value = fields[name] === undefined ? "" : String(fields[name]);
    }
    form.querySelector(`input[name="kind"][value="${fields.kind}"]`).checked = true;
    showKindDefaults();
  });
  form.addEventListener("change", (ev) => { if (ev.target.name === "kind") showKindDefaults(); });
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    errors.clear();
    const start = document.getElementById("start");
    // an input the browser cannot read as a number arrives as "": say so instead of sending a default
    for (const el of form.querySelectorAll('input[type="number"]')) {
      if (el.validity.badInput) errors.show(el.name, "not a number");
    }
    if (form.querySelector(".invalid")) return;
    start.disabled = true;
    try {
      const run = await S.post("/api/runs", body());
      location.href = `/web/run.html?id=${encodeURIComponent(run.id)}`;
    } catch (e) {
      if (e.status === 422) errors.showValidation(e.body);
      else if (e.status === 409) {
        const rid = e.body && e.body.run_id;
        formError.innerHTML = `${S.esc(e.detail || "the bench is busy")}${rid != null
          ? ` — <a href="/web/run.html?id=${encodeURIComponent(rid)}">run ${S.esc(rid)}</a>` : ""}`;
      } else if (e.status === 401 || e.status === 403) {
        formError.textContent = `the service refused the token (${e.message}); enter it again and resubmit`;
      } else formError.textContent = e.message;
    } finally {
      start.disabled = false;
    }
  });
  showKindDefaults();
})();
