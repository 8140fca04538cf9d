"""How fast the live run page draws a long run: time to first render with 10³ … 10⁵ points per series.

A completed twin run with N samples in each of ``gamma``, ``phi_s`` and ``n_c`` (plus escape events and
g(r) snapshots) is written into a fresh SQLite store through the service's own :class:`Store`; the real
service (``shakelab serve``) then serves it and headless Chromium opens ``/web/run.html?id=…``.

Measured per page load (Chromium's clock, ms from navigation start):

- ``first_render_ms``: every plot drawn with all data read so far (``document.body.dataset.firstRenderMs``,
  set by web/run.js after the REST reads and Plotly's draws);
- ``zoom_ms``: a zoom of the Γ(t) axis (``Plotly.relayout``) until Φ_s(t) and N_c(t) have followed
  and every time plot has been redrawn with the samples picked for the new window;
- ``append_ms``: 1000 new Γ samples appended and redrawn, as a live batch would be.

Medians over ``--repeats`` loads are printed and saved to benchmarks/results/web_first_render.json. The
numbers are this machine's (2 shared cores, software rendering: ``--disable-gpu``); a lab PC with a GPU
draws faster. Usage::

    .venv/bin/python benchmarks/web_first_render.py            # N = 1e3, 1e4, 1e5; 5 loads each
    .venv/bin/python benchmarks/web_first_render.py --points 100000 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "web_first_render.json"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def seed_run(url: str, n: int) -> int:
    """A completed twin run with ``n`` samples per series; returns its id."""
    from drivers.protocol import QuenchProtocol
    from server.database import make_engine, migrate, utcnow
    from server.store import Store

    engine = make_engine(url)
    migrate(engine)
    store = Store(engine)
    store.start()
    duration = 100.0
    protocol = QuenchProtocol.quench(1.68, 3.4, 125.0, 60.0, 0.0, duration)
    (run,) = store.create_runs([{
        "kind": "twin", "role": "twin", "status": "running", "gamma0": 1.68, "gamma_f": 3.4,
        "f0_hz": 125.0, "f_hz": 60.0, "prep_s": 0.0, "duration": duration, "lattice": 30,
        "model": "spherocube", "preset": "standard", "seed": 0, "protocol": protocol.to_dict(),
        "started_at": utcnow()}])
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, duration, n)
    # shapes like a melting run's: Γ noisy about Γ_f, Φ_s decaying JMAK-like after t0, N_c stepping up
    gamma = 3.4 + 0.05 * rng.standard_normal(n)
    phi = np.where(t < 40, 1.0, np.exp(-0.08 * (t - 40))) + 0.01 * rng.standard_normal(n)
    n_c = np.floor(np.clip(t - 30, 0, None) ** 1.3)
    chunk = 5000  # the size of a writer batch of a long live run
    for i in range(0, n, chunk):
        sl = slice(i, i + chunk)
        store.append_samples(run.id, "gamma", t[sl], gamma[sl], np.full(t[sl].size, 0.02))
        store.append_samples(run.id, "phi_s", t[sl], phi[sl])
        store.append_samples(run.id, "n_c", t[sl], n_c[sl])
    for k, te in enumerate(np.linspace(30, 90, 40)):
        store.add_event(run.id, float(te), "cube_escaped", {"cube": k}, "twin")
    r = np.linspace(0.5e-3, 25e-3, 250)
    for te in np.linspace(0, duration, 50):
        g = 1 + np.exp(-r / 8e-3) * np.cos(2 * np.pi * r / 5e-3) * max(0.1, 1 - te / duration)
        store.add_rdf(run.id, float(te), r, g)
    store.flush()
    store.set_run(run.id, status="completed", ended_at=utcnow(), tau_m_s=75.0, tau_m_censored=False,
                  progress={"t_s": duration, "t_end_s": duration, "rtf": 1.0, "eta_s": 0.0})
    store.close()
    return run.id


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure(base: str, run_id: int, repeats: int, shots: Path | None = None) -> list[dict]:
    from playwright.sync_api import sync_playwright

    out = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=CHROMIUM_ARGS)
        for _ in range(repeats):
            ctx = browser.new_context(viewport={"width": 1400, "height": 1000})
            page = ctx.new_page()
            page.goto(f"{base}/web/run.html?id={run_id}")
            page.wait_for_function("document.body.dataset.firstRenderMs !== undefined", timeout=120_000)
            first = float(page.evaluate("document.body.dataset.firstRenderMs"))
            # the scripts (plotly.js is 4.8 MB) are parsed by DOMContentLoaded: the part no data size changes
            dom_ready = page.evaluate(
                "performance.getEntriesByType('navigation')[0].domContentLoadedEventEnd")
            points = int(page.get_attribute('[data-plot="gamma"]', "data-points"))
            drawn = int(page.get_attribute('[data-plot="gamma"]', "data-drawn"))
            # the zoom as the page does it: Γ(t) zoomed, Φ_s(t) and N_c(t) follow; timed until all are drawn
            zoom = page.evaluate("""async () => {
                const divs = ['gamma', 'phi_s', 'n_c'].map(
                    (n) => document.querySelector(`[data-plot="${n}"]`));
                const t0 = performance.now();
                await Plotly.relayout(divs[0], {'xaxis.range': [20, 60]});
                await new Promise((ok) => {
                    const wait = () => divs.every((d) => d.layout.xaxis.range[0] === 20)
                        && window.shakelabAxes.pending === 0 ? ok() : setTimeout(wait, 1);
                    wait(); });
                return performance.now() - t0; }""")
            append = page.evaluate("""async () => {
                const v = window.shakelabViews[0], s = v.series.gamma;
                const t = [], y = [];
                for (let i = 1; i <= 1000; i++) { t.push(s.lastT + i * 1e-3); y.push(3.4); }
                const t0 = performance.now();
                s.add(t, y, null);
                v.dirty.add('gamma');
                await v.redraw();
                return performance.now() - t0; }""")
            if shots is not None:
                page.screenshot(path=str(shots), full_page=True)
            out.append({"first_render_ms": first, "dom_ready_ms": dom_ready, "zoom_ms": zoom,
                        "append_ms": append, "points": points, "drawn_points": drawn})
            ctx.close()
        browser.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    results = []
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/shakelab.db"
        ids = {n: seed_run(url, n) for n in args.points}
        port = free_port()
        env = dict(os.environ, SHAKELAB_DATA_DIR=tmp, SHAKELAB_DATABASE_URL=url, SHAKELAB_TOKEN="bench",
                   SHAKELAB_PORT=str(port), SHAKELAB_HOST="127.0.0.1")
        log = open(Path(tmp) / "service.log", "w+")
        proc = subprocess.Popen([sys.executable, "-m", "server.cli", "serve"], cwd=ROOT, env=env,
                                stdout=log, stderr=subprocess.STDOUT)
        base = f"http://127.0.0.1:{port}"
        try:
            deadline = time.monotonic() + 60
            while True:
                try:
                    if httpx.get(f"{base}/api/health", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline or proc.poll() is not None:
                    log.seek(0)
                    raise SystemExit(f"the service did not come up:\n{log.read()[-3000:]}")
                time.sleep(0.2)
            measure(base, ids[args.points[0]], 1)  # warm-up: Chromium's caches and the service's first reads
            for n in args.points:
                shot = ROOT / "test-artifacts" / f"run-page-{n}-points.png"
                shot.parent.mkdir(exist_ok=True)
                loads = measure(base, ids[n], args.repeats, shot)
                shown = loads[0]["points"]
                assert all(x["points"] == n for x in loads), f"the page showed {shown} of {n} points"
                row = {"points_per_series": n, "series": 3, "repeats": args.repeats,
                       **{f"median_{k}": statistics.median(x[k] for x in loads)
                          for k in ("first_render_ms", "dom_ready_ms", "zoom_ms", "append_ms")},
                       "loads": loads}
                results.append(row)
                print(f"N = {n:>7} per series: first render {row['median_first_render_ms']:7.0f} ms "
                      f"(scripts parsed at {row['median_dom_ready_ms']:5.0f} ms), "
                      f"zoom {row['median_zoom_ms']:6.0f} ms, "
                      f"append 1000 + redraw {row['median_append_ms']:6.0f} ms (medians of {args.repeats})")
        finally:
            proc.terminate()
            proc.wait(timeout=15)
            log.close()
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({
        "what": "run page time to first render, zoom and live append (Chromium, headless, --disable-gpu)",
        "command": "python benchmarks/web_first_render.py " + " ".join(sys.argv[1:]),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    # the machine is shared: its load says how far these medians are from an idle one
                    "load_average_1min_before": load_before, "load_average_1min_after": os.getloadavg()[0]},
        "results": results}, indent=2))
    print(f"load average (1 min) {load_before:.1f} before, {os.getloadavg()[0]:.1f} after, "
          f"on {os.cpu_count()} CPUs")
    print(f"saved {RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
