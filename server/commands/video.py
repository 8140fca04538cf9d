"""``shakelab video analyse``: a recorded video of the bench from above → N_c, Φ_s, τ_m (and a run).

    shakelab video analyse run-7.mp4                                  # the box found at its rim
    shakelab video analyse run-7.mp4 --box-corners 212,960,1068,960,1068,104,212,104 --corner-height 0
    shakelab video analyse run-7.mp4 --fps 30 --t0 -5 --gamma-f 3.45  # stored as a run in the store

Prints τ_m (the twin's MeltingDetector on the video's Φ_s), N_c and the escape times; with
``--gamma-f`` the result becomes a completed bench run in the store (SHAKELAB_DATABASE_URL /
SHAKELAB_DATA_DIR) with its phi_s and n_c series, escapes and τ_m, so that the melting-time page fits
it (server/video_import.py). ``--json FILE`` writes the whole analysis (series, g(r), flags).
Exit status 2: a file that is not a video, a box that was not found (the message says what to give).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: need comma-separated numbers") from None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("video", help="analyse videos of the bench from above (N_c, Φ_s, g(r), τ_m)")
    vsub = p.add_subparsers(dest="video_command", metavar="ACTION")
    a = vsub.add_parser("analyse", help="analyse a recorded video; --gamma-f stores it as a run")
    a.add_argument("file", type=Path, help="the video (any format OpenCV's FFmpeg reads)")
    a.add_argument("--box-corners", type=_floats, default=None, metavar="X0,Y0,X1,Y1,X2,Y2,X3,Y3",
                   help="pixels of the box's inner corners (0,0), (Lx,0), (Lx,Ly), (0,Ly) (default: found "
                        "at the rim in the first frames)")
    a.add_argument("--corner-height", type=float, default=None, metavar="M",
                   help="height of the given corners above the floor, m (default 0: at the floor)")
    a.add_argument("--rim-height", type=float, default=None, metavar="M",
                   help="height of the walls' rim, where the box is found, m (default 4 d)")
    a.add_argument("--camera-height", type=float, default=0.5, metavar="M",
                   help="the camera's optical centre above the floor, m (default 0.5)")
    a.add_argument("--light-azimuth", type=float, default=None, metavar="DEG",
                   help="where the light comes from, deg in box coordinates (from +x towards +y; the "
                        "simulated bench's 30): finds cubes in flight above the layer by their shadow "
                        "(default: no shadow test)")
    a.add_argument("--lattice", type=int, default=30, help="cubes per side; the box is (lattice + 0.3) d")
    a.add_argument("--box", type=_floats, default=None, metavar="LX,LY", help="inner box size, m (overrides)")
    a.add_argument("--side", type=float, default=5e-3, metavar="M", help="cube side d, m (default 0.005)")
    a.add_argument("--fps", type=float, default=None, help="frame rate, when the file's is wrong")
    a.add_argument("--t0", type=float, default=0.0, metavar="S",
                   help="time of the first frame relative to the quench, s (e.g. -5)")
    a.add_argument("--gamma-f", type=float, default=None,
                   help="Γ after the quench: store the result as a run")
    a.add_argument("--gamma0", type=float, default=1.68, help="Γ of the preparation (stored run)")
    a.add_argument("--f-hz", type=float, default=78.0, help="frequency after the quench, Hz (stored run)")
    a.add_argument("--json", type=Path, default=None, help="write the whole analysis to this file")
    p.set_defaults(func=run, parser=p)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "video_command", None) != "analyse":
        args.parser.print_help()
        return 2
    from drivers.errors import InstrumentError
    from drivers.video_analysis import VideoAnalysisError
    from server.video_import import VideoRefused, VideoSettings, analyse_file

    if args.box is not None and len(args.box) != 2:
        print("shakelab: --box needs LX,LY in m", file=sys.stderr)
        return 2
    settings = VideoSettings(lattice=args.lattice, box_m=tuple(args.box) if args.box else None,
                             side_m=args.side, camera_height_m=args.camera_height,
                             box_corners=args.box_corners, corner_height_m=args.corner_height,
                             rim_height_m=args.rim_height, fps=args.fps, t0_s=args.t0,
                             light_azimuth_deg=args.light_azimuth)
    try:
        result = analyse_file(args.file, settings)
    except (VideoAnalysisError, InstrumentError, VideoRefused) as exc:
        print(f"shakelab: {args.file}: {exc}", file=sys.stderr)
        return 2
    s = result["summary"]
    tau = s["tau_m"]
    tau_text = (f"τ_m = {tau['value_s']:.3f} s" if tau["value_s"] is not None
                else f"not melted: τ_m > {tau['lower_bound_s']:.3f} s (censored)")
    print(f"{args.file}: {result['frames']} frames at {result['fps']:g} frames/s, {s['n_cubes']} cubes; "
          f"{tau_text}; N_c = {s['n_c']}; Φ_s {result['phi_s'][0]:.3f} → {result['phi_s'][-1]:.3f}")
    if s["escape_times_s"]:
        shown = ", ".join(f"{t:.2f}" for t in s["escape_times_s"][:20])
        print(f"escapes (τ_{{N_c}}, s): {shown}{' …' if len(s['escape_times_s']) > 20 else ''}")
    gaps = [f for f in result["flags"] if f.get("flag") == "gap"]
    if gaps:
        print(f"flagged: {len(gaps)} gaps (dropped frames) at t = "
              + ", ".join(f"{g['t_s']:.2f}" for g in gaps[:10]) + " s")
    if args.json:
        args.json.write_text(json.dumps(result) + "\n")
    if args.gamma_f is not None:
        return _store(args, result)
    print("(give --gamma-f to store it as a run)")
    return 0


def _store(args, result) -> int:
    from server.database import make_engine, migrate
    from server.settings import SettingsError, load_settings
    from server.store import Store
    from server.video_import import store_as_new_run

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
        run_id = store_as_new_run(store, result, gamma_f=args.gamma_f, gamma0=args.gamma0, f_hz=args.f_hz,
                                  source=str(args.file))
    finally:
        store.close()
    print(f"stored as run {run_id}")
    return 0
