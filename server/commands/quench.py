"""``shakelab quench``: run the Γ₀ → Γ_f quench on the bench from the command line.

    shakelab quench --gamma0 1.68 --gamma-f 3.36 --duration 120 --bench sim
    shakelab quench --gamma-f 3.36 --f0-hz 125 --f-hz 78 --prep-s 5 --out run1.csv

Shows a progress bar with the live Γ and writes the Γ log as CSV (see drivers/gamma_csv.py) into the
data folder's ``quench/`` (SHAKELAB_DATA_DIR, default ./data), or to ``--out``; the path is printed
at the start and the end. The flags are the REST fields' names, as for ``twin`` and ``sweep``;
``--f0``, ``--f`` and ``--prep`` are the same flags.
Ctrl-C or SIGTERM aborts the run: the bench is left safe and the log so far is kept.
"""

from __future__ import annotations

import argparse
import signal
import sys
from datetime import UTC, datetime


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("quench", help="run a Γ₀ → Γ_f quench on the bench and log Γ(t) to CSV")
    p.add_argument("--gamma0", type=float, default=1.68, help="preparation Γ₀ (default 1.68)")
    p.add_argument("--gamma-f", type=float, required=True, help="quench target Γ_f")
    p.add_argument("--f0-hz", "--f0", dest="f0_hz", type=float, default=125.0,
                   help="generator 1 (preparation) frequency, Hz (default 125)")
    p.add_argument("--f-hz", "--f", dest="f_hz", type=float, default=78.0,
                   help="generator 2 (quench) frequency, Hz (default 78)")
    p.add_argument("--prep-s", "--prep", dest="prep_s", type=float, default=5.0,
                   help="shaking at Γ₀ once steady, s (default 5)")
    p.add_argument("--duration", type=float, default=120.0, help="logging after the quench, s (default 120)")
    p.add_argument("--bench", choices=("sim", "real"), default="sim", help="simulated or real bench")
    p.add_argument(
        "--generators",
        choices=("manual", "scpi", "scpi2ch", "direct"),
        default="manual",
        help="generator wiring (default manual: operator-set generators and the relay)",
    )
    p.add_argument("--relay", help="relay port (real bench), e.g. /dev/ttyUSB0")
    p.add_argument("--accelerometer", help="ADXL345 bridge port (real bench), e.g. /dev/ttyACM0")
    p.add_argument(
        "--generator-port", action="append", default=[], help="SCPI generator port(s) (real bench)"
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="simulated bench only: simulated seconds per real second (default 1: real time)",
    )
    p.add_argument("--tolerance", type=float, default=0.05, help="Γ tolerance (default 0.05)")
    p.add_argument("--out", help="CSV path (default <data folder>/quench/quench-<UTC time>.csv; the data "
                                 "folder is SHAKELAB_DATA_DIR, default ./data)")
    p.set_defaults(func=run)


def default_csv_path() -> str:
    """``<data folder>/quench/quench-<UTC time>.csv``, the folder created (SettingsError if it cannot
    be: the data folder is not writable)."""
    from server.settings import load_settings

    settings = load_settings()
    settings.check_writable()
    folder = settings.data_dir / "quench"
    folder.mkdir(parents=True, exist_ok=True)
    return str(folder / f"quench-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}.csv")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from drivers.bench import BenchConfig, open_bench
    from drivers.errors import InstrumentError
    from drivers.gamma_csv import GammaCsv
    from drivers.protocol import ProtocolError, QuenchProtocol
    from drivers.quench import QuenchError, QuenchProcedure
    from server.settings import SettingsError

    try:
        protocol = QuenchProtocol.quench(
            args.gamma0, args.gamma_f, f0_hz=args.f0_hz, f_hz=args.f_hz, prep_s=args.prep_s,
            duration_s=args.duration
        )
        if not args.prep_s > 0:
            raise ProtocolError(f"--prep-s={args.prep_s}: the bench needs a preparation time > 0 s")
        ports = (args.generator_port + [None, None])[:2]
        config = BenchConfig(
            generators=args.generators,
            relay_url=args.relay,
            accelerometer_url=args.accelerometer,
            generator_urls=tuple(ports),
            speed=args.speed if args.bench == "sim" else 1.0,
            notify=(lambda m: tqdm.write(f"operator: {m}")) if args.bench == "real" else None,
        )
        bench = open_bench(args.bench, config)
    except (ProtocolError, InstrumentError, ValueError) as exc:
        print(f"shakelab: {exc}", file=sys.stderr)
        return 2
    try:
        path = args.out or default_csv_path()
    except SettingsError as exc:
        print(f"shakelab: {exc}; or give the CSV's path with --out", file=sys.stderr)
        bench.close()
        return 2
    print(f"shakelab: logging Γ to {path}", flush=True)
    log = GammaCsv(path, protocol, bench.identities())
    bar = tqdm(
        total=round(protocol.t_end - protocol.t_start, 1),
        unit="s",
        desc="preparing",
        bar_format="{percentage:3.0f}%|{bar}| {desc}",
    )
    done = [0.0]

    def progress(t_s: float, t_end_s: float, message: str) -> None:
        pos = min(max(t_s - protocol.t_start, 0.0), t_end_s - protocol.t_start)
        bar.update(round(pos - done[0], 3))
        done[0] = pos
        bar.set_description_str(f"t = {t_s:+7.1f} s of {t_end_s:g} s  {message}")

    def confirm(message: str) -> bool:
        bar.clear()
        return input(f"{message} — done? [y/N] ").strip().lower() in ("y", "yes")

    proc = QuenchProcedure(
        bench,
        protocol,
        on_samples=log.samples,
        on_event=log.event,
        on_progress=progress,
        confirm=None if args.bench == "sim" else confirm,
        gamma_tolerance=args.tolerance,
    )
    got = []

    def stop(signum, frame):
        got.append(signum)
        proc.abort()
        if len(got) > 1:  # a second Ctrl-C: stop waiting politely (the procedure still makes it safe)
            raise KeyboardInterrupt

    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    code = 0
    try:
        result = proc.run()
        log.close(result.status)
        bar.close()
        print(f"shakelab: quench {result.status}: {result.n_samples} Γ samples in {path}")
        for problem in result.safe_problems:
            print(f"shakelab: WARNING: the bench is not fully safe: {problem}", file=sys.stderr)
        if result.status == "aborted":
            code = 128 + (got[0] if got else signal.SIGINT)
    except QuenchError as exc:
        log.close(f"failed: {exc}")
        bar.close()
        print(f"shakelab: quench failed: {exc} (log kept in {path})", file=sys.stderr)
        code = 1
    except KeyboardInterrupt:
        log.close("aborted")
        bar.close()
        print(f"shakelab: interrupted; bench left safe, log kept in {path}", file=sys.stderr)
        code = 130
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        bench.close()
    return code
