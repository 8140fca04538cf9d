// The samples of a live series on the page: kept once each however often the stream replays them,
// and thinned to what a plot can show. Used by run.js; tested in tests/test_web_dashboards.py.
"use strict";

const liveSeries = (() => {
  /** Time-ordered samples of one series; drops anything not newer than what it holds (replays). */
  class SeriesStore {
    constructor() { this.t = []; this.v = []; this.sigma = null; this.cursor = 0; }
    get lastT() { return this.t.length ? this.t[this.t.length - 1] : -Infinity; }
    /** Append the samples newer than the last one held; returns how many were new. */
    add(t, v, sigma) {
      let added = 0;
      for (let i = 0; i < t.length; i++) {
        if (this.t.length && !(t[i] > this.lastT)) continue;
        // σ stays aligned with t even when only some replies carry it
        if (sigma && !this.sigma) this.sigma = new Array(this.t.length).fill(null);
        this.t.push(t[i]);
        this.v.push(v[i]);
        if (this.sigma) this.sigma.push(sigma ? sigma[i] : null);
        added++;
      }
      return added;
    }
  }

  const DRAW_BUCKETS = 1500;  // a plot ~1000 px wide: beyond ~2 points per pixel column nothing more shows

  /**
   * The samples of a time series worth drawing in the window `range` (s): all of them when few, else
   * the minimum and maximum of each of DRAW_BUCKETS slices, so spikes and steps survive while the SVG
   * path stays a few thousand points however long the run. A slice without a finite sample (a hole
   * in the record, null) is drawn as a gap; a missing sample inside a slice is not visible anyway.
   * `extra` (e.g. σ) is picked at the same samples and returned as `e`.
   */
  function decimate(t, v, range, extra = null) {
    let i0 = 0, i1 = t.length;
    if (range) {
      const lower = (x) => { let lo = 0, hi = t.length; while (lo < hi) { const m = (lo + hi) >> 1; if (t[m] < x) lo = m + 1; else hi = m; } return lo; };
      i0 = Math.max(0, lower(range[0]) - 1);
      i1 = Math.min(t.length, lower(range[1]) + 1);
    }
    if (i1 - i0 <= 2 * DRAW_BUCKETS) {
      return { x: t.slice(i0, i1), y: v.slice(i0, i1), e: extra ? extra.slice(i0, i1) : null };
    }
    const x = [], y = [], ex = [];
    const pick = (i) => { x.push(t[i]); y.push(v[i]); if (extra) ex.push(extra[i]); };
    const step = (i1 - i0) / DRAW_BUCKETS;
    for (let b = 0; b < DRAW_BUCKETS; b++) {
      const a = i0 + Math.floor(b * step), e = Math.min(i1, i0 + Math.floor((b + 1) * step));
      let lo = -1, hi = -1;
      for (let i = a; i < e; i++) {
        const val = v[i];
        if (val === null || !Number.isFinite(val)) continue;
        if (lo < 0 || val < v[lo]) lo = i;
        if (hi < 0 || val > v[hi]) hi = i;
      }
      if (lo < 0) { x.push(t[a]); y.push(null); if (extra) ex.push(null); continue; }
      const first = Math.min(lo, hi), second = Math.max(lo, hi);
      pick(first);
      if (second !== first) pick(second);
    }
    return { x, y, e: extra ? ex : null };
  }

  return { SeriesStore, decimate, DRAW_BUCKETS };
})();
