"""``shakelab sweep``: twin quenches over a grid of Γ_f, run on Dask, stored in the service's database.

    shakelab sweep --gamma-f 3.3:4.5:0.15 --realizations 5 --lattice 16 --preset standard --duration 220
    shakelab sweep --resume sweep-1a2b3c4d5e          # continue a stopped sweep
    shakelab sweep --resume sweep-1a2b3c4d5e --runs 3,4   # only these runs (--list shows the ids)
    shakelab sweep --list
    shakelab sweep --carry sweep-1a2b3c4d5e --to carried/   # to continue it on another machine
    shakelab sweep --import sweep-1a2b3c4d5e --from carried/   # and to gather its runs back

By default a LocalCluster with one worker process per core (one thread each) runs the tasks;
``--scheduler tcp://host:8786`` uses an existing cluster instead (its workers need this repository
installed and the data directory on a shared file system). Runs go to ``SHAKELAB_DATABASE_URL`` (the
service's store). Started again with the same parameters — or with ``--resume NAME`` — a sweep skips
completed runs and resumes checkpointed ones. SIGTERM stops it: running tasks checkpoint and their
runs become ``interrupted``, to be resumed next time. Ctrl-C in a terminal also reaches the
LocalCluster's workers, which die without a last checkpoint: their runs resume from the periodic one
(at most 1 s of simulated time earlier). ``--carry NAME --to DIR`` copies a stopped sweep's store
and checkpoints (no frame files, a few MB) into a new data folder; with ``SHAKELAB_DATA_DIR`` set to
(a copy of) that folder, ``--resume NAME`` continues it there; ``--import NAME --from DIR`` gathers
such a folder's runs of the sweep back into this store (server/sweep_import.py).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections import Counter

from server.schemas import MARGIN_DEFAULT


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="run twin quenches over a Γ_f grid on Dask (resumable)")
    p.add_argument("--gamma-f", help="Γ_f grid: start:stop:step (stop included) or a list a,b,c")
    p.add_argument("--realizations", type=int, default=5, help="runs per Γ_f (default 5)")
    p.add_argument("--lattice", type=int, default=16, help="cubes per side (default 16)")
    p.add_argument("--model", default="spherocube", help="spherocube (default) or wireframe")
    p.add_argument("--preset", default="standard", help="the twin's accuracy preset (default standard)")
    p.add_argument("--duration", type=float, default=220.0,
                   help="simulated time after the quench, s (default 220, the study's t_max)")
    p.add_argument("--f-hz", "--f", dest="f_hz", type=float, default=60.0,
                   help="shaking frequency, Hz (default 60, the study's)")
    p.add_argument("--prep-s", "--prep", dest="prep_s", type=float, default=0.0,
                   help="preparation at Γ₀ before the quench, s (default 0: start at Γ_f, as the study)")
    p.add_argument("--gamma0", type=float, default=1.68, help="preparation Γ₀ (default 1.68)")
    p.add_argument("--f0-hz", "--f0", dest="f0_hz", type=float, default=125.0,
                   help="preparation frequency, Hz (default 125)")
    p.add_argument("--seed", type=int, default=0, help="base seed of the realizations (default 0)")
    p.add_argument("--material", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a twin.scene.Materials field, e.g. friction_cube=0.235 (repeatable)")
    p.add_argument("--material-set", metavar="NAME",
                   help="start from the named material set NAME (shakelab calibrate --save-as); --material "
                        "items override its fields")
    p.add_argument("--stop-when-melted", action="store_true",
                   help="end each run once its τ_m is confirmed (Φ_s ≤ 0.2 held 2 s) instead of running the "
                        "whole --duration (default: the whole duration, as the study)")
    p.add_argument("--after-melted", type=float, default=0.0, metavar="S",
                   help="with --stop-when-melted: go on S s after τ_m's confirmation, to see the liquid "
                        "settle (default 0)")
    p.add_argument("--stop-after-escapes", type=int, default=0, metavar="K",
                   help="end each run at its K-th escape (default 0: never), when only the first escapes "
                        "τ_1 … τ_K are wanted")
    p.add_argument("--margin", type=float, default=MARGIN_DEFAULT, metavar="LAMBDA",
                   help=f"λ / d, the box's slack: the box is N d + λ wide (default {MARGIN_DEFAULT:g}, the "
                        "study's, 98 %% of the floor filled at N = 30; 0.16 fills 98 %% at N = 16)")
    p.add_argument("--name", help="the sweep's name (default: derived from its parameters)")
    p.add_argument("--resume", metavar="NAME", help="continue the stored sweep NAME with its parameters")
    p.add_argument("--list", action="store_true", help="list the stored sweeps and their runs' states")
    p.add_argument("--carry", metavar="NAME", help="copy the stopped sweep NAME's store and checkpoints, "
                                                     "without frame files, into the new data folder --to")
    p.add_argument("--to", metavar="DIR", help="with --carry: the data folder to create")
    p.add_argument("--import", dest="import_name", metavar="NAME",
                   help="copy sweep NAME's runs from the data folder --from into this store (its finished "
                        "runs, and the checkpoints of those not done)")
    p.add_argument("--from", dest="from_dir", metavar="DIR", help="with --import: the data folder to read")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--scheduler", help="an existing Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--retry-failed", action="store_true", help="rerun failed runs too")
    p.add_argument("--runs", metavar="ID,ID", type=parse_run_ids,
                   help="run only these run ids of the sweep (see --list); the others are left as they "
                        "are, e.g. to another store that continues them")
    p.add_argument("--plan-only", action="store_true", help="create the sweep's runs and exit")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def parse_run_ids(text: str) -> tuple[int, ...]:
    """``--runs 3,4`` as run ids."""
    try:
        ids = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give run ids separated by commas, e.g. 3,4") from None
    if any(i < 1 for i in ids):
        raise argparse.ArgumentTypeError(f"{text!r}: run ids are positive integers")
    return ids


def parse_materials(items: list[str], exclude: tuple[str, ...] = ()) -> dict:
    """``--material FIELD=VALUE`` items as the twin.scene.Materials overrides they name; a FIELD that is
    not a Materials field, or is one of ``exclude``, is refused with the allowed ones."""
    from twin.scene import Materials  # lazy: the command line starts without the twin

    allowed = sorted(set(Materials.__dataclass_fields__) - set(exclude))
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--material {item!r}: write FIELD=VALUE, e.g. friction_cube=0.235")
        if key.strip() not in allowed:
            raise ValueError(f"--material {item!r}: {key.strip()!r} is not a twin.scene.Materials field "
                             f"that can be set here; allowed: {', '.join(allowed)}")
        try:
            out[key.strip()] = json.loads(value)
        except ValueError:
            raise ValueError(f"--material {item!r}: VALUE must be a number, or true/false") from None
    return out


def cli_materials(engine, set_name: str | None, items: list[str]) -> dict:
    """The named material set (if any) with the ``--material`` overrides on top
    (server.sweep.resolve_materials, as a run or sweep request's); ValueError names the flag."""
    from server.sweep import SweepError, resolve_materials

    try:
        return resolve_materials(engine, parse_materials(items), set_name or None)
    except SweepError as exc:
        text = str(exc)
        for field, flag in (("material_set: ", "--material-set: "), ("materials: ", "--material: ")):
            if text.startswith(field):
                text = flag + text.removeprefix(field)
        raise ValueError(text) from None


def run(args: argparse.Namespace) -> int:
    from server.database import make_engine, migrate
    from server.settings import SettingsError, load_settings
    from server.store import Store
    from server.sweep import (
        SKIPPED_STATUSES,
        SweepControl,
        SweepError,
        SweepSpec,
        check_run_ids,
        close_client,
        parse_gamma_f,
        plan_sweep,
        run_holders,
        run_sweep,
        stored_spec,
        sweep_client,
        sweep_names,
        sweep_summary,
    )

    try:
        settings = load_settings()
        settings.check_writable()
    except SettingsError as exc:
        print(f"shakelab: {exc}", file=sys.stderr)
        return 2
    engine = make_engine(settings.resolved_database_url)
    migrate(engine)
    store = Store(engine)
    store.start()
    try:
        if args.list:
            for name in sweep_names(store):
                s = sweep_summary(store, name)
                pending = [r["run_id"] for r in s["runs"] if r["status"] not in SKIPPED_STATUSES]
                holders = run_holders(settings.data_dir, name, pending)
                counts = ", ".join(f"{k} {v}" for k, v in sorted(s["counts"].items()))
                print(f"{name}: lattice {s['spec']['lattice']}, duration {s['spec']['duration_s']} s, "
                      f"preset {s['spec']['preset']}; {counts}")
                for r in s["runs"]:
                    reached = (r["progress"] or {}).get("t_s")
                    at = f" at {reached:.2f} s" if reached is not None and r["status"] != "completed" else ""
                    if "phi_s" in r["last"]:  # how near the run is to melting
                        at += f", Φ_s {r['last']['phi_s'][1]:.3f}"
                    if "n_c" in r["last"]:
                        at += f", N_c {r['last']['n_c'][1]:.0f}"
                    prog = r["progress"] or {}
                    if r["status"] == "running" and prog.get("eta_s") is not None and prog.get("rtf"):
                        at += (f", {prog['rtf']:.3g} × real time, {_duration_text(prog['eta_s'])} "
                               f"to {prog['t_end_s']:g} s")
                    if r["run_id"] in holders:  # the process to SIGTERM to stop it
                        at += f", held by process {holders[r['run_id']] or '? (an older shakelab)'}"
                    print(f"  run {r['run_id']}: Γ_f {r['gamma_f']:g}, realization {r['realization']}, "
                          f"seed {r['seed']}, {r['status']}{at}")
            return 0
        if args.carry or args.to:
            return _carry(store, args, settings.data_dir)
        if args.import_name or args.from_dir:
            return _import(store, args, settings.data_dir)
        grow = not args.resume  # a resume continues the runs stored, it plans none
        try:
            if args.resume:
                spec = stored_spec(store, args.resume)
            elif args.gamma_f:
                spec = SweepSpec(gamma_f=parse_gamma_f(args.gamma_f), realizations=args.realizations,
                                 lattice=args.lattice, model=args.model, preset=args.preset,
                                 duration_s=args.duration, f_hz=args.f_hz, gamma0=args.gamma0,
                                 f0_hz=args.f0_hz, prep_s=args.prep_s, seed=args.seed,
                                 materials=cli_materials(engine, args.material_set, args.material),
                                 stop_when_melted=args.stop_when_melted,
                                 after_melted_s=args.after_melted,
                                 stop_after_escapes=args.stop_after_escapes, margin=args.margin,
                                 name=args.name)
            else:
                print("shakelab sweep: give --gamma-f (a new or grown sweep), --resume NAME or --list",
                      file=sys.stderr)
                return 2
            planned = plan_sweep(store, spec, grow=grow)
            if args.plan_only:
                print(json.dumps({"name": spec.sweep_name, "run_ids": [r.run_id for r in planned]}))
                return 0
            if args.runs is not None:  # run_sweep checks them too, but only once the cluster is up
                check_run_ids(spec.sweep_name, planned, args.runs)
            client = sweep_client(args.scheduler, args.workers)
        except (SweepError, ValueError) as exc:
            print(f"shakelab sweep: {exc}", file=sys.stderr)
            return 2
        control = SweepControl()

        def on_term(_signo, _frame):
            # once: a second SIGTERM (``timeout`` passing on the one pkill also sent it, say) would cut
            # short the stop's wait for the tasks' last checkpoints and leave their runs "running"
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, on_term)
        n_done = 0
        try:
            print(f"shakelab sweep: {spec.sweep_name}: {_shape(spec, planned)}, lattice {spec.lattice}, "
                  f"{spec.duration_s:g} s, preset {spec.preset}", flush=True)
            outcome = run_sweep(store, spec, settings.data_dir, client, progress=not args.no_progress,
                                control=control, retry_failed=args.retry_failed, only=args.runs,
                                grow=grow)
            n_done = sum(1 for s in outcome.finished.values() if s == "completed")
            print(f"shakelab sweep: {outcome.name}: {outcome.planned} runs, {len(outcome.skipped)} already "
                  f"done, {len(outcome.resumed)} resumed from checkpoints, {n_done} completed now, "
                  f"{sum(1 for s in outcome.finished.values() if s == 'failed')} failed, "
                  + (f"{len(outcome.left)} left out (--runs), " if outcome.left else "")
                  + f"{outcome.wall_s:.1f} s", flush=True)
        except KeyboardInterrupt:
            runs = f" --runs {','.join(map(str, args.runs))}" if args.runs else ""
            print(f"shakelab sweep: stopped; resume with: shakelab sweep --resume {spec.sweep_name}{runs}",
                  file=sys.stderr)
            return 130
        finally:
            close_client(client)
        return 0
    finally:
        store.close()


