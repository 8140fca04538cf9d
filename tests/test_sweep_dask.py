"""The CI-sized sweep through Dask's LocalCluster with the real twin: two Γ_f, two realizations, a
6 × 6 lattice, fractions of a second each. Every run ends stored in the service's tables; a second
start skips them all; a running run's data is in the store while it runs; a sweep stopped mid-run
leaves its run interrupted with what it reached and a checkpoint, and the next start resumes it: the
stored series and escapes are those of the frame file's trajectory, every frame once (replayed before
the checkpoint, computed live after it), and equal to those of an uninterrupted run of the same seed;
carried to another data folder without its frame file, it resumes from the checkpoint's observer state;
imported into another store under a new id, it resumes there.
tools/melting_report.py turns the stored sweep into its report."""

import re
import threading
import time

import numpy as np
import pytest

from server.database import make_engine, migrate
from server.store import Store
from server.sweep import (
    SweepControl,
    SweepSpec,
    carry_sweep,
    checkpoint_time,
    close_client,
    plan_sweep,
    run_files,
    run_sweep,
    sweep_client,
    sweep_runs,
)
from server.sweep_import import import_sweep
from server.twin_worker import rdf_range
from twin.frames import FrameFile, load_checkpoint, save_checkpoint
from twin.observables import EscapeTracker, LayerObservables

pytestmark = pytest.mark.slow

DURATION_S = 0.3
CI = dict(gamma_f=(3.8, 4.6), realizations=2, lattice=6, duration_s=DURATION_S)


@pytest.fixture(scope="module")
def client():
    c = sweep_client(workers=2)
    yield c
    close_client(c)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sweep")
    engine = make_engine(f"sqlite:///{folder / 'shakelab.db'}")
    migrate(engine)
    store = Store(engine, flush_interval_s=0.05)
    store.start()
    yield store, folder
    store.close()


def _series(store, run_id, name):
    s = store.read_series(run_id, name)
    return s.t, s.v


@pytest.fixture(scope="module")
def ci_sweep(client, world):
    store, folder = world
    spec = SweepSpec(**CI)
    outcome = run_sweep(store, spec, folder, client, progress=False)
    return spec, outcome


def test_ci_sweep_stores_every_run(ci_sweep, world):
    store, _ = world
    spec, outcome = ci_sweep
    assert outcome.planned == 4 and outcome.skipped == [] and outcome.resumed == []
    assert sorted(outcome.finished.values()) == ["completed"] * 4, outcome.finished
    n_frames = int(round(DURATION_S * 30)) + 1  # 30 frames/s and the frame at t = 0
    for run, detail in sweep_runs(store, spec.sweep_name):
        assert run.status == "completed", run.error
        assert run.lattice == 6 and run.duration == DURATION_S
        t, phi = _series(store, run.id, "phi_s")
        assert t.size == n_frames and np.all(np.diff(t) > 0)
        assert t[0] == 0.0 and t[-1] == pytest.approx(DURATION_S, abs=1e-4)
        assert phi[0] == 1.0, "the study's initial lattice is a perfect crystal"
        assert np.all((phi >= 0) & (phi <= 1))
        assert len(store.read_frames(run.id)) == n_frames
        assert store.read_rdf(run.id), "g(r) snapshots are stored"
        assert run.tau_m_s is None and run.tau_m_censored and run.tau_m_lower_s == pytest.approx(
            DURATION_S, abs=1e-3), "0.3 s cannot melt the crystal: τ_m is a lower bound"
        assert run.progress["t_s"] == pytest.approx(DURATION_S, abs=1e-4)
        assert detail["realization"] in (0, 1)
    seeds = {r.seed for r, _ in sweep_runs(store, spec.sweep_name)}
    assert len(seeds) == 4


def test_second_start_skips_completed_runs(ci_sweep, client, world):
    store, folder = world
    spec, first = ci_sweep
    counts = {r: store.count_samples(r, "phi_s") for r in first.finished}
    again = run_sweep(store, spec, folder, client, progress=False)
    assert sorted(again.skipped) == sorted(first.finished) and again.finished == {}
    assert {r: store.count_samples(r, "phi_s") for r in first.finished} == counts


