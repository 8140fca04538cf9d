"""What the frame files of a sweep's unfinished runs say: N_c, the first escapes, Φ_s and τ_m so far.

    SHAKELAB_DATA_DIR=data/melt-s8 .venv/bin/python tools/sweep_frames.py kt0003-e093-w27-f78

A run's frame file holds every frame up to where it got, also where its store holds less (a store
carried before the run's data was flushed, or a sweep whose runs wrote their series only at their end).
This replays the frames of a sweep's unfinished (running or ``interrupted``) runs through the twin
worker's own observables (server.twin_worker.frame_observers) and prints one line per run. Completed
runs are skipped: the store has them.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo, for server and twin


def replay(path: Path) -> dict:
    """Observables of the frame file at ``path``: t_end_s, n_c, first escape times (s), Φ_s, τ_m."""
    from server.twin_worker import frame_observers
    from twin.frames import FrameFile

    obs = tracker = detector = None
    first, phi, t, tau = [], None, None, None
    for frame in FrameFile(path):
        if obs is None:
            obs, tracker, detector = frame_observers(frame)
        res = obs.compute(frame)
        first += [e.t_s for e in tracker.update(frame, res)][:6 - len(first)]
        t, phi = float(frame.t), float(res.phi_s)
        tau = tau if tau is not None else detector.update(t, phi)
    return {"t_end_s": t, "n_c": 0 if tracker is None else tracker.n_c, "first_s": first, "phi_s": phi,
            "tau_m_s": tau}


def main(names: list[str]) -> int:
    from server.database import make_engine
    from server.settings import load_settings
    from server.store import Store
    from server.sweep import run_files, sweep_runs

    if not names:
        raise SystemExit("sweep_frames: give one or more sweep names")
    settings = load_settings()
    store = Store(make_engine(settings.resolved_database_url))
    for name in names:
        runs = sweep_runs(store, name)
        if not runs:
            raise SystemExit(f"sweep_frames: no sweep named {name!r} in the database")
        for run, detail in sorted(runs, key=lambda rd: (rd[0].gamma_f, rd[1]["realization"])):
            if run.status == "completed":
                continue
            frames, _ = run_files(settings.data_dir, name, run.id)
            head = f"{name} run {run.id} Γ_f {run.gamma_f:g} real. {detail['realization']} ({run.status})"
            if not frames.exists():
                print(f"{head}: no frame file")
                continue
            s = replay(frames)
            if s["t_end_s"] is None:
                print(f"{head}: no frames yet")
                continue
            tau = "not melted" if s["tau_m_s"] is None else f"τ_m {s['tau_m_s']:.2f} s"
            print(f"{head}: up to t = {s['t_end_s']:.1f} s, N_c {s['n_c']}, first escapes "
                  f"{[round(x, 1) for x in s['first_s']]} s, Φ_s {s['phi_s']:.2f}, {tau}")
    store.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
