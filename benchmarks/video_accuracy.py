"""How well the video analysis measures N_c, Φ_s and τ_m: stored twin melts, rendered, analysed from files.

    NUMBA_NUM_THREADS=1 .venv/bin/python benchmarks/video_accuracy.py RUN.frames [RUN.frames ...]
    NUMBA_NUM_THREADS=1 .venv/bin/python benchmarks/video_accuracy.py --synthetic 2   # synthetic melts

The poses are stored twin runs of the study's 30 × 30 layer through its melt (twin/frames.py files,
positional arguments). Frame files are large and stay out of the repository; the official figures
(results/video_accuracy.json) come from four made with the product's own command, the setting
tuned at 60 Hz (docs/calibration.md: k_t/k_n 0.004, ε_c 0.99, the walls' k_t/k_n 2/7, as the reference
sweep e099-kn24k), a frame every 1/30 s, long enough for τ_m and its 2 s hold::

    M="--material kt_over_kn=0.004 --material restitution_cube=0.99"
    M="$M --material kt_over_kn_wall=0.2857142857142857"
    shakelab twin --gamma-f 4.2 --seed 1 --duration 5 --lattice 30 --threads 2 \
        --frame-interval 0.03333333333333333 $M --frames data/video-bench/g4.2-s1.frames
    # and --seed 2 (g4.2-s2.frames); --gamma-f 3.9 --seed 1 --duration 6.5 (g3.9-s1.frames);
    # --gamma-f 3.6 --seed 1 --duration 19 (g3.6-s1.frames). MAKE_FRAMES holds each command.

(195 s of wall time for 5 s at 4.2 on two threads of a quiet machine, 30 min for the 19 s at 3.6 on
a loaded one; the engine's default materials do not melt within such runs. The benchmark itself:
~7 min for the four here.) The official figures' command::

    NUMBA_NUM_THREADS=1 .venv/bin/python benchmarks/video_accuracy.py data/video-bench/g4.2-s1.frames \
        data/video-bench/g4.2-s2.frames data/video-bench/g3.9-s1.frames data/video-bench/g3.6-s1.frames
 At Γ_f 4.2 the first cubes leave at 0.13 s and N_c
reaches 20 by 0.5 s: several cubes a frame, most in flight, 1.5–2 d up and tilted.

Each video: the simulated camera (drivers/sim_camera.py) renders the poses with sensor noise, blur,
uneven light and a tilted camera, writes an MPEG-4 file at 30 frames/s, and the analysis reads that
file (drivers/video_analysis.analyse_video: the box found in the first frames, the cubes tracked,
the shadow test with the camera's light azimuth, twin.observables on the tracks). The truth is
twin.observables on the poses themselves: Φ_s, N_c (EscapeTracker) and τ_m (MeltingDetector), same
code, same thresholds. Each video is analysed a second time without the light's azimuth (the overlap
test alone: ``max_abs_nc_error_overlap_only``).

``--synthetic N`` replays synthetic melts instead: the crystal
rattles (±0.03 d, ±2°), a liquid region grows from a random point from t = 1 s and covers the box by
t ≈ 4.5 s; inside it cubes turn to random angles (±45°), wander ±0.25 d (their centres pushed
apart to 1.02 d: turned cubes still overlap their neighbours in the image, as tilted ones do in a
dense liquid) and some tilt by up to 30°; 25 cubes climb onto the layer at random times in 0.5–6 s
(up by d in two frames, then three frames sliding over a neighbour, tilting, then lying half over
their neighbours, drifting), leaving a vacancy. They are easier than the twin's melts.

Numbers: ``max_abs_nc_error`` (frames where the truth has N_c ≤ 20), ``max_abs_phi_s_error``,
``max_abs_tau_m_error_s``, and ``frames_per_s``: the analysis (detection, tracking and the
observables) of 1280 × 1024 frames on one core (OpenCV and numba on one thread; the median frame's
wall time), decoding not included (``frames_per_s_with_decoding`` includes it), with the machine's
load average beside it; ``frames_per_cpu_s`` is the same from the thread's CPU time, which a machine
shared with other work slows less.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
import zlib
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drivers.camera import Camera, CameraFrame, VideoRecorder  # noqa: E402
from drivers.sim_camera import CameraView, lattice_poses, render  # noqa: E402
from drivers.video_analysis import analyse_video  # noqa: E402
from twin.frame import Frame  # noqa: E402
from twin.observables import EscapeTracker, LayerObservables, MeltingDetector  # noqa: E402

BOX, D, FPS = (0.1515, 0.1515), 0.005, 30.0
_TWIN = ("shakelab twin --lattice 30 --threads 2 --frame-interval 0.03333333333333333 "
         "--material kt_over_kn=0.004 --material restitution_cube=0.99 "
         "--material kt_over_kn_wall=0.2857142857142857")
MAKE_FRAMES = {
    "g4.2-s1": f"{_TWIN} --gamma-f 4.2 --seed 1 --duration 5 --frames data/video-bench/g4.2-s1.frames",
    "g4.2-s2": f"{_TWIN} --gamma-f 4.2 --seed 2 --duration 5 --frames data/video-bench/g4.2-s2.frames",
    "g3.9-s1": f"{_TWIN} --gamma-f 3.9 --seed 1 --duration 6.5 --frames data/video-bench/g3.9-s1.frames",
    "g3.6-s1": f"{_TWIN} --gamma-f 3.6 --seed 1 --duration 19 --frames data/video-bench/g3.6-s1.frames",
}
"""The commands that make the official figures' frame files (results/video_accuracy.json), by name."""
OPTIONS = {"noise": 3.0, "blur_px": 1.0, "uneven": 0.3, "tilt_deg": (0.8, -0.5)}