# long enough that the stop (seen by the task within ~0.3 s of wall time) lands mid-run: the 6 × 6
# twin now runs near real time on one core, so 1 s of it could end before the stop
LONG_S = 3.0


def _long(name):
    return SweepSpec(gamma_f=(CI["gamma_f"][0],), realizations=1, lattice=6, duration_s=LONG_S, name=name)


def _uninterrupted(store, folder, client):
    """The reference run (computed once, skipped by later starts)."""
    reference = _long("uninterrupted")
    run_sweep(store, reference, folder, client, progress=False)
    (run, _), = sweep_runs(store, "uninterrupted")
    assert run.status == "completed", run.error
    return run


def _stopped_mid_run(store, folder, client, resumable):
    """Start ``resumable``, wait until its running run has stored Φ_s samples, stop the sweep; returns
    (run id, the Φ_s stored while it ran)."""
    control = SweepControl()
    box = {}

    def first_start():
        box["outcome"] = run_sweep(store, resumable, folder, client, progress=False, control=control)

    worker = threading.Thread(target=first_start)
    worker.start()
    run_id = live = None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and live is None:
        runs = sweep_runs(store, resumable.sweep_name)
        if runs:
            run_id = runs[0][0].id
            run = store.get_run(run_id)
            # the running run's data reaches the store as it goes, not only when the run ends
            if run.status == "running" and store.count_samples(run_id, "phi_s") > 1:
                live = store.read_series(run_id, "phi_s")
        time.sleep(0.05)
    control.stop()
    worker.join(timeout=120)
    assert not worker.is_alive()
    assert live is not None, "no Φ_s sample of the running run was stored before it ended"
    assert box["outcome"].finished == {run_id: "interrupted"}
    run = store.get_run(run_id)
    assert run.status == "interrupted" and "resume" in run.error
    return run_id, live


def test_stopped_sweep_resumes_from_its_checkpoint(client, world, tool_script):
    store, folder = world
    ref = _uninterrupted(store, folder, client)
    resumable = _long("stop-and-resume")  # same parameters, another name: the same seed
    run_id, live = _stopped_mid_run(store, folder, client, resumable)
    frames_path, checkpoint = run_files(folder, "stop-and-resume", run_id)
    reached = checkpoint_time(checkpoint)
    assert reached is not None and 0.0 < reached < LONG_S, reached
    # the stopped run keeps what it reached, each frame once, in order
    t_stopped = store.read_series(run_id, "phi_s").t
    np.testing.assert_array_equal(t_stopped, FrameFile(frames_path).times())
    np.testing.assert_array_equal(live.t, t_stopped[:live.t.size])

    second = run_sweep(store, resumable, folder, client, progress=False)
    assert second.resumed == [run_id] and second.finished == {run_id: "completed"}
    notes = [e.detail["text"] for e in store.read_events(run_id) if e.kind == "note"]
    assert len(notes) == 2 and notes[1] == f"resumed from its checkpoint at t = {reached:.4f} s"
    assert re.fullmatch(rf"stopped at t = {reached:.4f} s after [\d.]+ s of wall time", notes[0]), notes[0]
    # the report reads them back: the run's wall time is that of its two parts
    report = tool_script("melting_report")
    (resumed,), (whole,) = report.load(store, "stop-and-resume")[1], report.load(store, "uninterrupted")[1]
    assert resumed["resumed_from_s"] == pytest.approx(reached, abs=1e-4) and resumed["parts"] == 2
    run = store.get_run(run_id)
    last_part = (run.ended_at - run.started_at).total_seconds()
    assert resumed["wall_s"] == pytest.approx(float(notes[0].split(" after ")[1].split()[0]) + last_part)
    assert whole["resumed_from_s"] is None and whole["parts"] == 1
    # the stored run is the trajectory in its frame file, every frame once: replayed up to the
    # checkpoint, computed live after it
    frames = FrameFile(frames_path)
    n = int(round(LONG_S * 30)) + 1
    assert len(frames) == n
    obs = LayerObservables(side=frames.side, box=frames.box, r_max=rdf_range(frames.side, frames.box))
    tracker = EscapeTracker(side=frames.side)
    phi, n_c, escapes = [], [], []
    for fr in frames:
        phi.append(obs.compute(fr).phi_s)
        escapes += [(e.t_s, e.cube) for e in tracker.update(fr)]
        n_c.append(tracker.n_c)
    t, v = _series(store, run_id, "phi_s")
    np.testing.assert_array_equal(t, frames.times())
    np.testing.assert_array_equal(v, phi)
    np.testing.assert_array_equal(_series(store, run_id, "n_c")[1], n_c)
    stored = [(e.t_s, e.detail["cube"]) for e in store.read_events(run_id) if e.kind == "cube_escaped"]
    assert escapes == stored
    assert [f.k for f in store.read_frames(run_id)] == list(range(n))
    # and the engine continues the identical trajectory, so the run equals the uninterrupted one
    assert ref.seed == store.get_run(run_id).seed
    for name in ("phi_s", "n_c"):
        np.testing.assert_array_equal(_series(store, run_id, name)[1], _series(store, ref.id, name)[1])
    assert stored == [(e.t_s, e.detail["cube"]) for e in store.read_events(ref.id)
                      if e.kind == "cube_escaped"]


