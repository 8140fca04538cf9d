// The browser's side of docs/api.md: JSON requests, the control token, the live stream.
// Every page loads this first; it defines the global `shakelab` namespace the page scripts use.
"use strict";

const shakelab = (() => {
  const TOKEN_KEY = "shakelab.token";

  /** An error reply of the service: HTTP status plus its `detail` (a string or FastAPI's list). */
  class ApiError extends Error {
    constructor(status, body) {
      super(ApiError.describe(status, body));
      this.status = status;
      this.body = body;
      this.detail = body && body.detail !== undefined ? body.detail : null;
    }

    static describe(status, body) {
      const detail = body && body.detail;
      if (typeof detail === "string") return `${status}: ${detail}`;
      if (Array.isArray(detail)) {
        return `${status}: ` + detail.map((d) => `${(d.loc || []).slice(1).join(".") || "?"}: ${d.msg}`).join("; ");
      }
      return `${status}: ${body ? JSON.stringify(body) : "no reply body"}`;
    }
  }

  // The token lives in localStorage: asked once per browser (every tab of this service reads it), kept
  // until "forget" or a refusal by the service; another tab's change reaches this one's header.
  function token() { return localStorage.getItem(TOKEN_KEY) || ""; }
  function setToken(value) {
    if (value) localStorage.setItem(TOKEN_KEY, value);
    else localStorage.removeItem(TOKEN_KEY);
    document.dispatchEvent(new CustomEvent("shakelab:token"));
  }
  window.addEventListener("storage", (ev) => {
    if (ev.key === TOKEN_KEY || ev.key === null) document.dispatchEvent(new CustomEvent("shakelab:token"));
  });

  /** Ask for the token in the page's <dialog id="token-dialog"> (see tokenDialogHtml); resolves to it or "". */
  function askToken(reason) {
    const dlg = ensureTokenDialog();
    dlg.querySelector(".token-reason").textContent = reason || "Control actions need the service's token.";
    const input = dlg.querySelector("input");
    input.value = "";
    return new Promise((resolve) => {
      dlg.onclose = () => {
        const value = dlg.returnValue === "ok" ? input.value.trim() : "";
        if (value) setToken(value);
        resolve(value);
      };
      dlg.showModal();
      input.focus();
    });
  }

  function ensureTokenDialog() {
    let dlg = document.getElementById("token-dialog");
    if (dlg) return dlg;
    dlg = document.createElement("dialog");
    dlg.id = "token-dialog";
    dlg.innerHTML = `<form method="dialog">
        <p class="token-reason"></p>
        <label>Token <input name="token" type="password" autocomplete="off" size="40"></label>
        <p class="hint">Printed by <code>shakelab serve</code> at start-up, or SHAKELAB_TOKEN.
          Kept in this browser, for every tab, until you forget it.</p>
        <menu><button value="cancel" formnovalidate>Cancel</button> <button value="ok" id="token-ok">Use token</button></menu>
      </form>`;
    document.body.appendChild(dlg);
    return dlg;
  }

  async function request(method, path, body, { control = false } = {}) {
    const headers = { Accept: "application/json" };
    if (body !== undefined) headers["Content-Type"] = "application/json";
    if (control) {
      let tok = token();
      if (!tok) tok = await askToken();
      if (!tok) throw new ApiError(401, { detail: "no token given: control actions need the service's token" });
      headers.Authorization = `Bearer ${tok}`;
    }
    const reply = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
    const text = await reply.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch { data = { detail: text }; }
    if (!reply.ok) {
      // A rejected token is forgotten so that the next control action asks again.
      if (control && (reply.status === 401 || reply.status === 403)) setToken("");
      throw new ApiError(reply.status, data);
    }
    return data;
  }

  const get = (path) => request("GET", path);
  const post = (path, body) => request("POST", path, body, { control: true });

  function query(params) {
    const q = new URLSearchParams();
    for (const [k, v] of Object.entries(params)) if (v !== undefined && v !== null && v !== "") q.set(k, v);
    const s = q.toString();
    return s ? `?${s}` : "";
  }

  /**
   * Follow GET /api/runs/{id}/stream. `handlers` maps message types (status, samples, events, rdf,
   * frame, end) to callbacks receiving the parsed data. EventSource itself reconnects after a
   * dropped connection and sends Last-Event-ID; when it gives up (readyState CLOSED, e.g. the
   * service was restarted and refused once) we open a new one with ?cursor=<last id> so the service
   * replays what was missed. The consumers also drop anything they have already seen (see
   * SeriesStore), so a replay can never draw a point twice.
   */
  function follow(runId, handlers, { onState } = {}) {
    const types = ["status", "samples", "events", "rdf", "frame", "end"];
    let lastId = "";
    let source = null;
    let closed = false;
    let retryMs = 500;
    let timer = null;
    const state = (s) => onState && onState(s);

    function open() {
      if (closed) return;
      const url = `/api/runs/${encodeURIComponent(runId)}/stream${lastId ? query({ cursor: lastId }) : ""}`;
      source = new EventSource(url);
      state("connecting");
      source.onopen = () => { retryMs = 500; state("live"); };
      for (const type of types) {
        source.addEventListener(type, (msg) => {
          if (msg.lastEventId) lastId = msg.lastEventId;
          let data = null;
          try { data = msg.data ? JSON.parse(msg.data) : null; } catch { data = msg.data; }
          if (type === "end") {
            // The run is over and everything has been sent; without close() EventSource would reconnect.
            stop();
            state("ended");
          }
          if (handlers[type]) handlers[type](data);
        });
      }
      source.onerror = () => {
        if (closed) return;
        if (source.readyState === EventSource.CLOSED) {
          state("reconnecting");
          timer = setTimeout(open, retryMs);
          retryMs = Math.min(retryMs * 2, 10000);
        } else {
          state("reconnecting");  // EventSource retries by itself, with Last-Event-ID
        }
      };
    }

    function stop() {
      closed = true;
      clearTimeout(timer);
      if (source) source.close();
    }

    open();
    return {
      stop,
      get lastId() { return lastId; },
      // Cut the connection as a network failure would and resume from the last id received.
      drop() {
        if (closed) return;
        if (source) source.close();
        state("reconnecting");
        timer = setTimeout(open, 50);
      },
    };
  }

  // ---- formatting ----------------------------------------------------------------------------
  function num(v, digits = 3) {
    if (v === null || v === undefined || Number.isNaN(v)) return "–";
    return Number(v).toPrecision(digits).replace(/\.?0+$/, (m) => (m.includes(".") ? "" : m));
  }
  function seconds(v) {
    if (v === null || v === undefined) return "–";
    const a = Math.abs(v);
    if (a >= 3600) return `${(v / 3600).toFixed(2)} h`;
    if (a >= 120) return `${(v / 60).toFixed(1)} min`;
    if (a >= 10) return `${v.toFixed(1)} s`;
    return `${v.toFixed(2)} s`;
  }
  function when(iso) {
    if (!iso) return "–";
    const d = new Date(iso);
    return Number.isNaN(d.getTime()) ? iso : d.toLocaleString();
  }
  /** A parameter as it was given (3.525, 0.235, 96000), not rounded to a fixed number of digits. */
  const given = (v) => String(Number(Number(v).toPrecision(6)));
  /** A sweep's material overrides as text: "friction_cube 0.235 · k_n 96000", or "defaults". */
  function materialsText(m) {
    return Object.entries(m || {}).map(([k, v]) => `${k} ${given(v)}`).join(" · ") || "defaults";
  }
  /** τ_m of a run as text: the value, "≥ bound (not melted by t)", or "–". */
  function tauText(run) {
    const tau = run.tau_m || {};
    if (tau.value_s !== null && tau.value_s !== undefined && !tau.censored) return seconds(tau.value_s);
    if (tau.censored || tau.lower_bound_s !== null && tau.lower_bound_s !== undefined) {
      const bound = tau.lower_bound_s !== null && tau.lower_bound_s !== undefined ? tau.lower_bound_s : tau.value_s;
      return `not melted by ${seconds(bound)}`;
    }
    return "–";
  }
  // Names of the event details' keys; the others are shown as they are, a unit suffix (_s, _hz) as a unit.
  const DETAIL_LABELS = { tau_m_s: "τ_m", confirmed_at_s: "confirmed at", n_c: "N_c", vpp: "Vpp", k_n: "k_n",
    dt_s: "dt", window_s: "window", gamma0: "Γ₀", gamma_f: "Γ_f", gamma: "Γ", f_hz: "f", waiting_for: "waiting for" };
  const UNITS = { _s: "s", _hz: "Hz" };
  /** One value of an event's detail as text: numbers rounded to 4 digits, lists and objects flattened. */
  function detailValue(v) {
    if (typeof v === "number") return num(v, 4);
    if (Array.isArray(v)) return `[${v.map(detailValue).join(", ")}]`;
    if (v && typeof v === "object") return Object.entries(v).map(([k, x]) => `${k} ${detailValue(x)}`).join(", ");
    return String(v ?? "–");
  }
  /** An event's detail as "label value unit · …" instead of JSON. */
  function detailText(d) {
    if (d == null) return "";
    if (typeof d !== "object") return String(d);
    return Object.entries(d).map(([k, v]) => {
      const unit = Object.keys(UNITS).find((u) => k.endsWith(u));
      const label = DETAIL_LABELS[k] || (unit ? k.slice(0, -unit.length) : k).replace(/_/g, " ");
      const suffix = unit && (typeof v === "number" || Array.isArray(v)) ? ` ${UNITS[unit]}` : "";
      return `${label}: ${detailValue(v)}${suffix}`;
    }).join(" · ");
  }

  /** Γ of a run as text: "Γ₀ → Γ_f" with a preparation, Γ_f alone without one (a twin started at Γ_f). */
  function gammaText(run) {
    return run.prep_s > 0 ? `${num(run.gamma0)} → ${num(run.gamma_f)}` : num(run.gamma_f);
  }
  /** The frequencies as text, the preparation's only with a preparation. */
  function freqText(run) {
    return run.prep_s > 0 ? `${num(run.f0_hz)} → ${num(run.f_hz)}` : num(run.f_hz);
  }
  /** Wall-clock seconds from a run's start to its end (or now). */
  function durationOf(run) {
    if (!run.started_at) return null;
    const end = run.ended_at ? new Date(run.ended_at) : new Date();
    return (end - new Date(run.started_at)) / 1000;
  }
  const ACTIVE = new Set(["queued", "running"]);
  function esc(s) {
    return String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
  }

  /**
   * Errors of a form's fields: each shown in the form's `[data-error-for=FIELD]` slot (its input marked
   * invalid), anything else in `formError`. `showValidation` spreads a 422 reply over the fields: the
   * service sends `errors: [{field, message}]` (empty when no one field is refused) beside its one-line
   * `detail`; FastAPI's own list (`loc`,
   * `msg`) and a bare string are read too, a string being split at "; " and each part placed by the
   * field name it starts with.
   */
  function fieldErrors(form, fields, formError) {
    function clear() {
      formError.textContent = "";
      for (const el of form.querySelectorAll("[data-error-for]")) el.textContent = "";
      for (const el of form.querySelectorAll(".invalid")) { el.classList.remove("invalid"); el.removeAttribute("aria-invalid"); }
    }

    function show(field, message) {
      const slot = field ? form.querySelector(`[data-error-for="${field}"]`) : null;
      if (!slot) { formError.textContent = [formError.textContent, message].filter(Boolean).join(" · "); return; }
      slot.textContent = [slot.textContent, message].filter(Boolean).join("; ");
      const input = form.elements[field];
      if (input && input.classList) { input.classList.add("invalid"); input.setAttribute("aria-invalid", "true"); }
    }

    function showValidation(reply) {
      // an empty list: the refusal names no one field, and the detail is read as below
      const errors = reply && Array.isArray(reply.errors) && reply.errors.length ? reply.errors : null;
      const detail = reply ? reply.detail : null;
      if (errors) {
        for (const e of errors) {
          const field = String(e.field || "").split(".")[0];
          show(fields.includes(field) ? field : "", fields.includes(field) ? e.message : `${e.field}: ${e.message}`);
        }
        return;
      }
      if (Array.isArray(detail)) {
        for (const d of detail) {
          const loc = (d.loc || []).filter((p) => p !== "body");
          const field = loc.find((p) => fields.includes(p));
          show(field || "", field ? d.msg.replace(/^Value error, /, "") : `${loc.join(".")}: ${d.msg}`);
        }
        return;
      }
      const text = typeof detail === "string" ? detail : JSON.stringify(detail);
      let last = "";
      for (const part of text.split("; ")) {
        const m = /^(\w+):\s*(.*)$/s.exec(part);
        if (m && fields.includes(m[1])) { last = m[1]; show(m[1], m[2]); continue; }
        // "field=value: why" names its field inside; a part that names none ("allowed: …") goes on the one before
        last = fields.find((f) => new RegExp(`\\b${f}\\b`).test(part)) || last;
        show(last, part);
      }
    }

    return { clear, show, showValidation };
  }

  /** Fill the shared header (nav + token state) into <header id="top">. */
  function header(active) {
    const el = document.getElementById("top");
    if (!el) return;
    const link = (href, name, label) => `<a href="${href}"${name === active ? ' class="active"' : ""}>${label}</a>`;
    el.innerHTML = `<span class="brand">shakelab</span>
      <nav>${link("/", "runs", "Runs")} ${link("/web/melting.html", "melting", "Melting time")}
        ${link("/web/sweeps.html", "sweeps", "Sweeps")} ${link("/web/calibrate.html", "calibrate", "Calibration")}
        ${link("/web/quench.html", "quench", "New quench")} ${link("/web/speed_accuracy.html", "speed", "Speed vs accuracy")} <a href="/docs">API</a></nav>
      <span class="token-state"></span>`;
    const ts = el.querySelector(".token-state");
    const render = () => {
      ts.innerHTML = token()
        ? `token set <button type="button" class="linkish" id="token-forget">forget</button>`
        : `<button type="button" class="linkish" id="token-set">set token</button>`;
      const f = ts.querySelector("#token-forget");
      if (f) f.onclick = () => setToken("");
      const s = ts.querySelector("#token-set");
      if (s) s.onclick = () => askToken("Enter the service's token for control actions.");
    };
    document.addEventListener("shakelab:token", render);
    render();
  }

  return { ApiError, token, setToken, askToken, request, get, post, query, follow, num, seconds, when,
    given, materialsText, tauText, gammaText, freqText, detailText, durationOf, ACTIVE, esc, fieldErrors, header };
})();