def _quat(theta, tilt, tilt_axis):
    """Rotation about z by θ, then a tilt about the in-plane axis at angle ``tilt_axis``."""
    ax, ay = np.cos(tilt_axis), np.sin(tilt_axis)
    st = np.sin(tilt / 2)
    qt = np.column_stack([np.cos(tilt / 2), ax * st, ay * st, np.zeros_like(tilt)])
    qz = np.column_stack([np.cos(theta / 2), np.zeros_like(theta), np.zeros_like(theta), np.sin(theta / 2)])
    w1, x1, y1, z1 = qt.T
    w2, x2, y2, z2 = qz.T
    return np.column_stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def synthetic_melt(seed: int, duration_s: float, n: int = 30, escapes: int = 25):
    """Frames (twin.frame.Frame) of a synthetic melt at FPS; see the module docstring."""
    rng = np.random.default_rng(seed)
    sites, _ = lattice_poses(BOX, D, n)
    N = sites.shape[0]
    origin = rng.uniform(0.3, 0.7, 2) * np.array(BOX)
    reach = np.max(np.linalg.norm(sites[:, :2] - origin, axis=1))
    t_start, t_full = 1.0, 4.5
    t_esc = np.sort(rng.uniform(0.5, 6.0, escapes))
    chosen, dirs = [], []
    offsets = np.zeros((N, 2))
    theta = np.zeros(N)
    tilt = np.zeros(N)
    tilt_axis = rng.uniform(0, 2 * np.pi, N)
    tilt_target = np.where(rng.random(N) < 0.15, rng.uniform(0.15, 0.5, N), 0.0)
    theta_target = rng.uniform(-np.pi / 4, np.pi / 4, N)
    climb = {}
    frames = []
    k_total = int(round(duration_s * FPS))
    for k in range(k_total):
        t = k / FPS
        radius = reach * np.clip((t - t_start) / (t_full - t_start), 0, 1.05)
        liquid = np.linalg.norm(sites[:, :2] - origin, axis=1) < radius
        # escapes start at their times, from the liquid if there is one
        while len(chosen) < escapes and t >= t_esc[len(chosen)]:
            pool = np.flatnonzero(liquid) if liquid.sum() > 40 else np.arange(N)
            pool = np.setdiff1d(pool, np.array(chosen, int))
            # not against a wall, so there is a layer to lie on
            pool = pool[(sites[pool, 0] > 1.5 * D) & (sites[pool, 0] < BOX[0] - 1.5 * D)
                        & (sites[pool, 1] > 1.5 * D) & (sites[pool, 1] < BOX[1] - 1.5 * D)]
            i = int(rng.choice(pool))
            ang = rng.choice([0, np.pi / 2, np.pi, 3 * np.pi / 2]) + rng.choice([0, np.pi / 4])
            chosen.append(i)
            dirs.append(ang)
            climb[i] = (k, ang)
        # the layer: rattle in the crystal, disorder in the liquid
        amp = np.where(liquid, 0.25 * D, 0.03 * D)
        offsets += rng.normal(0, 0.02 * D, (N, 2))
        offsets = np.clip(offsets, -amp[:, None], amp[:, None])
        theta = np.where(liquid, theta + 0.08 * (theta_target - theta) + rng.normal(0, 0.02, N),
                         np.clip(theta + rng.normal(0, 0.01, N), -0.035, 0.035))
        tilt = np.where(liquid, tilt + 0.1 * (tilt_target - tilt), 0.0)
        pos = np.zeros((N, 3))
        pos[:, :2] = sites[:, :2] + offsets
        pos[:, 2] = 0.5 * D + 0.5 * D * np.sin(tilt)  # a tilted cube rests on an edge
        _push_apart(pos, liquid, [i for i in climb])
        for i, (k0, ang) in climb.items():
            s = min(1.0, (k - k0) / 5.0)  # up in two frames, over the layer in three more
            shift = 0.55 * D * (1.0 if ang % (np.pi / 2) == 0 else 1.25)
            slide = max(0.0, (k - k0 - 2) / 3.0) if s < 1 else 1.0
            pos[i, :2] = sites[i, :2] + slide * shift * np.array([np.cos(ang), np.sin(ang)])
            pos[i, :2] += 0.05 * D * np.sin(0.7 * (k - k0) + np.array([0.0, 1.3])) * (s >= 1)
            pos[i, 2] = 0.5 * D + min(1.0, (k - k0) / 2.0) * 1.0 * D
            tilt[i] = 0.4 * math.sin(math.pi * s) if s < 1 else 0.0
            theta[i] = theta_target[i] * s
        q = _quat(theta, tilt, tilt_axis)
        frames.append(Frame(t=t, positions=pos, orientations=q, floor_z=0.0, side=D, box=BOX))
    return frames