def test_a_sweep_carried_without_its_frame_files_resumes_from_the_checkpoints_state(client, world, tmp_path):
    """A stopped sweep carried to another data folder (another machine, a later session) without its
    frame files (a long 30 × 30 run's is ~30 times its checkpoint) by ``carry_sweep``: the next start
    there restores the observers from the checkpoint and keeps what was stored, and the run ends equal
    to an uninterrupted one — except for what the test slipped into the checkpoint's observer state (no
    cube escapes and nothing melts in 3 s of this small scene, so that is how the test sees the state
    restored)."""
    store, folder = world
    ref = _uninterrupted(store, folder, client)
    carried = _long("carried")
    run_id, _ = _stopped_mid_run(store, folder, client, carried)
    frames_path, checkpoint = run_files(folder, "carried", run_id)
    reached = checkpoint_time(checkpoint)
    observed = len(FrameFile(frames_path))
    stored = store.read_series(run_id, "phi_s").t
    meta, arrays = load_checkpoint(checkpoint)
    assert stored.size == observed == arrays["observed_frames"][0] == arrays["frames_written"][0]
    assert arrays["tracker_t_last"][0] == stored[-1] == arrays["melting_t_last"][0]
    assert arrays["tracker_escape_cube"].size == 0 and np.isnan(arrays["melting_value"][0])
    # cube 0 escaped at the last observed frame, and the layer melted at 0.1 s
    arrays["tracker_escape_cube"], arrays["tracker_escape_t"] = np.array([0]), stored[-1:]
    arrays["tracker_ever"][0] = True
    arrays["melting_value"] = np.array([0.1])
    save_checkpoint(checkpoint, meta, arrays)
    # a task killed outright leaves data past its last checkpoint: the resume trims it
    store.append_samples(run_id, "phi_s", [reached + 0.5], [0.5])
    store.add_event(run_id, reached + 0.5, "cube_escaped", {"cube": 0, "n_c": 99}, "twin")
    elsewhere = tmp_path / "elsewhere"
    carry_sweep(store, "carried", folder, elsewhere)
    assert not run_files(elsewhere, "carried", run_id)[0].exists()
    there = Store(make_engine(f"sqlite:///{elsewhere / 'shakelab.db'}"), flush_interval_s=0.05)
    there.start()
    try:
        second = run_sweep(there, carried, elsewhere, client, progress=False)
        assert second.resumed == [run_id] and second.finished == {run_id: "completed"}
        run = there.get_run(run_id)
        notes = [e.detail["text"] for e in there.read_events(run_id) if e.kind == "note"]
        assert len(notes) == 2 and notes[0].startswith(f"stopped at t = {reached:.4f} s after ")
        assert notes[1].startswith(f"resumed from its checkpoint at t = {reached:.4f} s, without its frame")
        for name in ("phi_s", "n_c", "gamma"):
            t, v = _series(there, run_id, name)
            t_ref, v_ref = _series(store, ref.id, name)
            np.testing.assert_array_equal(t, t_ref)
            np.testing.assert_array_equal(v, v_ref + (name == "n_c") * (t > stored[-1]))

        def escapes(st, r):
            return [(e.t_s, e.detail["cube"]) for e in st.read_events(r) if e.kind == "cube_escaped"]

        assert escapes(there, run_id) == escapes(store, ref.id)
        assert run.n_escaped == ref.n_escaped == len(escapes(store, ref.id))  # slipped in: no event
        assert ref.tau_m_censored and (run.tau_m_s, run.tau_m_censored) == (0.1, False)
        assert [g.t_s for g in there.read_rdf(run_id)] == [g.t_s for g in store.read_rdf(ref.id)]
        assert [f.k for f in there.read_frames(run_id)] == list(range(observed)), "no frames after it"
        assert not run_files(elsewhere, "carried", run_id)[0].exists()
    finally:
        there.close()
    assert store.get_run(run_id).status == "interrupted", "the carried-from store is left as it was"


