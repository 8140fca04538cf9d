"""``shakelab reference``: the reference twin runs shipped with the package (twin/reference_runs.sqlite,
:mod:`twin.reference`) — list their pools and settings, fit a pool, write a pool's report, import them
into the service's store.

    shakelab reference list [--runs POOL]
    shakelab reference fit POOL [POOL …] [--later S] [--bootstrap N] [--shift] [--common]
    shakelab reference report POOL [--out FILE] [--figure PNG] [--bootstrap N]
    shakelab reference import [--pool POOL]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reference", help="the reference twin runs: list, fit, report, import into the store",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path,
                   help="another file of the dataset's schema (default: the one shipped with the package)")
    verbs = p.add_subparsers(dest="verb", metavar="VERB")

    v = verbs.add_parser("list", help="the pools and settings, or one pool's runs (--runs POOL)")
    v.add_argument("--runs", metavar="POOL", help="list this pool's runs, one a line")
    v.set_defaults(func=run_list)

    v = verbs.add_parser("fit", help="fit τ_m(Γ_f) of pools, with the bench's Γ_c, ν and Γ_c, A held")
    v.add_argument("pools", nargs="+", metavar="POOL")
    v.add_argument("--later", type=float, default=0.0, metavar="S",
                   help="add S s to every τ_m and bound first (the bench timing melting later)")
    v.add_argument("--bootstrap", type=int, default=None, metavar="N",
                   help="bootstrap sets for the held tests' p (default 199; 0: χ² only)")
    v.add_argument("--shift", action="store_true",
                   help="also fit the threshold shift of the second pool from the first, ν shared (further "
                        "pools: helpers)")
    v.add_argument("--common", action="store_true", help="also fit one Γ_c over the pools, each its own A")
    v.set_defaults(func=run_fit)

    v = verbs.add_parser("report", help="a pool's report in Markdown (fit, τ_m against the bench, runs)")
    v.add_argument("pool", metavar="POOL")
    v.add_argument("--out", type=Path, help="write it here (default: standard output)")
    v.add_argument("--figure", type=Path, metavar="PNG", help="also draw τ_m(Γ_f) and its fit (matplotlib)")
    v.add_argument("--bootstrap", type=int, default=None, metavar="N", help="as for fit")
    v.set_defaults(func=run_report)

    v = verbs.add_parser("import", help="copy the runs into the service's store (again: only those it lacks)")
    v.add_argument("--pool", help="only this pool's runs (default: every started run)")
    v.set_defaults(func=run_import)

    p.set_defaults(func=lambda args: _usage(p))


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _bootstrap(n: int | None) -> int:
    from twin.reference import N_BOOTSTRAP

    if n is None:
        return N_BOOTSTRAP
    if not 0 <= n <= 10_000:
        raise ValueError(f"--bootstrap {n}: allowed 0 to 10000")
    return n


def _fail(msg: str) -> int:
    print(f"shakelab reference: {msg}", file=sys.stderr)
    return 2


def _load(args, pool: str):
    from twin import reference

    try:
        return reference.load(pool, path=args.dataset)
    except KeyError as exc:
        raise LookupError(exc.args[0]) from None


def run_list(args: argparse.Namespace) -> int:
    from twin import reference

    try:
        if args.runs:
            print(reference.RUN_HEADER)
            print("\n".join(reference.run_rows(_load(args, args.runs))))
            return 0
        runs = reference.load(path=args.dataset)
        pools = reference.pools(args.dataset)
    except (LookupError, FileNotFoundError) as exc:
        return _fail(str(exc))
    print(f"{len(runs)} runs in {len({r.setting.key for r in runs})} settings ({reference.DATASET.name}"
          f"{'' if args.dataset is None else f': {args.dataset}'})\n")
    print("| pool | runs | melted | Γ_f | setting |\n|---|---|---|---|---|")
    for name in pools:
        members = _load(args, name)
        grid = ", ".join(f"{g:g}" for g in sorted({r.gamma_f for r in members}))
        print(f"| {name} | {len(members)} | {sum(r.melted for r in members)} | {grid} | "
              f"{'; '.join(sorted({r.setting.label for r in members}))} |")
    print("\n| setting | runs | counted | melted | Γ_f | sweeps |\n|---|---|---|---|---|---|")
    by_setting: dict[str, list] = {}
    for r in runs:
        by_setting.setdefault(r.setting.key, []).append(r)
    for key, members in sorted(by_setting.items(), key=lambda kv: kv[1][0].setting.label):
        grid = ", ".join(f"{g:g}" for g in sorted({r.gamma_f for r in members}))
        sweeps = ", ".join(sorted({r.sweep for r in members}))
        print(f"| {key} {members[0].setting.label} | {len(members)} | {sum(r.counted for r in members)} | "
              f"{sum(r.melted for r in members)} | {grid} | {sweeps} |")
    return 0


def run_fit(args: argparse.Namespace) -> int:
    from twin import reference

    try:
        n_boot = _bootstrap(args.bootstrap)
        groups = {name: _load(args, name) for name in args.pools}
        print(reference.FIT_HEADER)
        for name, runs in groups.items():
            print(reference.fit_row(name, runs, later_s=args.later, n_bootstrap=n_boot))
        if args.shift:
            print()
            print("\n".join(reference.threshold_shift_lines(groups)))
        if args.common:
            print()
            print("\n".join(reference.common_threshold_lines(groups)))
    except (LookupError, ValueError, FileNotFoundError) as exc:
        return _fail(str(exc))
    return 0


def run_report(args: argparse.Namespace) -> int:
    from twin import reference

    try:
        text = reference.report(args.pool, n_bootstrap=_bootstrap(args.bootstrap), path=args.dataset)
        if args.figure:
            reference.plot_pools(args.figure, {args.pool: _load(args, args.pool)},
                                 title=f"reference twin runs, pool {args.pool}")
            where = os.path.relpath(args.figure.resolve(), (args.out or Path("report.md")).resolve().parent)
            text += f"\n![τ_m(Γ_f) of pool {args.pool}]({Path(where).as_posix()})\n"
    except KeyError as exc:
        return _fail(exc.args[0])
    except (LookupError, ValueError, FileNotFoundError) as exc:
        return _fail(str(exc))
    except ImportError as exc:
        return _fail(f"--figure needs matplotlib (pip install -e '.[docs]'): {exc}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="utf-8")
        print(f"shakelab reference: wrote {args.out}" + (f" and {args.figure}" if args.figure else ""))
    else:
        print(text)
    return 0


def run_import(args: argparse.Namespace) -> int:
    from server.database import make_engine, migrate
    from server.reference_import import import_reference
    from server.settings import SettingsError, load_settings
    from server.store import Store

    try:
        settings = load_settings()
        settings.check_writable()
    except SettingsError as exc:
        return _fail(str(exc))
    engine = make_engine(settings.resolved_database_url)
    migrate(engine)
    store = Store(engine)
    store.start()
    try:
        done = import_reference(store, args.pool, args.dataset)
    except KeyError as exc:
        return _fail(exc.args[0])
    except FileNotFoundError as exc:
        return _fail(str(exc))
    finally:
        store.close()
    new = sum(x.imported for x in done)
    print(f"shakelab reference: {new} runs imported, {len(done) - new} already in the store "
          f"({settings.resolved_database_url}); the melting-time page shows them as reference twin runs")
    return 0
