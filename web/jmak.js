// The JMAK law with exponent 1 that the study fits to the solid fraction (physics.md, "The observables"):
//   Φ_s(t) = 1                       for t ≤ t0
//   Φ_s(t) = exp(−k (t − t0))        for t > t0           (k in 1/s, t and t0 in s from the quench)
// fitted by least squares on Φ_s itself (not on ln Φ_s, which would give the noisy liquid tail, where
// Φ_s ≈ 0, all the weight). This is the dashboard's live overlay; the archived fit of a run belongs to
// the twin's fits module.
"use strict";

const jmak = (() => {
  const MAX_POINTS = 2000;   // the fit runs on every redraw: decimate long series to keep it ~ms
  const MIN_DECAY = 0.2;     // "fittable" once Φ_s has fallen by 20 %: before, k is unidentified
  const TAIL = 0.25;         // ... and stayed down: judged on the mean of the latest quarter, so one
                             // dip of a small, fluctuating layer does not count as melting
  const MIN_AFTER = 8;       // and at least this many samples lie after t0

  function model(t, k, t0) { return t <= t0 ? 1 : Math.exp(-k * (t - t0)); }

  function rss(t, v, k, t0) {
    let s = 0;
    for (let i = 0; i < t.length; i++) { const d = v[i] - model(t[i], k, t0); s += d * d; }
    return s;
  }

  // Golden-section minimum of f on [a, b]; f is unimodal there for the cases we meet (checked by the grid).
  function golden(f, a, b, iters = 48) {
    const g = (Math.sqrt(5) - 1) / 2;
    let c = b - g * (b - a), d = a + g * (b - a), fc = f(c), fd = f(d);
    for (let i = 0; i < iters; i++) {
      if (fc < fd) { b = d; d = c; fd = fc; c = b - g * (b - a); fc = f(c); }
      else { a = c; c = d; fc = fd; d = a + g * (b - a); fd = f(d); }
    }
    return fc < fd ? [c, fc] : [d, fd];
  }

  function bestK(t, v, t0, span) {
    // search ln k: the decay time 1/k may lie anywhere from 1/1000 to 1000 observation spans
    const [lk, r] = golden((lk) => rss(t, v, Math.exp(lk), t0), Math.log(1e-3 / span), Math.log(1e3 / span));
    return [Math.exp(lk), r];
  }

  /**
   * Fit Φ_s samples (t in s, v dimensionless). Returns {k, t0, rss, n} or {reason} when the data
   * cannot identify the law yet.
   */
  function fit(tIn, vIn) {
    const n0 = Math.min(tIn.length, vIn.length);
    if (n0 < MIN_AFTER + 2) return { reason: `only ${n0} samples` };
    const stride = Math.max(1, Math.ceil(n0 / MAX_POINTS));
    const t = [], v = [];
    for (let i = 0; i < n0; i += stride) if (Number.isFinite(tIn[i]) && Number.isFinite(vIn[i])) { t.push(tIn[i]); v.push(vIn[i]); }
    const tail = v.slice(Math.floor(v.length * (1 - TAIL)));
    const recent = tail.reduce((a, x) => a + x, 0) / tail.length;
    if (recent > 1 - MIN_DECAY) return { reason: `Φ_s has not decayed yet (mean of the latest quarter ${recent.toFixed(3)})` };
    const tmin = t[0], tmax = t[t.length - 1], span = tmax - tmin;
    if (!(span > 0)) return { reason: "all samples at one time" };
    // t0 on a grid first (the RSS has kinks at sample times), then refined around the best cell
    const cells = 80;
    let best = null;
    for (let j = 0; j < cells; j++) {
      const t0 = tmin + (span * j) / cells;
      const [k, r] = bestK(t, v, t0, span);
      if (!best || r < best.rss) best = { k, t0, rss: r };
    }
    const h = span / cells;
    const [t0, r] = golden((x) => bestK(t, v, x, span)[1], Math.max(tmin, best.t0 - h), Math.min(tmax, best.t0 + h), 30);
    if (r < best.rss) best = { k: bestK(t, v, t0, span)[0], t0, rss: r };
    const after = t.filter((x) => x > best.t0).length;
    if (after < MIN_AFTER) return { reason: `only ${after} samples after t0` };
    return { ...best, n: t.length };
  }

  /** The fitted curve on `m` points spanning [t_first, t_last], for plotting. */
  function curve(p, tFirst, tLast, m = 200) {
    const t = [], v = [];
    // include t0 itself so the kink is drawn sharp
    const pts = [];
    for (let i = 0; i < m; i++) pts.push(tFirst + ((tLast - tFirst) * i) / (m - 1));
    if (p.t0 > tFirst && p.t0 < tLast) pts.push(p.t0);
    pts.sort((a, b) => a - b);
    for (const x of pts) { t.push(x); v.push(model(x, p.k, p.t0)); }
    return { t, v };
  }

  return { fit, curve, model };
})();