def test_a_stopped_run_imported_into_another_store_resumes_there_under_its_new_id(client, world, tmp_path):
    """The way back from a carry: a stopped run and a completed one gathered into a store that already
    holds other runs (so their ids change, and with them the checkpoint's name) by ``import_sweep``;
    the stopped one resumes there from its checkpoint and ends equal to the uninterrupted run."""
    store, folder = world
    ref = _uninterrupted(store, folder, client)
    spec = _long("gathered")
    run_id, _ = _stopped_mid_run(store, folder, client, spec)
    reached = checkpoint_time(run_files(folder, "gathered", run_id)[1])
    here = tmp_path / "here"
    here.mkdir()
    engine = make_engine(f"sqlite:///{here / 'shakelab.db'}")
    migrate(engine)
    other = Store(engine, flush_interval_s=0.05)
    other.start()
    try:
        # as many runs as the source's ids go: the imported ones land past them
        plan_sweep(other, SweepSpec(gamma_f=tuple(3.0 + 0.01 * k for k in range(run_id)), realizations=1,
                                    lattice=6, duration_s=0.1))
        (whole,) = import_sweep(other, here, folder, "uninterrupted")
        (stopped,) = import_sweep(other, here, folder, "gathered")
        assert whole.imported and stopped.imported and stopped.run_id not in (run_id, ref.id)
        assert checkpoint_time(run_files(here, "gathered", stopped.run_id)[1]) == reached
        copied = other.get_run(whole.run_id)
        assert (copied.status, copied.tau_m_censored, copied.n_escaped) == ("completed", True, ref.n_escaped)
        np.testing.assert_array_equal(_series(other, whole.run_id, "phi_s")[1],
                                      _series(store, ref.id, "phi_s")[1])
        second = run_sweep(other, spec, here, client, progress=False)
        assert second.resumed == [stopped.run_id] and second.finished == {stopped.run_id: "completed"}
        for name in ("phi_s", "n_c", "gamma"):
            t, v = _series(other, stopped.run_id, name)
            t_ref, v_ref = _series(store, ref.id, name)
            np.testing.assert_array_equal(t, t_ref)
            np.testing.assert_array_equal(v, v_ref)

        def escapes(st, r):
            return [(e.t_s, e.detail["cube"]) for e in st.read_events(r) if e.kind == "cube_escaped"]

        assert escapes(other, stopped.run_id) == escapes(store, ref.id)
    finally:
        other.close()
    assert store.get_run(run_id).status == "interrupted", "the folder gathered from is left as it was"


