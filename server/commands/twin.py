"""``shakelab twin``: run the digital twin on a quench protocol from the command line.

    shakelab twin --gamma-f 3.5 --duration 20 --lattice 10
    shakelab twin --gamma-f 3.5 --gamma0 1.68 --prep-s 2 --f0-hz 125 --f-hz 78 --model wireframe
    shakelab twin --preset demo                    # a small run that melts within a minute or two
    shakelab twin --gamma-f 3.5 --preset draft --material friction_cube=0.235
    shakelab twin --gamma-f 3.5 --material-set contacts-best --material shared_contacts=true
    shakelab twin --resume data/twin.ckpt          # continue a stopped run where its checkpoint left it

Shows a progress bar (simulated time, real-time factor, ETA from the simulated progress) and writes
the frames (twin.frames) and a checkpoint; Ctrl-C stops cleanly after the current chunk, leaving a
checkpoint to resume from. A first run on a machine compiles the kernels first (numba, about two
minutes; said on the terminal), kept in numba's cache folder for every later run
(twin.numba_cache). The flags are the REST fields' names (``--f0-hz``, ``--f-hz``, ``--prep-s``),
as for ``quench`` and ``sweep``; ``--f0``, ``--f`` and ``--prep`` are the same flags.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("twin", help="run the twin (rigid-cube MD) on a quench protocol")
    p.add_argument("--gamma-f", type=float,
                   help="Γ after the quench (required unless --resume or a --run-preset gives it)")
    p.add_argument("--gamma0", type=float, default=None, help="Γ of the preparation (default 1.68)")
    p.add_argument("--f0-hz", "--f0", dest="f0_hz", type=float, default=None,
                   help="preparation frequency, Hz (default 125)")
    p.add_argument("--f-hz", "--f", dest="f_hz", type=float, default=None,
                   help="frequency after the quench, Hz (default 60)")
    p.add_argument("--prep-s", "--prep", dest="prep_s", type=float, default=None,
                   help="preparation time before the quench, s (default 0: start at Γ_f, as the study)")
    p.add_argument("--duration", type=float, default=None, help="time after the quench, s (default 5)")
    p.add_argument("--lattice", type=int, default=None, help="cubes per side (default 10)")
    p.add_argument("--model", default=None, help="spherocube (default) or wireframe")
    p.add_argument("--preset", default=None,
                   help="accuracy preset (twin.presets: draft, standard, reference; default standard), or "
                        "a run preset (demo) that also sets Γ_f, the lattice and the duration")
    p.add_argument("--material", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a twin.scene.Materials field, e.g. friction_cube=0.235 (repeatable)")
    p.add_argument("--material-set", metavar="NAME",
                   help="start from the named material set NAME of the service's database (shakelab "
                        "calibrate --save-as); --material items override its fields")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial velocities (default 0)")
    p.add_argument("--dt", type=float, default=None, help="time step, s (default: the recommended one)")
    p.add_argument("--force-dt", action="store_true",
                   help="run a --dt beyond the stability bound anyway (stability studies)")
    p.add_argument("--threads", type=int, default=None, help="numba threads (default: all cores)")
    p.add_argument("--frame-interval", type=float, default=0.02, help="s between frames (default 0.02)")
    p.add_argument("--frames", type=Path, default=None,
                   help="frame file to write (default data/twin-g<Γ_f>-s<seed>.frames)")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="checkpoint file (default: the frame file's name with .ckpt)")
    p.add_argument("--resume", type=Path, default=None, help="continue from this checkpoint")
    p.set_defaults(func=run)


DEFAULTS = {"gamma0": 1.68, "f0_hz": 125.0, "f_hz": 60.0, "prep_s": 0.0, "duration": 5.0, "lattice": 10,
            "model": "spherocube"}
"""What a flag left out means (a run preset, --preset demo, sets some of them instead)."""


def resolved(args: argparse.Namespace) -> tuple[dict, str]:
    """The run's parameters (DEFAULTS, under a run preset's values, under the flags given) and the
    accuracy preset; ValueError names a preset that does not exist."""
    from twin.presets import PRESETS, RUN_PRESETS

    values = dict(DEFAULTS)
    accuracy = "standard"
    if args.preset in RUN_PRESETS:
        run_preset = RUN_PRESETS[args.preset]
        values.update(run_preset.fields())
        accuracy = run_preset.preset
    elif args.preset is not None:
        if args.preset not in PRESETS:
            raise ValueError(f"--preset {args.preset!r}: allowed {', '.join([*PRESETS, *RUN_PRESETS])}")
        accuracy = args.preset
    for name in ("gamma_f", *DEFAULTS):
        if getattr(args, name) is not None:
            values[name] = getattr(args, name)
    return values, accuracy


def _set_engine(set_name: str | None):
    """The service's database (SHAKELAB_DATABASE_URL, SHAKELAB_DATA_DIR), where --material-set NAME is
    looked up; None without one."""
    if not set_name:
        return None
    from server.database import make_engine, migrate
    from server.settings import SettingsError, load_settings

    try:
        settings = load_settings()
    except SettingsError as exc:
        raise ValueError(f"--material-set: {exc}") from None
    engine = make_engine(settings.resolved_database_url)
    migrate(engine)
    return engine


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from drivers.protocol import ProtocolError, QuenchProtocol
    from server.commands.sweep import cli_materials
    from twin.engine import NumericalInstability, Simulation, StepTooLarge
    from twin.frames import FrameFileError
    from twin.numba_cache import COMPILING_MESSAGE, uncompiled_kernels
    from twin.presets import apply_preset
    from twin.scene import Materials, Scene

    if uncompiled_kernels():  # before the Simulation: setting it up calls (compiles) kernels already
        print(f"shakelab twin: {COMPILING_MESSAGE}, about two minutes", flush=True)
    try:
        if args.resume is not None:
            frames = args.frames or args.resume.with_suffix(".frames")
            sim = Simulation.resume(args.resume, frames_path=frames, threads=args.threads)
            ckpt = args.resume
        else:
            v, accuracy = resolved(args)
            if v.get("gamma_f") is None:
                print("shakelab twin: --gamma-f is required (Γ after the quench, e.g. 3.5), or --preset demo",
                      file=sys.stderr)
                return 2
            protocol = QuenchProtocol.quench(v["gamma0"], v["gamma_f"], f0_hz=v["f0_hz"], f_hz=v["f_hz"],
                                             prep_s=v["prep_s"], duration_s=v["duration"])
            materials = cli_materials(_set_engine(args.material_set), args.material_set, args.material)
            scene = Scene(lattice=(v["lattice"], v["lattice"]), model=v["model"],
                          **({"materials": Materials(**materials)} if materials else {}))
            applied = apply_preset(accuracy, scene)
            frames = args.frames or Path("data") / f"twin-g{v['gamma_f']:g}-s{args.seed}.frames"
            ckpt = args.checkpoint or frames.with_suffix(".ckpt")
            sim = Simulation(applied.scene, protocol, seed=args.seed,
                             dt=args.dt if args.dt is not None else applied.dt,
                             frame_interval_s=args.frame_interval, frames_path=frames,
                             checkpoint_path=ckpt, threads=args.threads, force_dt=args.force_dt)
    except (ValueError, ProtocolError, StepTooLarge, FrameFileError, TypeError) as exc:
        print(f"shakelab twin: {exc}", file=sys.stderr)
        return 2

    t0, t1 = sim.t, sim.protocol.t_end
    print(f"shakelab twin: {sim.scene.n} cubes ({sim.scene.model}), t = {t0:g} → {t1:g} s, "
          f"dt = {sim.dt:.3g} s ({sim.bound.describe()})", flush=True)
    bar = tqdm(total=round(t1 - t0, 6), unit="s", unit_scale=False, dynamic_ncols=True,
               bar_format="{l_bar}{bar}| {n:.3f}/{total:.3f} s sim [{elapsed}<{remaining}] {postfix}")
    interrupted = []
    first = []

    def progress(t: float, t_end: float, rtf: float) -> None:
        bar.n = round(t - t0, 6)
        if not first:
            # the first report comes after the compilation, if any: the bar's rate (and so its
            # remaining time) counts from here, on simulated progress alone
            first.append(bar.n)
            bar.initial, bar.start_t = bar.n, bar._time()
        bar.set_postfix_str(f"real-time factor {rtf:.3g}", refresh=False)
        bar.refresh()
    # Ctrl-C only raises a flag: the run stops between chunks with a consistent state and checkpoint
    previous = signal.signal(signal.SIGINT, lambda *_: interrupted.append(True))
    try:
        summary = sim.run(on_progress=progress, should_stop=lambda: bool(interrupted))
    except NumericalInstability as exc:
        bar.close()
        print(f"shakelab twin: numerical instability: {exc}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGINT, previous)
    bar.close()
    if summary.stopped:
        print(f"shakelab twin: interrupted at t = {sim.t:.4f} s; resume with --resume {ckpt}",
              file=sys.stderr)
        return 130
    print(f"shakelab twin: reached t = {summary.t_s:.4f} s in {summary.wall_s:.1f} s "
          f"({summary.steps} steps, max overlap {summary.max_overlap_m / sim.materials.side_m:.2e} d); "
          f"frames: {frames}, checkpoint: {ckpt}")
    return 0
