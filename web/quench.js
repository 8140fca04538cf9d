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

  function clearErrors() {
    formError.textContent = "";
    for (const el of form.querySelectorAll("[data-error-for]")) el.textContent = "";
    for (const el of form.querySelectorAll(".invalid")) { el.classList.remove("invalid"); el.removeAttribute("aria-invalid"); }
  }

  function showError(field, message) {
    const slot = form.querySelector(`[data-error-for="${field}"]`);
    if (!slot) { formError.textContent = [formError.textContent, message].filter(Boolean).join(" · "); return; }
    slot.textContent = [slot.textContent, message].filter(Boolean).join("; ");
    const input = form.elements[field];
    if (input && input.classList) { input.classList.add("invalid"); input.setAttribute("aria-invalid", "true"); }
  }

  /** Spread a 422 reply over the fields. The service sends `errors: [{field, message}]` beside its
   * one-line `detail`; FastAPI's own list (`loc`, `msg`) and a bare string are read too, a string
   * being split at "; " and each part placed by the field name it starts with. */
  function showValidation(reply) {
    const errors = reply && Array.isArray(reply.errors) ? reply.errors : null;
    const detail = reply ? reply.detail : null;
    if (errors) {
      for (const e of errors) {
        const field = String(e.field || "").split(".")[0];
        showError(FIELDS.includes(field) ? field : "", FIELDS.includes(field) ? e.message : `${e.field}: ${e.message}`);
      }
      return;
    }
    if (Array.isArray(detail)) {
      for (const d of detail) {
        const loc = (d.loc || []).filter((p) => p !== "body");
        const field = loc.find((p) => FIELDS.includes(p));
        showError(field || "", field ? d.msg.replace(/^Value error, /, "") : `${loc.join(".")}: ${d.msg}`);
      }
      return;
    }
    const text = typeof detail === "string" ? detail : JSON.stringify(detail);
    for (const part of text.split("; ")) {
      const m = /^(\w+):\s*(.*)$/s.exec(part);
      if (m && FIELDS.includes(m[1])) showError(m[1], m[2]);
      else showError(FIELDS.find((f) => new RegExp(`\\b${f}\\b`).test(part)) || "", part);
    }
  }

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

  form.addEventListener("change", (ev) => { if (ev.target.name === "kind") showKindDefaults(); });
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    clearErrors();
    const start = document.getElementById("start");
    // an input the browser cannot read as a number arrives as "": say so instead of sending a default
    for (const el of form.querySelectorAll('input[type="number"]')) {
      if (el.validity.badInput) showError(el.name, "not a number");
    }
    if (form.querySelector(".invalid")) return;
    start.disabled = true;
    try {
      const run = await S.post("/api/runs", body());
      location.href = `/web/run.html?id=${encodeURIComponent(run.id)}`;
    } catch (e) {
      if (e.status === 422) showValidation(e.body);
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
