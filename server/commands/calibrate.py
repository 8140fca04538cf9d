"""``shakelab calibrate``: search the twin's material parameters against the bench, on Dask, stored and
resumable (server/calibrate.py; docs/calibrate.md).

    shakelab calibrate --name contacts --space space.toml --budget 40
    shakelab calibrate --name contacts --resume --budget 60        # continue it (to 60 trials in all)
    shakelab calibrate --name contacts --resume --budget 0 --save-as contacts-best   # only save the best
    shakelab calibrate --list
    shakelab calibrate --carry contacts --to carried/               # to continue it on another machine
    shakelab calibrate --name contacts --show > contacts.json       # the study and its trials (JSON), and
    shakelab calibrate --name contacts --space space.toml --budget 40 --import-trials contacts.json
                                                                    # a new copy going on from them
    shakelab calibrate --name contacts --resume --budget 41 --enqueue '{"restitution_wall": 0.9}'
                                                                    # try that setting next

A trial is a sweep per stage on a LocalCluster (``--workers``, default one per core) or an existing
scheduler (``--scheduler tcp://host:8786``); the study lives in ``SHAKELAB_DATABASE_URL``. Ctrl-C or
SIGTERM stops the running sweep (its runs checkpoint) and leaves the study resumable: ``--resume``
queues the stopped trial again and continues its sweeps from their checkpoints.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="search the twin's material parameters against the bench (Optuna "
                                         "study of sweeps on Dask, resumable)")
    p.add_argument("--name", help="the study's name (1 … 40 letters, digits, '-', '_', '.')")
    p.add_argument("--space", metavar="FILE", help="the search space: TOML or JSON of twin.scene.Materials "
                                                   "fields (docs/calibrate.md)")
    p.add_argument("--budget", type=int, help="trials the study should hold when this start ends (complete, "
                                              "pruned or failed; a resumed study counts its earlier ones)")
    p.add_argument("--stages", type=int, help="stages per trial, 1 … 3 (default 3): 1 first escapes at "
                                              "4.2, 3.9; 2 adds 3.6 and τ_6/τ_m; 3 τ_m at 3.45 … 4.2")
    p.add_argument("--lattice", type=int, help="cubes per side of every run (default 30, the bench's)")
    p.add_argument("--realizations", type=int, help="runs per Γ_f and stage (default 3)")
    p.add_argument("--duration-scale", type=float, metavar="X",
                   help="a stage's runs go X × the target's longest time they measure (default 3)")
    p.add_argument("--target", help="bench (the bench's laws, default) or store:SWEEP (that sweep's runs)")
    p.add_argument("--gamma0", type=float, help="Γ₀ of the preparation (default 1.68, the bench's)")
    p.add_argument("--f0-hz", type=float, help="frequency of the preparation, Hz (default 125, the bench's)")
    p.add_argument("--prep-s", type=float, help="preparation at Γ₀ before the quench, s (default 5, the "
                                                "bench's; 0: the runs start at Γ_f)")
    p.add_argument("--f-hz", type=float, help="shaking frequency after the quench, Hz (default 78, the "
                                              "bench's)")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--scheduler", help="an existing Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--resume", action="store_true", help="continue the stored study --name with its settings")
    p.add_argument("--save-as", metavar="NAME", help="save the best trial's materials as the named material "
                                                     "set NAME (sweep --material-set NAME runs it)")
    p.add_argument("--list", action="store_true", help="list the stored studies")
    p.add_argument("--show", action="store_true", help="print study --name and its trials as JSON")
    p.add_argument("--carry", metavar="NAME", help="copy the stopped study NAME's store and its trials' "
                                                   "checkpoints into a new data folder (--to), to resume it "
                                                   "there")
    p.add_argument("--to", metavar="DIR", help="with --carry: the data folder to create")
    p.add_argument("--import-trials", metavar="FILE",
                   help="first add the complete and pruned trials of FILE (what --show printed of a copy of "
                        "this study, with the same settings)")
    p.add_argument("--enqueue", metavar="JSON", action="append",
                   help="queue a trial of these parameters to run first, e.g. '{\"restitution_wall\": 0.9}' "
                        "(the sampler picks those not given; repeat for several)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


SETTINGS_FLAGS = ("space", "stages", "lattice", "realizations", "duration_scale", "target", "gamma0", "f0_hz",
                  "prep_s", "f_hz")


def run(args: argparse.Namespace) -> int:
    from server.calibrate import (
        CalibrationConfig,
        CalibrationControl,
        CalibrationError,
        SweepEvaluator,
        claim_process,
        enqueue_settings,
        import_trials,
        load_space,
        open_study,
        resolve_target,
        run_study,
        save_best,
        storage,
        study_config,
        study_names,
        study_summary,
        study_target,
        trial_row,
    )
    from server.database import make_engine, migrate
    from server.settings import SettingsError, load_settings
    from server.store import Store
    from server.sweep import SweepError, close_client, sweep_client

    def fail(message: str) -> int:
        print(f"shakelab calibrate: {message}", file=sys.stderr)
        return 2

    try:
        settings = load_settings()
        settings.check_writable()
    except SettingsError as exc:
        return fail(str(exc))
    url = settings.resolved_database_url
    engine = make_engine(url)
    migrate(engine)  # the store's tables first: Optuna's join them in the same database
    if args.list:
        st = storage(url)
        import optuna

        for name in study_names(st):
            s = study_summary(optuna.load_study(study_name=name, storage=st))
            counts = ", ".join(f"{k} {v}" for k, v in sorted(s["counts"].items())) or "no trials"
            best = s["best"]
            b = f"; best {best['value']:.4g} (trial {best['number']})" if best else ""
            print(f"{name}: {counts}{b}")
        return 0
    if args.carry or args.to:
        return _carry(engine, url, settings.data_dir, args, fail)
    if args.show:
        if not args.name:
            return fail("--show: give --name NAME")
        try:
            study = open_study(storage(url), args.name)
        except CalibrationError as exc:
            return fail(str(exc))
        trials = [trial_row(t) for t in study.get_trials(deepcopy=False)]
        print(json.dumps({**study_summary(study), "trials": trials}, indent=1, default=str))
        return 0
    if not args.name:
        return fail("give --name NAME (a new study with --space and --budget, or --resume), or --list")
    if args.budget is None:
        return fail("give --budget N: the trials the study should hold when this start ends")
    if args.workers is not None and args.scheduler:
        return fail("give --workers (a LocalCluster) or --scheduler (an existing cluster), not both")
    store = Store(engine)
    store.start()
    client = claim = None
    try:
        try:
            st = storage(url)
            if args.resume:
                given = [f"--{f.replace('_', '-')}" for f in SETTINGS_FLAGS if getattr(args, f) is not None]
                if given:
                    return fail(f"--resume: the study keeps the settings it was created with; drop "
                                f"{', '.join(given)}")
                study = open_study(st, args.name)
                config, target = study_config(study), study_target(study)
            else:
                if not args.space:
                    return fail(f"--space FILE: a new study needs its search space (or resume the study "
                                f"with: shakelab calibrate --name {args.name} --resume --budget N)")
                space = load_space(args.space)
                config = CalibrationConfig(
                    space=space.to_dict(), **{k: v for k, v in (
                        ("stages", args.stages), ("lattice", args.lattice),
                        ("realizations", args.realizations), ("duration_scale", args.duration_scale),
                        ("target", args.target), ("gamma0", args.gamma0), ("f0_hz", args.f0_hz),
                        ("prep_s", args.prep_s), ("f_hz", args.f_hz)) if v is not None})
                target = resolve_target(store, config.target)
                open_study(st, args.name, config, target)  # refused when the name exists
                study = open_study(st, args.name)
            if args.import_trials:
                try:
                    shown = json.loads(Path(args.import_trials).read_text(encoding="utf-8"))
                except (OSError, ValueError) as exc:
                    return fail(f"--import-trials {args.import_trials}: cannot be read as --show's JSON "
                                f"({exc})")
                added = import_trials(study, shown)
                print(f"shakelab calibrate: {args.name}: imported {added} trial(s) from {args.import_trials}",
                      flush=True)
            for text in args.enqueue or []:
                try:
                    wanted = json.loads(text)
                except ValueError as exc:
                    return fail(f"--enqueue {text}: not JSON ({exc}); give an object such as "
                                '\'{"restitution_wall": 0.9}\'')
                queued = enqueue_settings(study, wanted)
                print(f"shakelab calibrate: {args.name}: queued {json.dumps(queued)}", flush=True)
            if args.budget == 0:  # nothing to run: --save-as alone, say
                return _save(study, engine, args, save_best, CalibrationError)
            if args.budget < 0:
                return fail(f"--budget {args.budget}: allowed 0 … 10000 trials")
            client = sweep_client(args.scheduler, args.workers)
        except (CalibrationError, SweepError, ValueError) as exc:
            return fail(str(exc))
        claim = claim_process(settings.data_dir, args.name)  # so that the service's stop finds this process
        control = CalibrationControl()
        evaluator = SweepEvaluator(store, settings.data_dir, client, config, target, control=control,
                                   progress=not args.no_progress)

        def on_term(_signo, _frame):
            signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: the stop waits for the checkpoints
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, on_term)
        print(f"shakelab calibrate: {args.name}: {config.stages} stage(s), lattice {config.lattice}, "
              f"{config.realizations} realization(s), target {config.target}, budget {args.budget}",
              flush=True)
        try:
            out = run_study(study, evaluator, args.budget, control=control, progress=not args.no_progress)
        except KeyboardInterrupt:
            print(f"shakelab calibrate: stopped; resume with: shakelab calibrate --name {args.name} --resume "
                  f"--budget {args.budget}", file=sys.stderr)
            return 130
        except CalibrationError as exc:
            return fail(str(exc))
        best = out.best
        b = (f"best loss {best['value']:.4g} (trial {best['number']}: "
             + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                         for k, v in best["params"].items()) + ")") if best else "no completed trial"
        print(f"shakelab calibrate: {args.name}: {out.done}/{out.budget} trials, {b}, {out.wall_s:.1f} s",
              flush=True)
        return _save(study, engine, args, save_best, CalibrationError)
    finally:
        if client is not None:
            close_client(client)
        if claim is not None:
            import os

            os.close(claim)
        store.close()


def _carry(engine, url, data_dir, args, fail) -> int:
    from server.calibrate import CalibrationError, carry_study
    from server.store import Store

    if not (args.carry and args.to):
        return fail("--carry NAME and --to DIR go together")
    store = Store(engine)
    store.start()
    try:
        done = carry_study(store, url, data_dir, args.carry, args.to)
    except CalibrationError as exc:
        return fail(str(exc))
    finally:
        store.close()
    print(f"shakelab calibrate: carried {args.carry}: the store and {len(done['checkpoints'])} checkpoints "
          f"({done['bytes'] / 1e6:.1f} MB) in {args.to}; go on there with: SHAKELAB_DATA_DIR=<a copy of "
          f"{args.to}> shakelab calibrate --name {args.carry} --resume --budget N", flush=True)
    return 0


def _save(study, engine, args, save_best, error) -> int:
    if not args.save_as:
        return 0
    try:
        saved = save_best(study, engine, args.save_as)
    except error as exc:
        print(f"shakelab calibrate: --save-as {args.save_as}: {exc}", file=sys.stderr)
        return 2
    print(f"shakelab calibrate: saved trial {saved['origin']['trial']}'s materials as material set "
          f"{saved['name']!r}", flush=True)
    return 0