def _push_apart(pos, liquid, skip):
    """A few sweeps pushing liquid cubes' centres apart to ≥ 1.02 d (fewer overlaps in the image)."""
    from scipy.spatial import cKDTree

    fixed = np.zeros(pos.shape[0], bool)
    fixed[skip] = True
    for _ in range(3):
        pairs = cKDTree(pos[:, :2]).query_pairs(1.02 * D, output_type="ndarray")
        if pairs.size == 0:
            return
        pairs = pairs[(liquid[pairs[:, 0]] | liquid[pairs[:, 1]]) & ~fixed[pairs[:, 0]] & ~fixed[pairs[:, 1]]]
        delta = pos[pairs[:, 1], :2] - pos[pairs[:, 0], :2]
        dist = np.linalg.norm(delta, axis=1, keepdims=True)
        push = 0.5 * (1.02 * D - dist) * delta / np.maximum(dist, 1e-12)
        np.add.at(pos[:, :2], pairs[:, 0], -push)
        np.add.at(pos[:, :2], pairs[:, 1], push)
    np.clip(pos[:, 0], 0.5 * D, BOX[0] - 0.5 * D, out=pos[:, 0])
    np.clip(pos[:, 1], 0.5 * D, BOX[1] - 0.5 * D, out=pos[:, 1])


def truth_of(frames):
    side, box = frames[0].side, frames[0].box
    obs = LayerObservables(side=side, box=box, r_max=min(10 * side, 0.999 * (min(box) - side)))
    esc, det = EscapeTracker(side=side), MeltingDetector()
    t, phi, nc = [], [], []
    for f in frames:
        r = obs.compute(f)
        esc.update(f, r)
        det.update(f.t, r.phi_s)
        t.append(f.t)
        phi.append(r.phi_s)
        nc.append(esc.n_c)
    return np.array(t), np.array(phi), np.array(nc), det.result(frames[-1].t)


def _pair(t_true, t_v):
    """Index into t_true of each video frame time (the nearest pose frame), and which are within a
    quarter frame (a twin run's frame times are multiples of its step, 0.03333 s apart, the video's
    multiples of 1/30 s)."""
    k = np.clip(np.searchsorted(t_true, t_v), 1, t_true.size - 1)
    k = np.where(np.abs(t_true[k - 1] - t_v) < np.abs(t_true[k] - t_v), k - 1, k)
    return k, np.abs(t_true[k] - t_v) < 0.25 / FPS