def _duration_text(seconds: float) -> str:
    """Wall time left, as a person reads it: "≈ 3 min", "≈ 4.5 h"."""
    if seconds < 90:
        return f"≈ {seconds:.0f} s"
    if seconds < 5400:
        return f"≈ {seconds / 60:.0f} min"
    return f"≈ {seconds / 3600:.1f} h"


def _shape(spec, planned) -> str:
    """The runs a sweep holds: a grid when every Γ_f has the spec's realizations, a count otherwise
    (a grown sweep's stored spec takes the most realizations of any Γ_f)."""
    per_gamma = Counter(p.gamma_f for p in planned)
    if set(per_gamma.values()) == {spec.realizations}:
        return f"{len(per_gamma)} Γ_f × {spec.realizations} realizations"
    return f"{len(planned)} runs over {len(per_gamma)} Γ_f"


def _carry(store, args, data_dir) -> int:
    from server.sweep import SweepError, carry_sweep

    if not (args.carry and args.to):
        print("shakelab sweep: --carry NAME and --to DIR go together", file=sys.stderr)
        return 2
    try:
        done = carry_sweep(store, args.carry, data_dir, args.to)
    except SweepError as exc:
        print(f"shakelab sweep: {exc}", file=sys.stderr)
        return 2
    print(f"shakelab sweep: carried {args.carry}: the store and {len(done['checkpoints'])} checkpoints "
          f"({done['bytes'] / 1e6:.1f} MB) in {args.to}; continue with: "
          f"SHAKELAB_DATA_DIR=<a copy of {args.to}> shakelab sweep --resume {args.carry}")
    return 0


def _import(store, args, data_dir) -> int:
    from server.sweep import SweepError
    from server.sweep_import import import_sweep

    if not (args.import_name and args.from_dir):
        print("shakelab sweep: --import NAME and --from DIR go together", file=sys.stderr)
        return 2
    try:
        done = import_sweep(store, data_dir, args.from_dir, args.import_name)
    except SweepError as exc:
        print(f"shakelab sweep: {exc}", file=sys.stderr)
        return 2
    for item in done:
        what = (f"imported as run {item.run_id}, {item.status}" if item.imported
                else f"left: {item.why}")
        print(f"  run {item.source_id} there: Γ_f {item.gamma_f:g}, realization {item.realization}: {what}")
    print(f"shakelab sweep: {args.import_name}: {sum(i.imported for i in done)} of {len(done)} runs imported "
          f"from {args.from_dir}")
    return 0
