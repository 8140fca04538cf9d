"""First escapes of the 30 × 30 layer under each contact law, against the bench's laws.

    .venv/bin/python benchmarks/escape_laws.py                       # the bench's protocol, both laws
    .venv/bin/python benchmarks/escape_laws.py --protocol study60    # the study's 60 Hz, no preparation
    .venv/bin/python benchmarks/escape_laws.py --laws shared --gamma-f 4.2 --realizations 2
    .venv/bin/python benchmarks/escape_laws.py --laws shared --material restitution_cube=0.9
    .venv/bin/python benchmarks/escape_laws.py --table               # the summary of what is stored

The cheapest observable that tells contact laws apart is the time of the first and the sixth escape
(τ_1, τ_6: seconds of simulated time), not the melting time (minutes near the threshold). Each run is
the lattice (``--lattice``, 30) with the standard preset in the study's box (λ = 0.3 d), under a law:

- ``fixed``: each dashpot set for the flat configuration (Materials.shared_contacts False);
- ``shared``: the dashpots shared among the sub-contacts of one contact (shared_contacts True);

with any other twin.scene.Materials field set by ``--material NAME=VALUE``.

Protocols: ``bench`` prepares 5 s at Γ₀ = 1.68 and 125 Hz, then quenches to Γ_f at 78 Hz (the bench's
own); ``study60`` goes straight from the lattice to Γ_f at 60 Hz, ``direct78`` at 78 Hz (the bench's
frequency without its preparation). A run stops at its sixth escape (``stop_after_escapes``) or at
``--duration`` s after the quench (τ_6 then a lower bound).

**The runs are a stored sweep** per law and setting (``escape-<protocol>-<law>-<hash>``) in the
service's store (``SHAKELAB_DATA_DIR``), run on a Dask LocalCluster (``--workers``) by the sweep runner:
they checkpoint, a rerun resumes them, ``shakelab sweep --carry`` moves them to another machine, and the
dashboard's sweeps page shows them. The store's other escape tests count too: a calibration's first
stage (``shakelab calibrate --stages 1``), or any sweep of the study's box run with
``--stop-after-escapes 6``. **The runs file**, benchmarks/results/escape_laws.jsonl, one run per line,
keeps every run the script has seen in any store (each start adds the store's new ones), so that the
summary does not depend on one machine's store; its first lines are runs made before the escape test
was a sweep. ``--table`` adds a store's runs and prints the summary without running anything.

Summary: benchmarks/results/escape_laws.json, rows ``{gamma_f, f_hz, protocol, law, n_c, median_s,
bench_law_s, runs, censored, materials}``: the median over the runs of τ_{n_c}, where a run with fewer
than n_c escapes by its end counts as its end time, a lower bound (``censored`` true when such a bound
lies at or below the median, which is then itself a lower bound). The table printed sets each median
beside the bench's law; ``--figure`` draws them (docs/figures/escape_laws.html).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from server.commands.sweep import parse_materials  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "escape_laws.jsonl"
FIGURE = ROOT / "docs" / "figures" / "escape_laws.html"
LAWS = {"fixed": False, "shared": True}
PROTOCOLS = {"bench": {"gamma_0": 1.68, "f0_hz": 125.0, "f_hz": 78.0, "prep_s": 5.0},
             "study60": {"gamma_0": 1.68, "f0_hz": 60.0, "f_hz": 60.0, "prep_s": 0.0},
             "direct78": {"gamma_0": 1.68, "f0_hz": 78.0, "f_hz": 78.0, "prep_s": 0.0}}
N_ESCAPES = 6
BENCH_TAU_NC = {1: (1.4, 3.245, 1.35), 6: (1.8, 3.24, 1.6)}  # a (Γ_f − γ)^−ν, s (the study's bench)
SWEEP_PREFIX = "escape-"


def bench_tau_nc(k: int, gamma_f: float) -> float:
    a, gamma, nu = BENCH_TAU_NC[k]
    return a * (gamma_f - gamma) ** -nu if gamma_f > gamma else float("inf")


def sweep_spec(law: str, protocol: str, lattice: int, gammas: list[float], realizations: int,
               duration_s: float, materials: dict):
    """The stored sweep of one law and setting: its runs end at their sixth escape."""
    from server.sweep import SweepSpec

    p = PROTOCOLS[protocol]
    base = dict(gamma_f=tuple(gammas), realizations=realizations, lattice=lattice, duration_s=duration_s,
                f_hz=p["f_hz"], gamma0=p["gamma_0"], f0_hz=p["f0_hz"], prep_s=p["prep_s"],
                materials={"shared_contacts": LAWS[law], **materials}, stop_after_escapes=N_ESCAPES)
    ident = json.dumps(SweepSpec(**base).identity(), sort_keys=True).encode()
    return SweepSpec(**base, name=f"{SWEEP_PREFIX}{protocol}-{law}-{hashlib.sha1(ident).hexdigest()[:10]}")


def protocol_of(ident: dict) -> str:
    for name, p in PROTOCOLS.items():
        if (ident["f_hz"], ident["prep_s"]) == (p["f_hz"], p["prep_s"]) and \
                (not p["prep_s"] or (ident["gamma0"], ident["f0_hz"]) == (p["gamma_0"], p["f0_hz"])):
            return name
    return f"f{ident['f_hz']:g}-prep{ident['prep_s']:g}"


def is_escape_test(name: str, ident: dict) -> bool:
    """Whether a stored sweep is a first-escape test: this script's, or any other of the study's box whose
    runs end at their sixth escape (a calibration's first stage, a sweep run by hand with
    ``--stop-after-escapes 6``)."""
    return name.startswith(SWEEP_PREFIX) or (ident.get("stop_after_escapes", 0) >= N_ESCAPES
                                             and not ident.get("stop_when_melted") and "margin" not in ident)


def stored_rows(store) -> list[dict]:
    """The finished runs of every escape test in ``store`` (:func:`is_escape_test`), as rows of the runs
    file's shape; a row's key names its sweep, Γ_f and seed, the same in any store that holds the run."""
    from server.sweep import sweep_names, sweep_runs

    rows = []
    for name in sweep_names(store):
        for run, detail in sweep_runs(store, name):
            ident = detail["spec"]
            if run.status != "completed" or not is_escape_test(name, ident):
                continue
            materials = dict(ident.get("materials") or {})
            shared = bool(materials.pop("shared_contacts", False))
            escapes = sorted(e.t_s for e in store.read_events(run.id)
                             if e.kind == "cube_escaped" and e.t_s is not None)
            rows.append({"key": f"{name}:g{run.gamma_f:g}:s{run.seed}", "sweep": name, "run_id": run.id,
                         "law": "shared" if shared else "fixed", "shared_contacts": shared,
                         "materials": materials, "protocol": protocol_of(ident), "f_hz": ident["f_hz"],
                         "lattice": ident["lattice"], "gamma_f": round(run.gamma_f, 9), "seed": run.seed,
                         "duration_s": ident["duration_s"],
                         "tau_nc": {str(k): (escapes[k - 1] if len(escapes) >= k else None)
                                    for k in range(1, N_ESCAPES + 1)},
                         "t_end_s": float((run.progress or {}).get("t_s") or ident["duration_s"])})
    return rows


def run_sweeps(store, data_dir, specs, workers: int | None) -> None:
    from server.sweep import close_client, run_sweep, sweep_client

    client = sweep_client(None, workers)
    try:
        for spec in specs:
            out = run_sweep(store, spec, data_dir, client, progress=True)
            print(f"{spec.sweep_name}: {len(out.finished)} run(s) finished, {len(out.skipped)} already done, "
                  f"{out.wall_s:.0f} s", flush=True)
    finally:
        close_client(client)


def summary(rows: list[dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if "failed" not in r:
            others = json.dumps(r.get("materials", {}), sort_keys=True)
            groups.setdefault((r["protocol"], r["lattice"], r["gamma_f"], r["law"], others), []).append(r)
    out = []
    for (protocol, lattice, gamma_f, law, others), rs in sorted(groups.items()):
        for k in (1, 6):
            times = [(r["tau_nc"][str(k)], r["t_end_s"]) for r in rs]
            median = statistics.median(t if t is not None else end for t, end in times)
            censored = any(t is None and end <= median for t, end in times)
            out.append({"gamma_f": gamma_f, "f_hz": rs[0]["f_hz"], "protocol": protocol, "lattice": lattice,
                        "law": law, "n_c": k, "median_s": median, "bench_law_s": bench_tau_nc(k, gamma_f),
                        "runs": len(rs), "censored": censored,
                        "materials": {"shared_contacts": rs[0]["shared_contacts"], **json.loads(others)}})
    return out


def table(rows: list[dict]) -> str:
    lines = ["protocol  L   Γ_f   law     N_c  runs  median, s   bench, s  materials"]
    for s in rows:
        shown = ("≥ " if s["censored"] else "") + f"{s['median_s']:.2f}"
        others = ", ".join(f"{k} {v:g}" for k, v in s["materials"].items() if k != "shared_contacts")
        lines.append(f"{s['protocol']:9} {s['lattice']:<3} {s['gamma_f']:<5g} {s['law']:7} {s['n_c']:<4} "
                     f"{s['runs']:<5} {shown:>10}  {s['bench_law_s']:8.2f}  {others}")
    return "\n".join(lines)


def figure(rows: list[dict], path: Path) -> None:
    """τ_1 and τ_6 against Γ_f, each setting's medians (open markers: lower bounds) over the bench's laws."""
    import plotly.graph_objects as go

    fig = go.Figure()
    grid = [3.4 + 0.02 * i for i in range(46)]
    for k, dash in ((1, "solid"), (6, "dash")):
        fig.add_trace(go.Scatter(x=grid, y=[bench_tau_nc(k, g) for g in grid], mode="lines",
                                 line={"color": "black", "dash": dash}, name=f"bench τ_{k} law"))
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        others = ", ".join(f"{k} {v:g}" for k, v in r["materials"].items() if k != "shared_contacts")
        groups.setdefault((r["protocol"], r["law"], others, r["n_c"]), []).append(r)
    for (protocol, law, others, k), rs in sorted(groups.items()):
        rs.sort(key=lambda r: r["gamma_f"])
        fig.add_trace(go.Scatter(
            x=[r["gamma_f"] for r in rs], y=[r["median_s"] for r in rs], mode="markers+lines",
            marker={"symbol": ["triangle-up-open" if r["censored"] else "circle" for r in rs], "size": 9},
            name=f"τ_{k} {protocol} {law}{' · ' + others if others else ''}"))
    fig.update_layout(xaxis_title="Γ_f", yaxis_title="median time after the quench, s", yaxis_type="log",
                      title="First and sixth escapes against the bench's laws (▲: lower bound)", height=800,
                      legend={"orientation": "h", "yanchor": "top", "y": -0.15, "font": {"size": 10}})
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.write_html(path, include_plotlyjs="../../web/plotly.min.js")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--laws", nargs="+", choices=sorted(LAWS), default=sorted(LAWS))
    ap.add_argument("--protocol", choices=sorted(PROTOCOLS), default="bench")
    ap.add_argument("--gamma-f", nargs="+", type=float, default=[4.2, 3.9, 3.6])
    ap.add_argument("--realizations", type=int, default=5, help="runs per Γ_f (default 5, the bench's)")
    ap.add_argument("--lattice", type=int, default=30)
    ap.add_argument("--duration", type=float, default=6.0, help="s after the quench at most")
    ap.add_argument("--material", action="append", default=[], metavar="NAME=VALUE",
                    help="a twin.scene.Materials field for every run (repeatable)")
    ap.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")
    ap.add_argument("--runs", type=Path, default=RESULTS,
                    help="the runs file: every run seen so far, the store's new ones added to it (the "
                         "summary goes beside it, .json)")
    ap.add_argument("--table", action="store_true", help="print the table of what is stored and stop")
    ap.add_argument("--figure", type=Path, nargs="?", const=FIGURE,
                    help=f"draw the summary (default {FIGURE.relative_to(ROOT)})")
    args = ap.parse_args(argv)
    try:
        materials = parse_materials(args.material, exclude=("shared_contacts",))
    except ValueError as exc:
        ap.error(str(exc))
    from server.database import make_engine, migrate
    from server.settings import SettingsError, load_settings
    from server.store import Store
    from server.sweep import SweepError

    try:
        settings = load_settings()
        settings.check_writable()
        specs = [sweep_spec(law, args.protocol, args.lattice, args.gamma_f, args.realizations, args.duration,
                            materials) for law in args.laws]
    except (SettingsError, SweepError) as exc:
        ap.error(str(exc))
    engine = make_engine(settings.resolved_database_url)
    migrate(engine)
    store = Store(engine)
    store.start()
    try:
        if not args.table:
            run_sweeps(store, settings.data_dir, specs, args.workers)
        store.flush()
        rows = stored_rows(store)
    finally:
        store.close()
    earlier = [json.loads(line) for line in args.runs.read_text().splitlines()] if args.runs.exists() else []
    known = {r["key"] for r in earlier}
    new = [r for r in rows if r["key"] not in known]
    if new:  # the runs file keeps every run it has seen, so that a summary made in another store keeps them
        with args.runs.open("a") as f:
            f.writelines(json.dumps(r) + "\n" for r in new)
        print(f"{args.runs.name}: {len(new)} run(s) added from the store", flush=True)
    rows = summary(earlier + new)
    args.runs.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")
    print(table(rows))
    if args.figure:
        figure(rows, args.figure)
        print(f"figure: {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