def test_the_report_is_generated_from_the_stored_sweep(ci_sweep, world, tmp_path, tool_script):
    from server.sweep import plan_sweep

    store, folder = world
    spec, outcome = ci_sweep
    report = tool_script("melting_report")
    url = f"sqlite:///{folder / 'shakelab.db'}"
    out, figures = tmp_path / "melting.md", tmp_path / "figures"
    assert report.main(["--sweep", spec.sweep_name, "--database-url", url, "--out", str(out),
                        "--figures", str(figures)]) == 0
    text = out.read_text()
    rows = re.findall(r"^\| (\d+) \| ([\d.]+) \| \d \| \d+ \| 6 \| standard \| 0\.3 \| completed \| "
                      r"> 0\.30 \(censored\) \|", text, flags=re.M)
    assert sorted(int(r) for r, _ in rows) == sorted(outcome.finished), "one table row per stored run"
    assert {float(g) for _, g in rows} == set(CI["gamma_f"])
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    assert links and all((out.parent / link).is_file() for link in links), links
    # a curve is one lattice, model, preset and material set: a sweep that differs is refused by name
    plan_sweep(store, SweepSpec(gamma_f=(4.0,), realizations=1, lattice=8, duration_s=DURATION_S,
                                name="other-lattice"))
    with pytest.raises(SystemExit, match="differs from .* in lattice"):
        report.main(["--sweep", spec.sweep_name, "other-lattice", "--database-url", url,
                     "--out", str(tmp_path / "refused.md"), "--figures", str(figures)])


def test_sweep_frames_replays_a_run_as_the_worker_stored_it(ci_sweep, world, tool_script):
    store, folder = world
    spec, outcome = ci_sweep
    replay = tool_script("sweep_frames").replay
    for run_id in outcome.finished:
        got = replay(run_files(folder, spec.sweep_name, run_id)[0])
        t, phi = _series(store, run_id, "phi_s")
        assert got["t_end_s"] == t[-1] and got["phi_s"] == phi[-1]
        assert got["n_c"] == store.get_run(run_id).n_escaped
        escapes = sorted(e.t_s for e in store.read_events(run_id) if e.kind == "cube_escaped")
        assert got["first_s"] == escapes[:6]


def test_escape_sites_rings_count_the_lattice_from_its_walls(tool_script):
    from collections import Counter

    module = tool_script("escape_sites")
    n = 16
    rings = Counter(module.ring(c, n) for c in range(n * n))
    assert rings == {k: 4 * (n - 2 * k - 1) for k in range(n // 2)}, "ring k holds 4 (N − 2k − 1) sites"
    assert module.ring(0, n) == module.ring(n - 1, n) == module.ring(n * n - 1, n) == 0
    assert module.ring(n + 1, n) == 1 and module.ring(7 * n + 7, n) == 7


def test_the_report_counts_a_stopped_run_as_censored_where_it_stopped(tool_script):
    report = tool_script("melting_report")

    def run(status, phi, escapes=(), tau_m=None):
        t = np.arange(len(phi)) * 0.5
        return {"status": status, "gamma_f": 3.3, "t": t, "phi": np.array(phi, dtype=float),
                "duration": 220.0,
                "tau_m": tau_m, "tau_lower": None if tau_m else 220.0,
                "escapes": list(escapes), "covered_s": 220.0, "counts": status == "completed"}

    solid = run("interrupted", [0.95] * 21, escapes=(3.0, 9.0, 12.0))  # stopped at 10 s
    cut_short = run("interrupted", [0.9] * 10 + [0.1] * 3)  # liquid from 5 s, the 2 s hold unfinished
    melted = run("completed", [0.9] * 4 + [0.1] * 6, tau_m=2.0)
    failed = run("failed", [0.9] * 4)
    never_ran = run("interrupted", [1.0])  # stopped at t = 0 s: watched for no time, so no bound
    runs = [solid, cut_short, melted, failed, never_ran]
    g, tau, cens = report.melting_points(runs, None)
    assert tau.tolist() == [2.0] and cens.tolist() == [False], "by default only completed runs count"
    assert report.count_stopped(runs) == 2
    g, tau, cens, seen = report.melting_points(runs, None, horizons=True)
    assert tau.tolist() == [10.0, 5.0, 2.0] and cens.tolist() == [True, True, False]
    assert seen.tolist() == [10.0, 6.0, 220.0]
    # N_c: escapes up to the stop count, later ones (stored past the stop) do not
    _, tau1, cens1 = report.melting_points(runs, 2)
    assert tau1.tolist() == [9.0, 6.0, 220.0] and cens1.tolist() == [False, True, True]
