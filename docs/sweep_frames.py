"""What the frame files of a sweep's unfinished runs say: N_c, the first escapes, Φ_s and τ_m so far.

    SHAKELAB_DATA_DIR=data/melt-s8 .venv/bin/python docs/sweep_frames.py kt0003-e093-w27-f78

A sweep stores a run's series and events only when the run ends (server.sweep.store_result), so a
running or stopped (``interrupted``) run shows nothing in the store but how far it got. Its frame file
holds every frame up to there; this replays them through the same observables as the twin worker
(twin.observables, with the worker's g(r) range) and prints one line per unfinished run. Completed
runs are skipped: the store has them.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from melting_report import load  # noqa: E402  (puts the repo on sys.path)


def replay(path: Path) -> dict:
    """Observables of the frame file at ``path``: t_end_s, n_c, first escape times (s), Φ_s, τ_m."""
    from server.twin_worker import rdf_range
    from twin.frames import FrameFile
    from twin.observables import EscapeTracker, LayerObservables, MeltingDetector

    obs = tracker = detector = None
    first, phi, t, tau = [], None, None, None
    for frame in FrameFile(path):
        if obs is None:
            obs = LayerObservables(side=frame.side, box=frame.box, r_max=rdf_range(frame.side, frame.box))
            tracker, detector = EscapeTracker(side=frame.side), MeltingDetector()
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
    from server.sweep import run_files

    if not names:
        raise SystemExit("sweep_frames: give one or more sweep names")
    settings = load_settings()
    store = Store(make_engine(settings.resolved_database_url))
    for name in names:
        _, runs = load(store, name)
        for r in sorted(runs, key=lambda r: (r["gamma_f"], r["realization"])):
            if r["status"] == "completed":
                continue
            frames, _ = run_files(settings.data_dir, name, r["id"])
            head = f"{name} run {r['id']} Γ_f {r['gamma_f']:g} real. {r['realization']} ({r['status']})"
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