def _nc_errors(out, t_true, nc_true):
    t_v = np.array(out["t"])
    k, ok = _pair(t_true, t_v)
    return np.abs(np.array(out["n_c"])[ok] - nc_true[k[ok]]), nc_true[k[ok]] <= 20


def run_video(frames, workdir: Path, name: str) -> dict:
    side, box = frames[0].side, frames[0].box
    view = CameraView(box=box, side=side, **OPTIONS, seed=zlib.crc32(name.encode()) % 1000)
    path = workdir / f"{name}.mp4"
    t0 = time.perf_counter()
    rec = VideoRecorder(path, fps=FPS, size=(view.width, view.height))
    for k, f in enumerate(frames):
        rec.write(CameraFrame(k, f.t, render(view, f)))
    rec.close()
    render_s = time.perf_counter() - t0
    t_true, phi_true, nc_true, tau_true = truth_of(frames)
    cv2.setNumThreads(1)
    t_wall = time.perf_counter()
    cam = Camera(path, fps=FPS, t0_s=frames[0].t)
    marks = []
    out = analyse_video(path, box=box, side=side, camera_height_m=view.height_m, camera=cam,
                        on_result=lambda res, img: marks.append(time.perf_counter()), rdf_every=0,
                        light_azimuth_deg=view.light_azimuth_deg)
    wall = time.perf_counter() - t_wall
    cam.close()
    plain = analyse_video(path, box=box, side=side, camera_height_m=view.height_m, rdf_every=0, fps=FPS,
                          t0_s=frames[0].t)
    plain_err, plain_low = _nc_errors(plain, t_true, nc_true)
    t_v = np.array(out["t"])
    phi_v = np.array(out["phi_s"])
    nc_v = np.array(out["n_c"])
    k, ok = _pair(t_true, t_v)
    k = k[ok]
    phi_err = np.abs(phi_v[ok] - phi_true[k])
    nc_err = np.abs(nc_v[ok] - nc_true[k])
    low = nc_true[k] <= 20
    tau_v = out["summary"]["tau_m"]
    tau_err = None
    if tau_true.value_s is not None and tau_v["value_s"] is not None:
        tau_err = abs(tau_v["value_s"] - tau_true.value_s)
    # per-frame analysis time: re-run the analysis on decoded frames held in memory
    spent, cpu = _analysis_time(path, box, side, view.height_m, view.light_azimuth_deg)
    return {
        "name": name, "frames": int(len(frames)), "frames_analysed": int(ok.sum()),
        "render_s": round(render_s, 2), "analysis_wall_s": round(wall, 2),
        "truth": {"tau_m_s": tau_true.value_s, "n_c_end": int(nc_true[-1]),
                  "phi_s_start": float(phi_true[0]), "phi_s_end": float(phi_true[-1])},
        "video": {"tau_m_s": tau_v["value_s"], "n_c_end": int(nc_v[-1]), "phi_s_start": float(phi_v[0]),
                  "phi_s_end": float(phi_v[-1])},
        "max_abs_nc_error": int(nc_err[low].max()) if low.any() else None,
        "max_abs_nc_error_all": int(nc_err.max()),
        "max_abs_nc_error_overlap_only": int(plain_err[plain_low].max()) if plain_low.any() else None,
        "frames_with_nc_le_20": int(low.sum()),
        "max_abs_phi_s_error": float(phi_err.max()),
        "rms_phi_s_error": float(np.sqrt(np.mean(phi_err**2))),
        "abs_tau_m_error_s": tau_err,
        "analysis_ms_per_frame_median": round(1e3 * float(np.median(spent)), 2),
        "frames_per_s": round(1.0 / float(np.median(spent)), 1),
        "frames_per_cpu_s": round(1.0 / float(np.median(cpu)), 1),
        "frames_per_s_with_decoding": round(len(marks) / wall, 1),
        "series": {"t": t_v.round(4).tolist(), "phi_s_video": phi_v.round(4).tolist(),
                   "phi_s_truth": phi_true[k].round(4).tolist(), "n_c_video": nc_v.tolist(),
                   "n_c_truth": nc_true[k].tolist()},
    }


