"""How long the twin's escaped cubes stay on top of the layer: N_c counted as distinct escapes (the twin's
τ_{N_c}) against the cubes on top at once.

    SHAKELAB_DATA_DIR=data/diag-s40 .venv/bin/python tools/escape_stays.py diag-3p3-20s

The twin's N_c (twin.observables.EscapeTracker) counts every cube that has ever escaped, so a cube that
hops onto the layer and drops back into a gap within a few frames counts for good. The study's N_c is
read from film at 30 frames/s as the cubes "resting or bouncing on top" of the layer. This replays each
run's frame file through the worker's own observables and prints, per run, the time of the k-th
distinct escape (k = 1 … 6) beside the first time k cubes are out at once (the same hysteresis), and
how long each cube's first stay out lasted (to its return below 0.8 d, or to the run's end).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo, for server and twin

KS = range(1, 7)


def stays(frames) -> dict:
    """Replay one run's frames (a twin.frames.FrameFile, or any frames in time order): the distinct
    escapes' times, the first time k cubes are out at once, s, and each escaped cube's first stay out, s
    (``stays``: to its return; ``open``: still out at the last frame)."""
    from server.twin_worker import frame_observers

    obs = tracker = None
    at_once: dict[int, float] = {}
    start: dict[int, float] = {}
    length: dict[int, float] = {}
    t = 0.0
    for frame in frames:
        if obs is None:
            obs, tracker, _ = frame_observers(frame)
        t = float(frame.t)
        for e in tracker.update(frame, obs.compute(frame)):
            start[e.cube] = e.t_s
        for cube in [c for c in start if c not in length and not tracker.out_mask[c]]:
            length[cube] = t - start[cube]
        for k in KS:
            if k not in at_once and tracker.n_out >= k:
                at_once[k] = t
    if tracker is None:
        raise ValueError("escape_stays: no frames to replay")
    still = [c for c in start if c not in length]
    return {"t_end_s": t, "distinct": [float(x) for x in tracker.escape_times[:len(KS)]],
            "at_once": [at_once.get(k) for k in KS],
            "stays": np.array([length[c] for c in start if c in length]),
            "open": np.array([t - start[c] for c in still])}


def fmt(x: float | None) -> str:
    return "—" if x is None else f"{x:.2f}"


def main(names: list[str]) -> int:
    from server.database import make_engine
    from server.settings import load_settings
    from server.store import Store
    from server.sweep import run_files, sweep_runs
    from twin.frames import FrameFile

    if not names:
        raise SystemExit("escape_stays: give one or more sweep names")
    settings = load_settings()
    store = Store(make_engine(settings.resolved_database_url))
    print("| sweep | run | Γ_f | seed | t_end, s | k-th distinct escape, s (k = 1 … 6) "
          "| first k out at once, s | escaped | back within 0.1 s | 1 s | still out at the end "
          "| median stay, s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        runs = sweep_runs(store, name)
        if not runs:
            raise SystemExit(f"escape_stays: no sweep named {name!r} in the database")
        for run, _ in runs:
            frames, _ = run_files(settings.data_dir, name, run.id)
            if not frames.exists():
                continue
            try:
                s = stays(FrameFile(frames))
            except ValueError:  # planned, or stopped before its first frame
                continue
            n = len(s["stays"]) + len(s["open"])
            median = float(np.median(np.concatenate([s["stays"], s["open"]]))) if n else None
            print(f"| {name} | {run.id} | {run.gamma_f:g} | {run.seed} | {s['t_end_s']:.2f} "
                  f"| {', '.join(fmt(x) for x in s['distinct'])} | {', '.join(fmt(x) for x in s['at_once'])} "
                  f"| {n} | {int((s['stays'] <= 0.1).sum())} | {int((s['stays'] <= 1.0).sum())} "
                  f"| {len(s['open'])} | {fmt(median)} |")
    store.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
