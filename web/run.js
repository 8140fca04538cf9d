// A run, live: Γ(t), Φ_s(t) with its JMAK overlay, N_c(t) with escape events, g(r;t), the top view,
// progress, abort, and for bench runs the by-eye marks. A paired run shows bench and twin side by side
// on shared time axes. Data: the REST reads of docs/api.md first, then the run's live stream.
"use strict";

(() => {
  const S = shakelab;
  S.header("");
  const root = document.getElementById("run-root");
  const GAMMA_BAND = 0.05;     // the target band drawn around Γ_0 and Γ_f: ±5 % (display choice, not a spec)
  const REDRAW_MS = 250;       // at most four redraws a second, however fast samples arrive
  const FIT_MS = 2000;         // the JMAK overlay is refitted at most every 2 s
  const SERIES = ["gamma", "phi_s", "n_c", "gamma_flags"];
  const MARK_KINDS = new Set(["cube_escaped", "melted", "note"]);  // an operator's marks, which can be withdrawn
  const WITHDRAW_ARM_MS = 4000;  // the second click that withdraws a mark must come within this
  // bits of the bench's gamma_flags series (server.runner.GAMMA_FLAGS, docs/api.md)
  const GAMMA_FLAGS = ["gap", "overflow", "clipped", "aliasing", "too_few_samples", null, null, "f_mismatch"];
  const LEGEND = { orientation: "h", x: 1, xanchor: "right", y: 1.02, yanchor: "bottom", font: { size: 11 } };
  const { SeriesStore, decimate } = liveSeries;
  const PLOT_CONFIG = { responsive: true, displaylogo: false, modeBarButtonsToRemove: ["select2d", "lasso2d"] };

  /** Keeps the time axes of every registered plot in step (one run, or bench + twin of a pair). */
  class TimeAxes {
    // `range` is the window every time plot shows now (live redraws keep it); `home` the initial one
    constructor() {
      this.divs = []; this.busy = false; this.range = null; this.home = null;
      this.listeners = [];  // views that redraw (re-decimate) their series for a new window
      this.pending = 0;     // redraws for a window change still under way
    }
    onChange(fn) { this.listeners.push(fn); }
    add(div) {
      this.divs.push(div);
      div.on("plotly_relayout", (ev) => {
        if (this.busy) return;
        let update = null;
        if (ev["xaxis.range[0]"] !== undefined) update = { "xaxis.range": [ev["xaxis.range[0]"], ev["xaxis.range[1]"]] };
        else if (ev["xaxis.range"]) update = { "xaxis.range": ev["xaxis.range"] };
        else if (ev["xaxis.autorange"]) update = this.home ? { "xaxis.range": this.home } : { "xaxis.autorange": true };
        if (!update) return;
        this.range = update["xaxis.range"] ? [...update["xaxis.range"]] : null;
        this.busy = true;
        this.pending++;
        Promise.all(this.divs.filter((d) => d !== div).map((d) => Plotly.relayout(d, update)))
          .finally(() => { this.busy = false; })
          .then(() => Promise.all(this.listeners.map((fn) => fn())))
          .finally(() => { this.pending--; });
      });
    }
    /** The initial shared window: from the earliest preparation to the latest planned end. */
    cover(runs) {
      const lo = Math.min(0, ...runs.map((r) => -(r.prep_s || 0)));
      const hi = Math.max(...runs.map((r) => (r.progress && r.progress.t_end_s) || r.duration || 1));
      this.home = [lo, hi];
      this.range = [lo, hi];
    }
  }

  /** The protocol's Γ as a step line: segments (gamma, f_hz, duration_s), t = 0 at segment quench_index. */
  function commanded(protocol) {
    if (!protocol || !Array.isArray(protocol.segments) || !protocol.segments.length) return null;
    const segs = protocol.segments;
    let t = -segs.slice(0, protocol.quench_index ?? 1).reduce((a, sg) => a + (+sg.duration_s || 0), 0);
    const ts = [], gs = [];
    for (const sg of segs) { ts.push(t); gs.push(+sg.gamma); t += +sg.duration_s || 0; }
    ts.push(t);
    gs.push(+segs[segs.length - 1].gamma);
    return { t: ts, g: gs };
  }

  function baseLayout(title, ytitle, axes, extra = {}) {
    return {
      title: { text: title, font: { size: 14 }, x: 0.02 },
      margin: { l: 55, r: 15, t: 32, b: 40 },
      xaxis: { title: { text: "t (s from the quench)" }, range: axes.range ? [...axes.range] : undefined, zeroline: false },
      yaxis: { title: { text: ytitle } },
      showlegend: true,
      legend: LEGEND,
      uirevision: "keep",  // user zoom survives the live redraws
      ...extra,
    };
  }

  class RunView {
    constructor(el, run, axes, { compact = false } = {}) {
      this.el = el;
      this.run = run;
      this.axes = axes;
      this.series = Object.fromEntries(SERIES.map((n) => [n, new SeriesStore()]));
      this.events = new Map();     // seq -> event
      this.withdrawn = new Map();  // seq of a withdrawn mark -> the withdrawn event that records it
      this.armed = null;           // {seq, timer}: the mark whose withdraw button was clicked once
      this.eventsCursor = 0;
      this.rdf = [];               // [{t_s, r, g}] by time
      this.frames = new Map();     // k -> t_s
      this.frameCache = new Map(); // k -> frame data
      this.side = null;
      this.dirty = new Set();
      this.lastFit = 0;
      this.fitN = -1;              // the number of Φ_s samples the JMAK overlay was fitted to
      this.fit = null;
      this.clock = null;           // {t_s, at, rtf}: extrapolates the run's time between status messages
      this.queue = null;           // stream messages held back until the REST reads are in
      this.compact = compact;
      this.build();
    }

    // `role` says which half of a paired quench a run is; older replies only had `kind`
    get role() { return this.run.role || (this.run.kind === "twin" ? "twin" : "bench"); }
    get isBench() { return this.role === "bench"; }
    get isTwin() { return this.role === "twin"; }

    build() {
      const r = this.run;
      const id = S.esc(r.id);
      this.el.innerHTML = `
        <section class="card run-head">
          <h1>Run <span class="run-id">${id}</span> · ${S.esc(r.kind)}
            <span class="status" data-role="status"></span> <span class="live-state" data-role="live">…</span></h1>
          <div class="kv" data-role="params"></div>
          <div class="kv" style="margin-top:.4rem">
            <span><progress max="1" value="0" data-role="progress"></progress> <span data-role="progress-text"></span></span>
            <span>τ_m: <b data-role="tau">–</b></span><span>escaped: <b data-role="escaped">–</b></span>
            <button type="button" class="danger" data-role="abort" hidden>abort run</button>
            <span class="error" data-role="error"></span>
          </div>
          <p class="hint expect" data-role="expect" hidden></p>
        </section>
        ${this.isBench ? `<section class="card operator" data-role="operator" hidden>
          <h2>The bench waits for you</h2>
          <p data-role="operator-text"></p>
          <button type="button" class="primary" data-role="operator-ok">done</button>
          <button type="button" data-role="operator-refuse">cannot: stop the run</button>
          <span class="error" data-role="operator-error"></span>
        </section>` : ""}
        ${this.isBench ? `<section class="card" data-role="marks">
          <h2>By-eye marks <span class="hint">(at the run's current time t = <b data-role="now">–</b>)</span></h2>
          <button type="button" data-role="mark-escaped">cube escaped</button>
          <button type="button" data-role="mark-melted">melted</button>
          <input type="text" size="40" placeholder="note on this run" data-role="note-text">
          <button type="button" data-role="mark-note">add note</button>
          <span class="hint" data-role="marks-state"></span>
        </section>` : ""}
        <details class="card" data-role="events-card"><summary>Events <span class="hint" data-role="events-count">(0)</span></summary>
          <table class="runs events"><thead><tr><th>t (s)</th><th>kind</th><th>detail</th><th></th></tr></thead><tbody data-role="events"></tbody></table>
        </details>
        <div class="${this.compact ? "" : "grid2"}">
          <section class="card"><div class="plot" data-plot="gamma"></div></section>
          <section class="card"><div class="plot" data-plot="phi_s"></div><div class="hint" data-role="fit"></div></section>
          <section class="card"><div class="plot" data-plot="n_c"></div></section>
          <section class="card" data-role="rdf-card"><div class="plot" data-plot="rdf"></div>
            <div class="slider-row"><span>t</span><input type="range" min="0" max="0" value="0" data-role="rdf-slider">
              <span data-role="rdf-t">no profiles yet</span></div></section>
          ${this.isTwin ? `<section class="card" data-role="top-card"><h2>Top view</h2>
            <canvas class="topview" data-role="top"></canvas>
            <div class="slider-row"><button type="button" data-role="play">play</button>
              <input type="range" min="0" max="0" value="0" data-role="top-slider"><span data-role="top-t">no frames yet</span></div>
            <div class="legend hint" data-role="top-legend"></div></section>` : ""}
          ${this.isBench ? `<section class="card" data-role="camera-card"><h2>Camera</h2>
            <img class="camera" data-role="camera" alt="the camera's last analysed frame" hidden>
            <div class="hint" data-role="camera-state">no analysed camera frame yet</div>
            <div class="legend hint">green solid · orange liquid · red on top · grey hidden (video analysis)</div></section>` : ""}
        </div>`;
      this.q = (role) => this.el.querySelector(`[data-role="${role}"]`);
      this.plotDiv = (name) => this.el.querySelector(`[data-plot="${name}"]`);
      for (const name of ["gamma", "phi_s", "n_c"]) {
        const div = this.plotDiv(name);
        Plotly.newPlot(div, [], baseLayout(name, "", this.axes), PLOT_CONFIG);
        this.axes.add(div);
      }
      Plotly.newPlot(this.plotDiv("rdf"), [], {
        title: { text: "g(r; t)", font: { size: 14 }, x: 0.02 }, margin: { l: 55, r: 15, t: 32, b: 40 },
        xaxis: { title: { text: "r (mm)" } }, yaxis: { title: { text: "g" } }, uirevision: "keep",
        legend: LEGEND,
      }, PLOT_CONFIG);
      // a new window re-picks the samples worth drawing (see decimate)
      this.axes.onChange(() => { this.dirty.add("gamma").add("phi_s").add("n_c"); return this.redraw(); });
      this.wireControls();
      this.renderHead();
      this.markDirty("gamma", "phi_s", "n_c", "rdf");
      if (this.isBench) this.watchCamera();
    }

    /** The camera panel: the last frame the video analysis drew over, refetched every second while
     * the run is active (GET /api/runs/{id}/video/image; 404 until a frame was analysed). */
    watchCamera() {
      const img = this.q("camera");
      const state = this.q("camera-state");
      const fetchFrame = () => {
        img.src = `/api/runs/${encodeURIComponent(this.run.id)}/video/image?at=${Date.now()}`;
      };
      img.onload = () => { img.hidden = false; state.textContent = ""; };
      img.onerror = () => { if (img.hidden) state.textContent = "no analysed camera frame yet"; };
      fetchFrame();
      const timer = setInterval(() => {
        if (!this.el.isConnected) { clearInterval(timer); return; }
        if (S.ACTIVE.has(this.run.status)) fetchFrame();
      }, 1000);
    }

    wireControls() {
      const abort = this.q("abort");
      let armed = null;
      // two clicks, so a stray click cannot end a quench; no confirm(): it blocks the live redraws
      abort.onclick = async () => {
        if (!armed) {
          abort.textContent = "click again to abort";
          armed = setTimeout(() => { armed = null; abort.textContent = "abort run"; }, 4000);
          return;
        }
        clearTimeout(armed);
        armed = null;
        abort.disabled = true;
        try {
          this.applyRun(await S.post(`/api/runs/${encodeURIComponent(this.run.id)}/abort`));
          this.q("error").textContent = "";
        } catch (e) {
          this.q("error").textContent = `abort failed: ${e.message}`;
        } finally {
          abort.disabled = false;
          abort.textContent = "abort run";
        }
      };
      if (this.isBench) {
        const mark = async (kind, text) => {
          const t = this.now();
          const state = this.q("marks-state");
          try {
            const ev = await S.post(`/api/runs/${encodeURIComponent(this.run.id)}/events`, { kind, t_s: t, text });
            this.addEvents([ev]);
            state.textContent = `${kind} marked at t = ${S.seconds(ev.t_s ?? t)}`;
            state.classList.remove("error");
          } catch (e) {
            state.textContent = `mark failed: ${e.message}`;
            state.classList.add("error");
          }
        };
        // a manual generator setting the procedure waits on (progress.awaiting_operator)
        const answer = async (ok) => {
          const err = this.q("operator-error");
          for (const b of ["operator-ok", "operator-refuse"]) this.q(b).disabled = true;
          try {
            this.applyRun(await S.post(`/api/runs/${encodeURIComponent(this.run.id)}/confirm`, { ok }));
            err.textContent = "";
          } catch (e) {
            err.textContent = `answer not taken: ${e.message}`;
          } finally {
            for (const b of ["operator-ok", "operator-refuse"]) this.q(b).disabled = false;
          }
        };
        this.q("operator-ok").onclick = () => answer(true);
        this.q("operator-refuse").onclick = () => answer(false);
        this.q("mark-escaped").onclick = () => mark("cube_escaped", "");
        this.q("mark-melted").onclick = () => mark("melted", "");
        this.q("mark-note").onclick = () => {
          const input = this.q("note-text");
          if (!input.value.trim()) { this.q("marks-state").textContent = "write the note first"; return; }
          mark("note", input.value.trim()).then(() => { input.value = ""; });
        };
        setInterval(() => { const n = this.now(); this.q("now").textContent = n === null ? "–" : S.seconds(n); }, 250);
      }
      // withdraw an operator's mark: two clicks, like abort (a confirm() would block the live redraws)
      this.q("events").addEventListener("click", (ev) => {
        const b = ev.target.closest("button[data-withdraw]");
        if (b) this.withdrawClick(+b.dataset.withdraw);
      });
      const slider = this.q("rdf-slider");
      slider.oninput = () => { slider.dataset.follow = String(+slider.value === +slider.max); this.markDirty("rdf"); };
      slider.dataset.follow = "true";
      if (this.isTwin) {
        const ts = this.q("top-slider");
        ts.dataset.follow = "true";
        ts.oninput = () => { ts.dataset.follow = String(+ts.value === +ts.max); this.showFrame(); };
        const play = this.q("play");
        let timer = null;
        play.onclick = () => {
          if (timer) { clearInterval(timer); timer = null; play.textContent = "play"; return; }
          if (+ts.value >= +ts.max) ts.value = 0;
          play.textContent = "pause";
          timer = setInterval(() => {
            if (+ts.value >= +ts.max) { clearInterval(timer); timer = null; play.textContent = "play"; return; }
            ts.value = +ts.value + 1;
            this.showFrame();
          }, 200);
        };
        window.addEventListener("resize", () => this.showFrame());
      }
    }

    /** The run's current time from the quench, s: the last progress report advanced by the wall clock.
     *  A report from the preparation is not advanced past the quench: the bench switches its relay
     *  there, and its clock waits while the page's would run on (a mark would fall before the quench). */
    now() {
      if (this.clock && S.ACTIVE.has(this.run.status)) {
        const t = this.clock.t_s + ((performance.now() - this.clock.at) / 1000) * (this.clock.rtf || 1);
        return this.clock.t_s < 0 ? Math.min(t, 0) : t;
      }
      const t = this.series.gamma.lastT;
      return Number.isFinite(t) ? t : null;
    }

    applyRun(run) {
      this.run = run;
      const p = run.progress || {};
      if (p.t_s !== undefined && p.t_s !== null) {
        this.clock = { t_s: p.t_s, at: performance.now(), rtf: this.isTwin ? (p.rtf || 0) : 1 };
      }
      this.renderHead();
    }

    renderHead() {
      const r = this.run;
      const st = this.q("status");
      st.textContent = r.status;
      st.className = `status ${r.status}`;
      this.el.dataset.status = r.status;
      const twin = this.isTwin;
      const prep = r.prep_s > 0;  // a twin started at Γ_f has no Γ₀ to show
      const parts = [
        [prep ? "Γ₀ → Γ_f" : "Γ_f", S.gammaText(r)],
        [prep ? "f₀ → f" : "f", `${S.freqText(r)} Hz`],
        ["prep", S.seconds(r.prep_s)], ["duration", S.seconds(r.duration)],
      ];
      if (twin) parts.push(["lattice", `${r.lattice}²`], ["model", r.model], ["preset", r.preset], ["seed", r.seed]);
      // the contact materials its twin ran with, when not the defaults (docs/contact_law.md)
      const materials = Object.entries(r.materials || {});
      if (materials.length) parts.push(["materials", materials.map(([k, v]) => `${k} ${v}`).join(", ")]);
      parts.push(["started", S.when(r.started_at)]);
      if (r.linked_run_id) parts.push(["linked run", `<a href="/web/run.html?id=${encodeURIComponent(r.linked_run_id)}">${S.esc(r.linked_run_id)}</a>`]);
      this.q("params").innerHTML = parts.map(([k, v]) => `<span>${k}: <b>${k === "linked run" ? v : S.esc(v)}</b></span>`).join("");
      const p = r.progress || {};
      const frac = p.t_end_s ? Math.max(0, Math.min(1, (p.t_s ?? 0) / p.t_end_s)) : (S.ACTIVE.has(r.status) ? 0 : 1);
      this.q("progress").value = frac;
      const compiling = S.ACTIVE.has(r.status) && p.compiling;
      this.q("progress-text").dataset.compiling = String(Boolean(compiling));
      const bits = compiling ? [] : [`t = ${S.seconds(p.t_s)} of ${S.seconds(p.t_end_s ?? r.duration)}`];
      if (p.rtf !== undefined && p.rtf !== null) bits.push(`real-time factor ${S.num(p.rtf)}`);
      if (p.eta_s !== undefined && p.eta_s !== null && S.ACTIVE.has(r.status)) bits.push(`ETA ${S.seconds(p.eta_s)}`);
      this.q("progress-text").textContent = bits.join(" · ");
      this.q("tau").textContent = S.tauText(r);
      this.q("escaped").textContent = r.n_escaped ?? "–";
      this.q("error").textContent = r.error ? `error: ${r.error}` : "";
      this.q("abort").hidden = !S.ACTIVE.has(r.status);
      if (this.isBench) {
        for (const b of ["mark-escaped", "mark-melted"]) this.q(b).disabled = !S.ACTIVE.has(r.status);
        const ask = S.ACTIVE.has(r.status) ? p.awaiting_operator : null;
        this.q("operator").hidden = !ask;
        this.q("operator-text").textContent = ask || "";
      }
      if (p.message && S.ACTIVE.has(r.status)) this.q("progress-text").textContent = [...bits, p.message].join(" · ");
    }

    // ---- data in ----------------------------------------------------------------------------
    async load() {
      const id = encodeURIComponent(this.run.id);
      this.queue = [];
      this.stream = S.follow(this.run.id, {
        status: (d) => this.onStream("status", d), samples: (d) => this.onStream("samples", d),
        events: (d) => this.onStream("events", d), rdf: (d) => this.onStream("rdf", d),
        frame: (d) => this.onStream("frame", d), end: (d) => this.onStream("end", d),
      }, { onState: (s) => { const el = this.q("live"); el.textContent = s; el.className = `live-state ${s}`; } });
      // The stream is opened first and held back, so nothing between the reads and the stream is lost;
      // whatever both deliver is dropped the second time.
      const reads = SERIES.map((name) => S.get(`/api/runs/${id}/series/${name}`)
        .then((d) => { this.series[name].add(d.t, d.v, d.sigma); this.series[name].cursor = d.cursor; })
        .catch((e) => { if (e.status !== 404) throw e; }));
      reads.push(S.get(`/api/runs/${id}/events`).then((d) => { this.addEvents(d.items); this.eventsCursor = d.cursor; }));
      reads.push(S.get(`/api/runs/${id}/rdf`).then((d) => this.addRdf(d.items)).catch(() => {}));
      if (this.isTwin) reads.push(S.get(`/api/runs/${id}/frames`).then((d) => this.addFrames(d.items)).catch(() => {}));
      try {
        await Promise.all(reads);
      } catch (e) {
        this.q("error").textContent = `could not read the run's data: ${e.message}`;
      }
      const held = this.queue;
      this.queue = null;
      for (const [type, data] of held) this.onStream(type, data);
      this.dirty.add("gamma").add("phi_s").add("n_c").add("rdf");
      await this.redraw();
      await this.expectation();
    }

    /**
     * What the fit of the stored runs like this one (same kind; a twin's model and lattice) expects:
     * said on the page when it expects no melting within the run's duration. Quiet when there is no fit,
     * and for a run that has melted.
     */
    async expectation() {
      const r = this.run, el = this.q("expect");
      // a run that melted needs no forecast; the fit costs the service seconds, so it is not asked for
      if (r.tau_m && r.tau_m.value_s != null && !r.tau_m.censored) return;
      const like = this.isTwin ? { kind: r.kind === "paired" ? "paired" : "twin", model: r.model, lattice: r.lattice }
        : { kind: r.kind };
      let fit;
      try { fit = await S.get(`/api/fits/melting-time${S.query(like)}`); } catch { return; }
      if (!fit || fit.gamma_c == null || fit.A == null || fit.nu == null) return;
      const which = this.isTwin ? `${like.kind} runs of ${r.lattice}² ${r.model}` : `${like.kind} runs`;
      const basis = `the fit of the ${fit.n_runs} stored ${which} (Γ_c = ${S.num(fit.gamma_c, 4)}, ν = ${S.num(fit.nu)})`;
      let text = "";
      if (r.gamma_f <= fit.gamma_c) {
        text = `Not expected to melt: Γ_f = ${S.num(r.gamma_f)} is at or below Γ_c in ${basis}.`;
      } else {
        const tau = fit.A * Math.pow(r.gamma_f - fit.gamma_c, -fit.nu);
        if (tau > r.duration) {
          text = `Not expected to melt within its ${S.seconds(r.duration)}: ${basis} expects τ_m ≈ ${S.seconds(tau)} at Γ_f = ${S.num(r.gamma_f)}.`;
        }
        el.dataset.expectedTauS = String(tau);
      }
      el.textContent = text;
      el.hidden = !text;
    }

    onStream(type, data) {
      if (this.queue) { this.queue.push([type, data]); return; }
      if (type === "status") this.applyRun(data);
      else if (type === "samples") {
        if (!this.series[data.series]) this.series[data.series] = new SeriesStore();
        // a replay of what the REST reads already gave adds nothing and costs no redraw
        if (this.series[data.series].add(data.t, data.v, data.sigma)) {
          this.markDirty(data.series === "gamma_flags" ? "gamma" : data.series);
        }
      } else if (type === "events") this.addEvents(data.items);
      else if (type === "rdf") this.addRdf([data]);
      else if (type === "frame") this.addFrames([data]);
      else if (type === "end") { this.renderHead(); this.markDirty("phi_s"); }  // the final JMAK fit
    }

    addEvents(items) {
      let added = 0;
      for (const ev of items || []) {
        if (this.events.has(ev.seq)) continue;
        this.events.set(ev.seq, ev);
        added++;
        if (ev.kind === "withdrawn" && ev.detail && Number.isFinite(ev.detail.seq)) this.withdrawn.set(ev.detail.seq, ev);
      }
      if (!added) return;
      this.markDirty("gamma", "phi_s", "n_c");
      this.renderEvents();
    }

    /** A mark an operator recorded (through the API or this page) and has not withdrawn. */
    isMark(e) { return e.source === "operator" && MARK_KINDS.has(e.kind); }

    /** The events that count on the plots: all but withdrawn marks (and the withdrawals). */
    standing(kind) {
      return [...this.events.values()].filter((e) => e.kind === kind && !this.withdrawn.has(e.seq));
    }

    renderEvents() {
      const all = [...this.events.values()].sort((a, b) => a.seq - b.seq);
      this.q("events-count").textContent = `(${all.length})`;
      const detail = (d) => (d == null ? "" : d.text !== undefined && Object.keys(d).length === 1 ? d.text : S.detailText(d));
      const action = (e) => {
        if (!this.isMark(e)) return "";
        const w = this.withdrawn.get(e.seq);
        if (w) return `<span class="hint">withdrawn${w.detail.reason ? `: ${S.esc(w.detail.reason)}` : ""}</span>`;
        const armed = this.armed && this.armed.seq === e.seq;
        return `<button type="button" class="withdraw${armed ? " armed" : ""}" data-withdraw="${e.seq}">${armed ? "click again to withdraw" : "withdraw"}</button>`;
      };
      const what = (e) => {
        if (e.kind !== "withdrawn" || !e.detail) return detail(e.detail);
        const d = e.detail;
        return `mark ${d.seq} (${d.kind}${d.t_s == null ? "" : ` at t = ${S.num(d.t_s, 4)} s`}${d.text ? `: ${d.text}` : ""}) no longer counts`
          + (d.reason ? `: ${d.reason}` : "");
      };
      this.q("events").innerHTML = all.map((e) => {
        const gone = this.withdrawn.has(e.seq);
        return `<tr data-kind="${S.esc(e.kind)}" data-seq="${e.seq}"${gone ? ' class="withdrawn"' : ""}>
          <td>${e.t_s == null ? "–" : S.num(e.t_s, 4)}</td><td>${S.esc(e.kind)}</td><td>${S.esc(what(e))}</td><td>${action(e)}</td></tr>`;
      }).join("");
    }

    async withdrawClick(seq) {
      if (!this.armed || this.armed.seq !== seq) {
        if (this.armed) clearTimeout(this.armed.timer);
        this.armed = { seq, timer: setTimeout(() => { this.armed = null; this.renderEvents(); }, WITHDRAW_ARM_MS) };
        this.renderEvents();
        return;
      }
      clearTimeout(this.armed.timer);
      this.armed = null;
      const err = this.q("error");
      const id = encodeURIComponent(this.run.id);
      try {
        const ev = await S.post(`/api/runs/${id}/events/${seq}/withdraw`, {});
        err.textContent = "";
        this.addEvents([ev]);
        // n_escaped and τ_m as the withdrawal left them (the stream's next status says so too)
        this.applyRun(await S.get(`/api/runs/${id}`));
      } catch (e) {
        err.textContent = `withdraw failed: ${e.message}`;
      } finally {
        this.renderEvents();
      }
    }

    addRdf(items) {
      const known = new Set(this.rdf.map((p) => p.t_s));
      const fresh = (items || []).filter((p) => !known.has(p.t_s));
      if (!fresh.length) return;
      this.rdf.push(...fresh);
      this.rdf.sort((a, b) => a.t_s - b.t_s);
      const slider = this.q("rdf-slider");
      slider.max = Math.max(0, this.rdf.length - 1);
      if (slider.dataset.follow === "true") slider.value = slider.max;
      this.markDirty("rdf");
    }

    addFrames(items) {
      const before = this.frames.size;
      for (const f of items || []) this.frames.set(f.k, f.t_s);
      if (!this.isTwin || this.frames.size === before) return;
      const ts = this.q("top-slider");
      ts.max = Math.max(0, this.frames.size - 1);
      if (ts.dataset.follow === "true") ts.value = ts.max;
      this.showFrame();
    }

    // ---- drawing ------------------------------------------------------------------------------
    markDirty(...names) {
      for (const n of names) this.dirty.add(n);
      if (this.redrawTimer) return;
      this.redrawTimer = setTimeout(() => { this.redrawTimer = null; this.redraw(); }, REDRAW_MS);
    }

    /** Draw what changed; resolves when Plotly has drawn it. */
    redraw() {
      clearTimeout(this.redrawTimer);
      this.redrawTimer = null;
      const names = [...this.dirty];
      this.dirty.clear();
      const drawn = [];
      for (const n of names) {
        if (n === "gamma") drawn.push(this.drawGamma());
        else if (n === "phi_s") drawn.push(this.drawPhi());
        else if (n === "n_c") drawn.push(this.drawNc());
        else if (n === "rdf") drawn.push(this.drawRdf());
      }
      return Promise.all(drawn);
    }

    eventLines() {
      return this.standing("melted").map((e) => ({
        type: "line", xref: "x", yref: "paper", x0: e.t_s, x1: e.t_s, y0: 0, y1: 1,
        line: { color: "#b42318", dash: "dash", width: 1.5 },
      }));
    }

    drawGamma() {
      const s = this.series.gamma, r = this.run;
      const tEnd = Math.max((r.progress && r.progress.t_end_s) || r.duration || 1, Number.isFinite(s.lastT) ? s.lastT : 0);
      const tPrep = -(r.prep_s || 0);
      const traces = [];
      const dg = decimate(s.t, s.v, this.axes.range, s.sigma && s.sigma.length === s.t.length ? s.sigma : null);
      if (dg.e) {
        const edge = (sign) => dg.y.map((v, i) => (v === null || dg.e[i] === null ? null : v + sign * dg.e[i]));
        traces.push({ x: dg.x, y: edge(1), mode: "lines", line: { width: 0 }, showlegend: false, hoverinfo: "skip" });
        traces.push({ x: dg.x, y: edge(-1), mode: "lines", line: { width: 0 }, fill: "tonexty",
          fillcolor: "rgba(37,99,235,.15)", name: "± σ", hoverinfo: "skip" });
      }
      const cmd = commanded(r.protocol);
      if (cmd) traces.push({ x: cmd.t, y: cmd.g, mode: "lines", line: { shape: "hv", color: "#667085", dash: "dot", width: 1.5 },
        name: r.protocol.label === "bench-measured" ? "Γ drive (bench-measured)" : "Γ commanded (protocol)" });
      traces.push({ x: dg.x, y: dg.y, type: "scatter", mode: s.t.length > 300 ? "lines" : "lines+markers", marker: { size: 4 },
        name: `Γ measured (${s.t.length})`, line: { color: "#2563eb", width: 1.5 } });
      this.plotDiv("gamma").dataset.drawn = String(dg.x.length);
      const band = (x0, x1, g, label) => ({
        type: "rect", xref: "x", yref: "y", x0, x1, y0: g * (1 - GAMMA_BAND), y1: g * (1 + GAMMA_BAND),
        fillcolor: "rgba(6,118,71,.12)", line: { width: 0 }, layer: "below", name: label,
      });
      const fl = this.series.gamma_flags;
      if (fl && fl.t.length) {
        // flagged Γ windows as marks along the top: their Γ is doubtful or missing (null)
        const names = fl.v.map((bits) => GAMMA_FLAGS.filter((_, i) => (bits >> i) & 1).join(", ") || String(bits));
        traces.push({ x: fl.t, y: fl.t.map(() => 1), yaxis: "y2", mode: "markers", name: `flagged Γ windows (${fl.t.length})`,
          marker: { symbol: "triangle-down", size: 8, color: "#b54708" }, text: names, hoverinfo: "x+text" });
      }
      const shapes = [band(0, tEnd, r.gamma_f, "target Γ_f")];
      if (tPrep < 0) shapes.push(band(tPrep, 0, r.gamma0, "Γ_0"));
      shapes.push({ type: "line", xref: "x", yref: "paper", x0: 0, x1: 0, y0: 0, y1: 1, line: { color: "#1d2430", width: 1.5 } });
      shapes.push(...this.eventLines());
      const layout = baseLayout("Γ(t)", "Γ", this.axes, {
        shapes, yaxis2: { overlaying: "y", range: [0, 1.05], visible: false, fixedrange: true },
        annotations: [{ x: 0, y: 1, xref: "x", yref: "paper", text: "quench", showarrow: false, xanchor: "left", yanchor: "top", font: { size: 11 } },
          { x: tEnd, y: r.gamma_f * (1 + GAMMA_BAND), xref: "x", yref: "y", text: `Γ_f = ${S.num(r.gamma_f)} ± ${GAMMA_BAND * 100} %`,
            showarrow: false, xanchor: "right", yanchor: "bottom", font: { size: 11, color: "#067647" } }],
      });
      this.plotDiv("gamma").dataset.points = String(s.t.length);
      return Plotly.react(this.plotDiv("gamma"), traces, layout, PLOT_CONFIG);
    }

    drawPhi() {
      const s = this.series.phi_s;
      const dp = decimate(s.t, s.v, this.axes.range);
      const traces = [{ x: dp.x, y: dp.y, type: "scatter", mode: s.t.length > 300 ? "lines" : "lines+markers", marker: { size: 4 },
        name: `Φ_s (${s.t.length})`, line: { color: "#2563eb", width: 1.5 } }];
      this.plotDiv("phi_s").dataset.drawn = String(dp.x.length);
      const nowMs = performance.now();
      const done = !S.ACTIVE.has(this.run.status);
      // refit only for new samples: at most every FIT_MS while live, once more when the run is over
      if (s.t.length && s.t.length !== this.fitN && (nowMs - this.lastFit > FIT_MS || done)) {
        this.fit = jmak.fit(s.t, s.v);
        this.lastFit = nowMs;
        this.fitN = s.t.length;
      } else if (!s.t.length) this.fit = { reason: "no samples yet" };
      const f = this.fit;
      const fitEl = this.q("fit");
      if (f && f.k !== undefined) {
        const c = jmak.curve(f, s.t[0], s.t[s.t.length - 1]);
        traces.push({ x: c.t, y: c.v, mode: "lines", name: `JMAK: k = ${S.num(f.k)} s⁻¹, t₀ = ${S.num(f.t0)} s`,
          line: { color: "#d92d20", width: 2, dash: "dot" } });
        fitEl.textContent = `JMAK fit Φ_s = exp(−k (t − t₀)) on ${f.n} samples: k = ${S.num(f.k)} 1/s, t₀ = ${S.num(f.t0)} s, RSS ${S.num(f.rss)}`;
        fitEl.dataset.fitted = "true";
      } else {
        fitEl.textContent = `JMAK fit: not yet (${f ? f.reason : "no samples"})`;
        fitEl.dataset.fitted = "false";
      }
      this.plotDiv("phi_s").dataset.points = String(s.t.length);
      return Plotly.react(this.plotDiv("phi_s"), traces, baseLayout("Φ_s(t)", "Φ_s", this.axes, {
        yaxis: { title: { text: "Φ_s" }, range: [-0.05, 1.05] }, shapes: this.eventLines() }), PLOT_CONFIG);
    }

    drawNc() {
      const s = this.series.n_c;
      const dn = decimate(s.t, s.v, this.axes.range);
      const traces = [{ x: dn.x, y: dn.y, type: "scatter", mode: "lines", line: { shape: "hv", color: "#2563eb" }, name: `N_c (${s.t.length})` }];
      this.plotDiv("n_c").dataset.drawn = String(dn.x.length);
      const escapes = this.standing("cube_escaped").sort((a, b) => a.t_s - b.t_s);
      if (escapes.length) {
        // the twin's events carry N_c after the escape; a by-eye mark counts itself
        const yOf = (e, i) => (e.detail && Number.isFinite(e.detail.n_c) ? e.detail.n_c : i + 1);
        traces.push({ x: escapes.map((e) => e.t_s), y: escapes.map(yOf), mode: "markers", name: `escape events (${escapes.length})`,
          marker: { symbol: "x", size: 8, color: "#d92d20" },
          text: escapes.map((e) => (typeof e.detail === "string" ? e.detail : S.detailText(e.detail))), hoverinfo: "x+y+text" });
      }
      this.plotDiv("n_c").dataset.points = String(s.t.length);
      return Plotly.react(this.plotDiv("n_c"), traces, baseLayout("N_c(t): cubes that left the layer", "N_c", this.axes,
        { shapes: this.eventLines() }), PLOT_CONFIG);
    }

    drawRdf() {
      const card = this.q("rdf-card");
      if (!this.rdf.length) {
        card.hidden = this.isBench;
        return null;
      }
      card.hidden = false;
      const slider = this.q("rdf-slider");
      const i = Math.min(+slider.value, this.rdf.length - 1);
      const ref = this.rdf[0], cur = this.rdf[i];
      const mm = (r) => r.map((x) => x * 1e3);
      const traces = [
        { x: mm(ref.r), y: ref.g, mode: "lines", name: `t = ${S.num(ref.t_s)} s (first profile)`, line: { color: "#98a2b3", dash: "dash" } },
        { x: mm(cur.r), y: cur.g, mode: "lines", name: `t = ${S.num(cur.t_s)} s`, line: { color: "#2563eb", width: 2 } },
      ];
      const shapes = [{ type: "line", xref: "paper", x0: 0, x1: 1, yref: "y", y0: 1, y1: 1, line: { color: "#667085", width: 1, dash: "dot" } }];
      const annotations = [];
      if (this.side) {
        // the square lattice's shells: a crystal peaks here, a liquid's peaks wash out beyond the first
        // neighbouring shells (2d, √5 d) sit close: the labels alternate between two rows, and each
        // is anchored to the side away from its neighbour
        const guides = [[1, "d", "center"], [Math.SQRT2, "√2 d", "center"], [2, "2d", "right"], [Math.sqrt(5), "√5 d", "left"]];
        guides.forEach(([m, label, anchor], i) => {
          const x = m * this.side * 1e3;
          shapes.push({ type: "line", xref: "x", yref: "paper", x0: x, x1: x, y0: 0, y1: 1, line: { color: "#d0d5dd", width: 1 } });
          annotations.push({ x, y: i % 2 ? 0.97 : 1, xref: "x", yref: "paper", text: label, showarrow: false,
            yanchor: i % 2 ? "top" : "bottom", xanchor: anchor, font: { size: 10 }, bgcolor: "rgba(255,255,255,.85)" });
        });
      }
      this.q("rdf-t").textContent = `t = ${S.num(cur.t_s)} s (${i + 1}/${this.rdf.length})`;
      return Plotly.react(this.plotDiv("rdf"), traces, {
        title: { text: "g(r; t)", font: { size: 14 }, x: 0.02 }, margin: { l: 55, r: 15, t: 32, b: 40 },
        xaxis: { title: { text: "r (mm)" } }, yaxis: { title: { text: "g" }, rangemode: "tozero" }, shapes, annotations,
        uirevision: "keep", legend: LEGEND,
      }, PLOT_CONFIG);
    }

    /** The frame number the top view's slider points at (frames arrive in any order). */
    sliderFrame() {
      const ks = [...this.frames.keys()].sort((a, b) => a - b);
      const i = Math.min(+this.q("top-slider").value, ks.length - 1);
      return { k: ks[i], i, count: ks.length };
    }

    async showFrame() {
      if (!this.isTwin || !this.frames.size) return;
      const { k, i, count } = this.sliderFrame();
      this.q("top-t").textContent = `t = ${S.num(this.frames.get(k))} s (frame ${k}, ${i + 1}/${count})`;
      let frame = this.frameCache.get(k);
      if (!frame) {
        try {
          frame = await S.get(`/api/runs/${encodeURIComponent(this.run.id)}/frames/${k}`);
        } catch (e) {
          this.q("top-legend").textContent = `frame ${k}: ${e.message} (retrying)`;
          // e.g. the service is restarting: try again while this frame is still the one asked for
          clearTimeout(this.frameRetry);
          this.frameRetry = setTimeout(() => this.showFrame(), 1000);
          return;
        }
        this.frameCache.set(k, frame);
        if (this.frameCache.size > 200) this.frameCache.delete(this.frameCache.keys().next().value);
        if (!this.side && frame.side) { this.side = frame.side; this.markDirty("rdf"); }
      }
      // a slower fetch must not paint over the frame the slider has moved on to (asked for again
      // now: frames that arrived meanwhile count, or an older reply would pass for the newest)
      if (this.sliderFrame().k !== k) return;
      const counts = topview.draw(this.q("top"), frame);
      this.q("top").dataset.frame = String(k);
      this.q("top-legend").innerHTML = ["solid", "liquid", "escaped"]
        .map((st) => `<span class="${st}">${st} ${counts[st] || 0}</span>`).join("");
    }
  }

  async function main() {
    const id = new URLSearchParams(location.search).get("id");
    if (!id) { root.innerHTML = `<p class="error">no run given: open this page as /web/run.html?id=&lt;run id&gt;</p>`; return; }
    let run;
    try {
      run = await S.get(`/api/runs/${encodeURIComponent(id)}`);
    } catch (e) {
      root.innerHTML = `<p class="error">run ${S.esc(id)}: ${S.esc(e.message)}</p>`;
      return;
    }
    document.title = `shakelab · run ${run.id}`;
    const axes = new TimeAxes();
    if (run.linked_run_id !== null && run.linked_run_id !== undefined) {
      let other;
      try { other = await S.get(`/api/runs/${encodeURIComponent(run.linked_run_id)}`); } catch { other = null; }
      if (other) {
        const isTwin = (r) => (r.role || (r.kind === "twin" ? "twin" : "bench")) === "twin";
        const [bench, twin] = isTwin(other) ? [run, other] : [other, run];
        axes.cover([bench, twin]);
        root.innerHTML = `<p class="hint">Paired quench: the bench run and its twin on shared time axes.</p>
          <div class="paired"><div data-side="bench"></div><div data-side="twin"></div></div>`;
        const views = [new RunView(root.querySelector('[data-side="bench"]'), bench, axes, { compact: true }),
          new RunView(root.querySelector('[data-side="twin"]'), twin, axes, { compact: true })];
        window.shakelabViews = views;
        window.shakelabAxes = axes;
        await Promise.all(views.map((v) => v.load()));
        firstRendered();
        return;
      }
    }
    axes.cover([run]);
    root.innerHTML = "<div></div>";
    const view = new RunView(root.firstElementChild, run, axes);
    window.shakelabViews = [view];
    window.shakelabAxes = axes;
    await view.load();
    firstRendered();
  }

  // Time to first render (ms from navigation start): every plot drawn with all the data read so far.
  // benchmarks/web_first_render.py reads it; a person can read it in the console.
  function firstRendered() {
    const ms = performance.now();
    document.body.dataset.firstRenderMs = ms.toFixed(1);
    console.info(`shakelab: first render after ${ms.toFixed(0)} ms`);
  }

  main();
})();