def _analysis_time(path, box, side, height_m, light_azimuth_deg, limit=120):
    from drivers.video_analysis import VideoAnalyser, find_box

    cam = Camera(path, fps=FPS)
    imgs = []
    while len(imgs) < limit and (f := cam.read()) is not None:
        imgs.append(f.image)
    cam.close()
    geo = find_box(imgs[:5], box, side, height_m)
    va = VideoAnalyser(geo, fps=FPS, light_azimuth_deg=light_azimuth_deg)
    spent, cpu = [], []
    for k, img in enumerate(imgs):
        t0, c0 = time.perf_counter(), time.thread_time()
        va.update(k / FPS, img)
        spent.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return np.array(spent[3:]), np.array(cpu[3:])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("frames", nargs="*", help="stored twin frame files (twin/frames.py) to render, analyse")
    ap.add_argument("--synthetic", type=int, default=0, metavar="N", help="N synthetic melts instead")
    ap.add_argument("--duration", type=float, default=9.0, help="length of each synthetic melt, s")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "video_accuracy.json"))
    args = ap.parse_args(argv)
    if bool(args.frames) == bool(args.synthetic):
        ap.error("give twin frame files (see the module docstring for the command that makes them) or "
                 "--synthetic N, not both or neither")
    for p in args.frames:
        if not Path(p).is_file():
            ap.error(f"{p}: no such frame file (the module docstring says how to make it)")
    load_before = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        sources = []
        if args.frames:
            from twin.frames import read_frames

            for p in args.frames:
                sources.append((Path(p).stem, list(read_frames(p))))
        else:
            for seed in range(args.synthetic):
                sources.append((f"synthetic-melt-{seed}", synthetic_melt(seed, args.duration)))
        for name, frames in sources:
            row = run_video(frames, work, name)
            rows.append(row)
            print(f"{name}: N_c error {row['max_abs_nc_error']} (N_c ≤ 20; overlap only "
                  f"{row['max_abs_nc_error_overlap_only']}), Φ_s error {row['max_abs_phi_s_error']:.3f}, "
                  f"τ_m {row['video']['tau_m_s']} vs {row['truth']['tau_m_s']}"
                  f", {row['frames_per_s']} frames/s", flush=True)
    errs_tau = [r["abs_tau_m_error_s"] for r in rows if r["abs_tau_m_error_s"] is not None]
    ncs = [r["max_abs_nc_error"] for r in rows if r["max_abs_nc_error"] is not None]
    plain = [r["max_abs_nc_error_overlap_only"] for r in rows
             if r["max_abs_nc_error_overlap_only"] is not None]
    result = {
        "command": "benchmarks/video_accuracy.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "poses": ("stored twin runs (frame files; the module docstring gives the command that makes them)"
                  if args.frames else "synthetic melt (see the module docstring)"),
        "frame_files": [str(p) for p in args.frames],
        "frame_files_made_by": {Path(p).stem: MAKE_FRAMES.get(Path(p).stem, "not one of MAKE_FRAMES")
                                for p in args.frames},
        "camera": {"size_px": [1280, 1024], "height_m": 0.5, "fps": FPS, "light_azimuth_deg": 30.0,
                   **{k: list(v) if isinstance(v, tuple) else v for k, v in OPTIONS.items()}},
        "max_abs_nc_error": max(ncs) if ncs else None,
        "max_abs_nc_error_overlap_only": max(plain) if plain else None,
        "max_abs_phi_s_error": max(r["max_abs_phi_s_error"] for r in rows),
        "max_abs_tau_m_error_s": max(errs_tau) if errs_tau else None,
        "tau_m_found_in_every_video": len(errs_tau) == len(rows),
        "frames_per_s": min(r["frames_per_s"] for r in rows),
        "frames_per_cpu_s": min(r["frames_per_cpu_s"] for r in rows),
        "frames_per_s_with_decoding": min(r["frames_per_s_with_decoding"] for r in rows),
        "loadavg_1_5_15_before_after": [list(load_before), list(os.getloadavg())],
        "bars": {"max_abs_nc_error": 1, "max_abs_phi_s_error": 0.05, "max_abs_tau_m_error_s": 1.0,
                 "frames_per_s": 30},
        "videos": rows,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k not in ("videos",)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
