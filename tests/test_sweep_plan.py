"""Sweep planning without running anything: the Γ_f grid, the spec's checks, runs created once in the
service's store (and grown, never duplicated), storing a task's result, clearing a rerun's data, and
the command line's plan-only and error paths."""

import json
import os

import numpy as np
import pytest

from server.cli import main
from server.database import make_engine, migrate
from server.store import Store
from server.sweep import (
    SweepError,
    SweepSpec,
    clear_run_data,
    parse_gamma_f,
    plan_sweep,
    run_files,
    run_sweep,
    store_parts,
    store_result,
    stored_spec,
    sweep_runs,
    sweep_summary,
    trim_run_data,
)


@pytest.fixture
def store(tmp_path):
    engine = make_engine(f"sqlite:///{tmp_path / 'sweep.db'}")
    migrate(engine)
    s = Store(engine)
    yield s
    s.close()


def test_range_includes_its_stop_and_rounds_away_float_noise():
    values = parse_gamma_f("3.3:4.5:0.15")
    assert len(values) == 9
    assert values[0] == 3.3 and values[-1] == 4.5 and values[2] == 3.6
    assert parse_gamma_f("4.0, 3.5,3.5") == (3.5, 4.0)


@pytest.mark.parametrize(("text", "says"), [
    ("3.3:4.5:0", "step must be > 0"),
    ("4.5:3.3:0.1", "stop must not be below start"),
    ("3.3:4.5", "three numbers"),
    ("a,b", "not numbers"),
    ("3.0,13.0", "0 < Γ_f ≤ 12"),
    ("0:6:0.001", "at most"),
    ("", "empty"),
])
def test_bad_ranges_say_what_is_wrong(text, says):
    with pytest.raises(SweepError, match="gamma_f") as err:
        parse_gamma_f(text)
    assert says in str(err.value)


@pytest.mark.parametrize(("over", "field"), [
    ({"lattice": 1}, "lattice"), ({"realizations": 0}, "realizations"), ({"duration_s": 0.0}, "duration"),
    ({"model": "sphere"}, "model"), ({"preset": "turbo"}, "preset"), ({"f_hz": 0.1}, "f_hz"),
    ({"materials": {"stiffness": 1.0}}, "materials"), ({"materials": {"friction_cube": -1}}, "friction_cube"),
    ({"name": "a b"}, "name"),
])
def test_spec_refuses_bad_values_by_name(over, field):
    with pytest.raises(SweepError, match=field):
        SweepSpec(**{"gamma_f": (3.5,), **over})


def test_plan_creates_each_run_once_and_grows(store):
    spec = SweepSpec(gamma_f=(3.5, 4.0), realizations=2, lattice=6, duration_s=0.5)
    first = plan_sweep(store, spec)
    assert len(first) == 4 and all(p.status == "queued" for p in first)
    assert len({p.seed for p in first}) == 4, "every realization needs its own initial state"
    again = plan_sweep(store, spec)
    assert [p.run_id for p in again] == [p.run_id for p in first]
    bigger = SweepSpec(gamma_f=(3.5, 4.0, 4.5), realizations=3, lattice=6, duration_s=0.5)
    assert bigger.sweep_name == spec.sweep_name  # Γ_f and realizations are not the sweep's identity
    grown = plan_sweep(store, bigger)
    assert len(grown) == 9
    assert {p.run_id for p in first} <= {p.run_id for p in grown}
    assert len(sweep_runs(store, spec.sweep_name)) == 9
    run = store.get_run(first[0].run_id)
    assert (run.kind, run.lattice, run.duration, run.f_hz, run.prep_s) == ("twin", 6, 0.5, 60.0, 0.0)
    assert run.protocol["segments"][0]["gamma"] == 3.5
    back = stored_spec(store, spec.sweep_name)
    assert back.gamma_f == (3.5, 4.0, 4.5) and back.realizations == 3 and back.identity() == spec.identity()


def test_stop_after_escapes_is_part_of_the_identity_only_when_set_and_is_checked():
    plain = SweepSpec(gamma_f=(3.5,), lattice=6)
    assert "stop_after_escapes" not in plain.identity()
    six = SweepSpec(gamma_f=(3.5,), lattice=6, stop_after_escapes=6)
    assert six.identity()["stop_after_escapes"] == 6 and six.sweep_name != plain.sweep_name
    for bad in (-1, 901, 2.5, True):
        with pytest.raises(SweepError, match="stop_after_escapes=.*allowed 0 \\(never\\) … 900"):
            SweepSpec(gamma_f=(3.5,), lattice=6, stop_after_escapes=bad)


def test_stop_when_melted_is_part_of_the_identity_only_when_set(store):
    plain = SweepSpec(gamma_f=(3.5,), lattice=6)
    assert "stop_when_melted" not in plain.identity()  # sweeps stored before the option keep their name
    until = SweepSpec(gamma_f=(3.5,), lattice=6, stop_when_melted=True)
    assert until.identity()["stop_when_melted"] is True and until.sweep_name != plain.sweep_name
    plan_sweep(store, until)
    assert stored_spec(store, until.sweep_name).stop_when_melted is True
    with pytest.raises(SweepError, match="stop_when_melted"):
        SweepSpec(gamma_f=(3.5,), stop_when_melted="yes")


def test_after_melted_is_part_of_the_identity_only_when_set_and_only_with_stop_when_melted(store):
    until = SweepSpec(gamma_f=(3.5,), lattice=6, stop_when_melted=True)
    assert "after_melted_s" not in until.identity()  # sweeps stored before the option keep their name
    on = SweepSpec(gamma_f=(3.5,), lattice=6, stop_when_melted=True, after_melted_s=8)
    assert on.identity()["after_melted_s"] == 8.0 and on.sweep_name != until.sweep_name
    plan_sweep(store, on)
    assert stored_spec(store, on.sweep_name).after_melted_s == 8.0
    with pytest.raises(SweepError, match="only with stop_when_melted"):
        SweepSpec(gamma_f=(3.5,), after_melted_s=8)
    for bad in (-1.0, float("inf"), "8"):
        with pytest.raises(SweepError, match=r"after_melted_s=.*allowed 0 … 3600 s"):
            SweepSpec(gamma_f=(3.5,), stop_when_melted=True, after_melted_s=bad)


def test_same_name_with_other_parameters_is_refused(store):
    plan_sweep(store, SweepSpec(gamma_f=(3.5,), realizations=1, lattice=6, duration_s=0.5, name="mine"))
    with pytest.raises(SweepError, match="lattice: 6 here, 8 asked"):
        plan_sweep(store, SweepSpec(gamma_f=(3.5,), realizations=1, lattice=8, duration_s=0.5, name="mine"))


def test_the_box_margin_reaches_the_twin_and_keeps_old_identities(store, tmp_path):
    from server.sweep import run_point, task_spec
    from twin.frames import FrameFile

    assert "margin" not in SweepSpec(gamma_f=(3.5,)).identity(), "stored sweeps keep their names"
    assert SweepSpec(gamma_f=(3.5,), margin=0.16).sweep_name != SweepSpec(gamma_f=(3.5,)).sweep_name
    with pytest.raises(SweepError, match="does not fit the box"):
        SweepSpec(gamma_f=(3.5,), margin=0.001)
    with pytest.raises(SweepError, match="allowed 0 … 10"):
        SweepSpec(gamma_f=(3.5,), margin=float("nan"))
    spec = SweepSpec(gamma_f=(3.5,), realizations=1, lattice=4, duration_s=0.04, margin=1.5)
    planned = plan_sweep(store, spec)[0]
    result = run_point(task_spec(spec, planned, tmp_path))
    assert result["status"] == "completed", result["error"]
    frames = FrameFile(result["frames_path"])
    np.testing.assert_allclose(frames.box, (5.5 * frames.side, 5.5 * frames.side))


def _result(run_id, status="completed"):
    t = np.arange(5) / 30.0
    return {"run_id": run_id, "status": status, "error": None,
            "tau_m": {"value_s": None, "censored": True, "lower_bound_s": 0.13},
            "parts": {"samples:phi_s": list(zip(t, [1.0, 1.0, 0.9, 0.8, 0.8], strict=True)),
                      "samples:n_c": list(zip(t, [0, 0, 1, 1, 2.0], strict=True)),
                      "events": [(0.07, "cube_escaped", {"cube": 3, "n_c": 1}),
                                 (0.13, "cube_escaped", {"cube": 5, "n_c": 2})],
                      "rdf": [(0.0, np.linspace(0, 1e-2, 4).tolist(), [1.0] * 4)],
                      "frames": [(k, float(t[k])) for k in range(5)]},
            "frames_path": "/nowhere/run.frames",
            "progress": {"t_s": 0.13, "t_end_s": 0.13, "rtf": 0.1, "eta_s": 0.0}}


def test_store_result_then_clear_keeps_only_the_membership(store):
    spec = SweepSpec(gamma_f=(3.5,), realizations=1, lattice=6, duration_s=0.13)
    run_id = plan_sweep(store, spec)[0].run_id
    assert store_result(store, _result(run_id)) == "completed"
    run = store.get_run(run_id)
    assert (run.status, run.n_escaped, run.tau_m_censored, run.tau_m_lower_s) == ("completed", 2, True, 0.13)
    assert store.count_samples(run_id, "phi_s") == 5
    assert len(store.read_frames(run_id)) == 5 and len(store.read_rdf(run_id)) == 1
    assert [e.kind for e in store.read_events(run_id)] == ["sweep", "cube_escaped", "cube_escaped"]
    clear_run_data(store, run_id)
    assert store.count_samples(run_id, "phi_s") == 0 and store.read_frames(run_id) == []
    assert [e.kind for e in store.read_events(run_id)] == ["sweep"]


def test_trim_keeps_what_a_checkpoint_had_observed_and_the_untimed_events(store):
    """A run resumed from its checkpoint's state keeps its data up to the checkpoint's last frame; what
    a task killed outright stored after it goes (the resumed run sends it again)."""
    spec = SweepSpec(gamma_f=(3.5,), realizations=1, lattice=6, duration_s=0.13)
    run_id = plan_sweep(store, spec)[0].run_id
    assert store_result(store, _result(run_id)) == "completed"  # frames at k/30 s, k = 0 … 4
    store.append_samples(run_id, "gamma", np.arange(5) / 30.0, np.linspace(3.5, 3.6, 5))  # one chunk
    store.add_event(run_id, 0.05, "melted", {"tau_m_s": 0.05, "confirmed_at_s": 0.12}, "twin")
    store.add_event(run_id, None, "preset", {"preset": "standard"}, "twin")
    trim_run_data(store, run_id, 2 / 30.0, 3)
    np.testing.assert_array_equal(store.read_series(run_id, "phi_s").t, np.arange(3) / 30.0)
    gamma = store.read_series(run_id, "gamma")
    np.testing.assert_array_equal(gamma.t, np.arange(3) / 30.0)
    np.testing.assert_array_equal(gamma.v, np.linspace(3.5, 3.6, 5)[:3])
    assert [f.k for f in store.read_frames(run_id)] == [0, 1, 2]
    # the escape at 0.07 s and the melting confirmed at 0.12 s come again from the resumed run
    assert [(e.kind, e.t_s) for e in store.read_events(run_id)] == [("sweep", None), ("preset", None)]
    assert [r.t_s for r in store.read_rdf(run_id)] == [0.0]


def test_a_checkpoint_that_cannot_be_continued_fails_its_run_and_keeps_its_data(store, tmp_path):
    """A checkpoint from before the observers' state was saved with it, whose frame file is gone."""
    from twin.frames import save_checkpoint

    spec = SweepSpec(gamma_f=(3.5,), realizations=1, lattice=6, duration_s=0.13)
    run_id = plan_sweep(store, spec)[0].run_id
    store_result(store, _result(run_id, status="aborted"))
    _, checkpoint = run_files(tmp_path, spec.sweep_name, run_id)
    save_checkpoint(checkpoint, {}, {"frames_written": np.array([5]), "step": np.array([100])})
    outcome = run_sweep(store, spec, tmp_path, client=None, progress=False)  # nothing to hand out
    assert outcome.finished == {run_id: "failed"} and outcome.resumed == []
    run = store.get_run(run_id)
    assert run.status == "failed"
    assert "holds 0 of the 5 frames" in run.error and "delete the checkpoint" in run.error
    assert store.count_samples(run_id, "phi_s") == 5


def test_data_streamed_while_running_is_stored_once_with_the_result(store):
    spec = SweepSpec(gamma_f=(3.5,), realizations=1, lattice=6, duration_s=0.13)
    run_id = plan_sweep(store, spec)[0].run_id
    full = _result(run_id)
    parts = full["parts"]
    stored = {}
    # messages as a task sends them: the first two frames (and the escape at 0.07 s), then, after one
    # that never came, frames 4 and 5
    first = {part: [0, items[:1 if part == "events" else 2]] for part, items in parts.items()}
    assert store_parts(store, run_id, first, stored, full["frames_path"]) == 1
    store.flush()
    assert store.count_samples(run_id, "phi_s") == 2 and len(store.read_frames(run_id)) == 2
    late = {part: [3, items[3:]] for part, items in parts.items() if part != "events"}
    assert store_parts(store, run_id, late, stored, full["frames_path"]) == 0
    assert stored["samples:phi_s"] == 2, "a part after a gap waits for the result"
    assert store_result(store, full, stored) == "completed"
    phi = store.read_series(run_id, "phi_s")
    np.testing.assert_array_equal(phi.t, np.arange(5) / 30.0)
    np.testing.assert_array_equal(phi.v, [1.0, 1.0, 0.9, 0.8, 0.8])
    assert [f.k for f in store.read_frames(run_id)] == list(range(5))
    assert [e.t_s for e in store.read_events(run_id) if e.kind == "cube_escaped"] == [0.07, 0.13]
    assert len(store.read_rdf(run_id)) == 1 and store.get_run(run_id).n_escaped == 2


def test_a_stopped_task_is_left_interrupted_with_what_it_reached(store):
    spec = SweepSpec(gamma_f=(3.5,), realizations=1, lattice=6, duration_s=0.13)
    run_id = plan_sweep(store, spec)[0].run_id
    assert store_result(store, _result(run_id, status="aborted")) == "interrupted"
    run = store.get_run(run_id)
    assert run.status == "interrupted" and "resume" in run.error
    assert run.tau_m_lower_s is None, "an interrupted run has no τ_m"
    assert store.count_samples(run_id, "phi_s") == 5
    assert sweep_summary(store, spec.sweep_name)["counts"] == {"interrupted": 1}


def test_a_run_stopped_twice_has_its_three_parts_wall_time_in_the_report(store, tool_script):
    from datetime import timedelta

    from server.database import utcnow

    spec = SweepSpec(gamma_f=(3.5,), realizations=1, lattice=6, duration_s=0.13)
    run_id = plan_sweep(store, spec)[0].run_id
    report = tool_script("melting_report")
    for part, (status, resumed_from) in enumerate((("aborted", None), ("aborted", 0.05), ("completed", 0.1))):
        if part:
            clear_run_data(store, run_id, keep_notes=True)  # as a resume that replays the frame file
        store.set_run(run_id, started_at=utcnow() - timedelta(seconds=100 * (part + 1)))
        result = _result(run_id, status=status)
        result["resumed_from_s"] = resumed_from
        store_result(store, result)
        store.flush()
        (run,) = report.load(store, spec.sweep_name)[1]
        # each part took 100 s (part + 1) of wall time; a stopped run's last part is its last note
        assert run["parts"] == part + 1 and run["wall_s"] == pytest.approx(sum(100 * (k + 1) for k in
                                                                               range(part + 1)), abs=5)
    notes = [e.detail["text"] for e in store.read_events(run_id) if e.kind == "note"]
    assert [n.split(" after ")[0].split(",")[0] for n in notes] == [
        "stopped at t = 0.1300 s", "resumed from its checkpoint at t = 0.0500 s", "stopped at t = 0.1300 s",
        "resumed from its checkpoint at t = 0.1000 s"]


def test_cli_plans_and_reports_bad_flags(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(tmp_path))
    monkeypatch.delenv("SHAKELAB_DATABASE_URL", raising=False)
    assert main(["sweep", "--gamma-f", "3.5:4.0:0.25", "--realizations", "2", "--lattice", "6",
                 "--duration", "1", "--material", "friction_cube=0.235", "--plan-only"]) == 0
    planned = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert len(planned["run_ids"]) == 6
    assert main(["sweep", "--list"]) == 0
    assert f"{planned['name']}: lattice 6" in capsys.readouterr().out
    assert main(["sweep", "--gamma-f", "3.5:3.0:0.1"]) == 2
    assert "stop must not be below start" in capsys.readouterr().err
    assert main(["sweep", "--gamma-f", "3.5", "--material", "friction_cube"]) == 2
    assert "FIELD=VALUE" in capsys.readouterr().err
    assert main(["sweep", "--resume", "nope"]) == 2
    assert planned["name"] in capsys.readouterr().err  # the known sweeps are listed


def test_carry_copies_the_store_and_the_pending_checkpoints_without_frames(tmp_path, monkeypatch, capsys):
    from server.sweep import _claim
    from twin.frames import save_checkpoint

    data = tmp_path / "data"
    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(data))
    monkeypatch.delenv("SHAKELAB_DATABASE_URL", raising=False)
    assert main(["sweep", "--gamma-f", "3.5,4.0", "--realizations", "1", "--lattice", "6",
                 "--duration", "0.13", "--name", "long", "--plan-only"]) == 0
    done_id, stopped_id = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["run_ids"]
    engine = make_engine(f"sqlite:///{data / 'shakelab.db'}")
    store = Store(engine)
    try:
        store_result(store, _result(done_id))
        store_result(store, _result(stopped_id, status="aborted"))
        store.flush()
        for run_id in (done_id, stopped_id):
            frames, checkpoint = run_files(data, "long", run_id)
            save_checkpoint(checkpoint, {"run": run_id}, {"step": np.array([run_id])})
            frames.write_bytes(b"frames")
        lock = _claim(data, "long", stopped_id)  # the sweep still running
        try:
            assert main(["sweep", "--carry", "long", "--to", str(tmp_path / "busy")]) == 2
            assert f"run {stopped_id} of 'long' is running; stop the sweep first" in capsys.readouterr().err
        finally:
            os.close(lock)
        to = tmp_path / "carried"
        assert main(["sweep", "--carry", "long", "--to", str(to)]) == 0
        assert "1 checkpoints" in capsys.readouterr().out
    finally:
        store.close()
    assert sorted(p.name for p in (to / "sweeps" / "long").iterdir()) == [f"run-{stopped_id}.checkpoint"]
    assert (to / "sweeps" / "long" / f"run-{stopped_id}.checkpoint").read_bytes() == run_files(
        data, "long", stopped_id)[1].read_bytes()
    copy = Store(make_engine(f"sqlite:///{to / 'shakelab.db'}"))
    try:
        assert {r.id: r.status for r, _ in sweep_runs(copy, "long")} == {done_id: "completed",
                                                                         stopped_id: "interrupted"}
        assert copy.count_samples(stopped_id, "phi_s") == 5
    finally:
        copy.close()
    assert main(["sweep", "--carry", "long", "--to", str(to)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert main(["sweep", "--carry", "nope", "--to", str(tmp_path / "x")]) == 2
    assert "no sweep named 'nope'; known: long" in capsys.readouterr().err
    assert main(["sweep", "--carry", "long"]) == 2
    assert "go together" in capsys.readouterr().err


def test_a_run_held_by_another_start_is_left_to_it(store, tmp_path):
    from server.sweep import _claim, run_sweep

    spec = SweepSpec(gamma_f=(3.5, 4.0), realizations=1, lattice=6, duration_s=0.13)
    done, held = plan_sweep(store, spec)
    store_result(store, _result(done.run_id))
    lock = _claim(tmp_path, spec.sweep_name, held.run_id)  # as a concurrent start would hold it
    assert lock is not None
    try:
        outcome = run_sweep(store, spec, tmp_path, client=None, progress=False)
    finally:
        os.close(lock)
    assert outcome.skipped == [done.run_id] and outcome.busy == [held.run_id] and outcome.finished == {}
    assert store.get_run(held.run_id).status == "queued"
    again = _claim(tmp_path, spec.sweep_name, held.run_id)
    assert again is not None, "the claim ends with its holder"
    os.close(again)


def test_the_service_starting_leaves_the_runs_a_live_sweep_process_holds(store, tmp_path):
    """A sweep started from the command line on the service's database keeps its runs running when the
    service (re)starts; only the runs nobody holds are marked interrupted."""
    import subprocess
    import sys

    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings
    from server.sweep import _claim

    spec = SweepSpec(gamma_f=(3.5, 4.0), realizations=1, lattice=6, duration_s=0.13)
    held, left = plan_sweep(store, spec)
    for run in (held, left):
        store.set_run(run.run_id, status="running")
    os.close(_claim(tmp_path, spec.sweep_name, left.run_id))  # a lock file that nobody holds any more
    lock = run_files(tmp_path, spec.sweep_name, held.run_id)[0].with_suffix(".lock")
    holder = subprocess.Popen(  # another process, as `shakelab sweep` would be, holds the run's claim
        [sys.executable, "-c", "import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT); "
         "fcntl.flock(fd, fcntl.LOCK_EX); print('held', flush=True); sys.stdin.read()", str(lock)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        settings = Settings(data_dir=tmp_path, database_url=str(store.engine.url), token="t")
        with TestClient(create_app(settings)) as client:
            runs = client.get(f"/api/sweeps/{spec.sweep_name}").json()["runs"]
        statuses = {r["run_id"]: r["status"] for r in runs}
    finally:
        holder.stdin.close()
        holder.wait(timeout=10)
    assert statuses == {held.run_id: "running", left.run_id: "interrupted"}
    with TestClient(create_app(settings)):  # its holder gone, the run was left active: interrupted now
        pass
    assert store.get_run(held.run_id).status == "interrupted"


def test_runs_outside_only_are_left_as_they_are(store, tmp_path):
    """A carried sweep continued in two stores: each start runs its own runs and leaves the others'."""
    spec = SweepSpec(gamma_f=(3.5, 4.0, 4.5), realizations=1, lattice=6, duration_s=0.13)
    done, theirs, mine = plan_sweep(store, spec)
    store_result(store, _result(done.run_id))
    store_result(store, _result(theirs.run_id, status="aborted"))
    store_result(store, _result(mine.run_id))
    outcome = run_sweep(store, spec, tmp_path, client=None, progress=False, only=(done.run_id, mine.run_id))
    assert outcome.left == [theirs.run_id] and outcome.skipped == [done.run_id, mine.run_id]
    assert outcome.finished == {} and outcome.busy == []
    kept = store.get_run(theirs.run_id)
    assert kept.status == "interrupted" and store.count_samples(theirs.run_id, "phi_s") == 5
    last = {r["run_id"]: r["last"] for r in sweep_summary(store, spec.sweep_name)["runs"]}
    assert last[theirs.run_id] == {"phi_s": [pytest.approx(4 / 30), 0.8], "n_c": [pytest.approx(4 / 30), 2.0]}
    assert last[done.run_id] == {}
    counts_only = sweep_summary(store, spec.sweep_name, last_samples=False)["runs"]
    assert all(r["last"] == {} for r in counts_only)
    with pytest.raises(SweepError, match=rf"run ids \[99\] are not runs of sweep .*{theirs.run_id}: Γ_f 4 r0 "
                                         "interrupted"):
        run_sweep(store, spec, tmp_path, client=None, progress=False, only=(mine.run_id, 99))
    with pytest.raises(SweepError, match="no run ids given"):
        run_sweep(store, spec, tmp_path, client=None, progress=False, only=())


def test_a_resume_runs_what_was_planned_and_plans_nothing(store, tmp_path, monkeypatch, capsys):
    """Γ_f with uneven realizations (one grown to three): the stored grid is 2 Γ_f × 3, but a resume
    neither creates the two runs the store does not hold (4.0 r1, r2) nor runs them."""
    spec = SweepSpec(gamma_f=(3.5, 4.0), realizations=1, lattice=6, duration_s=0.13, name="uneven")
    plan_sweep(store, spec)
    plan_sweep(store, SweepSpec(gamma_f=(3.5,), realizations=3, lattice=6, duration_s=0.13, name="uneven"))
    held = [p.run_id for p in plan_sweep(store, stored_spec(store, "uneven"), grow=False)]
    assert len(held) == 4 and len(sweep_runs(store, "uneven")) == 4
    for run_id in held:
        store_result(store, _result(run_id))
    outcome = run_sweep(store, stored_spec(store, "uneven"), tmp_path, client=None, progress=False,
                        grow=False)
    assert outcome.planned == 4 and sorted(outcome.skipped) == sorted(held) and outcome.finished == {}
    store.close()
    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("SHAKELAB_DATABASE_URL", f"sqlite:///{tmp_path / 'sweep.db'}")
    assert main(["sweep", "--resume", "uneven", "--plan-only"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["run_ids"] == held
    monkeypatch.setattr("server.sweep.sweep_client", lambda *a: None)  # every run is done: no cluster
    monkeypatch.setattr("server.sweep.close_client", lambda client: None)
    assert main(["sweep", "--resume", "uneven", "--no-progress"]) == 0
    first, *_, last = capsys.readouterr().out.strip().splitlines()
    assert "uneven: 4 runs over 2 Γ_f, lattice 6" in first and "4 runs, 4 already done" in last
    check = Store(make_engine(f"sqlite:///{tmp_path / 'sweep.db'}"))
    try:
        assert len(sweep_runs(check, "uneven")) == 4
    finally:
        check.close()


def test_cli_lists_each_run_and_refuses_bad_run_ids(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(tmp_path))
    monkeypatch.delenv("SHAKELAB_DATABASE_URL", raising=False)
    assert main(["sweep", "--gamma-f", "3.5,4.0", "--realizations", "1", "--lattice", "6", "--duration", "1",
                 "--name", "two", "--plan-only"]) == 0
    first, second = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["run_ids"]
    store = Store(make_engine(f"sqlite:///{tmp_path / 'shakelab.db'}"))
    try:
        store_result(store, _result(second, status="aborted"))
        seeds = {r["run_id"]: r["seed"] for r in sweep_summary(store, "two")["runs"]}
    finally:
        store.close()
    assert main(["sweep", "--list"]) == 0
    out = capsys.readouterr().out
    assert f"  run {first}: Γ_f 3.5, realization 0, seed {seeds[first]}, queued\n" in out
    assert (f"  run {second}: Γ_f 4, realization 0, seed {seeds[second]}, interrupted at 0.13 s, Φ_s 0.800, "
            "N_c 2\n") in out
    from server.sweep import _claim

    lock = _claim(tmp_path, "two", first)  # as the process running it holds it, naming its pid
    try:
        assert main(["sweep", "--list"]) == 0
        assert f"seed {seeds[first]}, queued, held by process {os.getpid()}\n" in capsys.readouterr().out
        store = Store(make_engine(f"sqlite:///{tmp_path / 'shakelab.db'}"))
        try:  # as its worker reports it: the pace and the wall time left
            store.set_run(first, status="running",
                          progress={"t_s": 0.25, "t_end_s": 1.0, "rtf": 0.0125, "eta_s": 60.0 * 2.5 * 60})
        finally:
            store.close()
        assert main(["sweep", "--list"]) == 0
    finally:
        os.close(lock)
    assert (f"seed {seeds[first]}, running at 0.25 s, 0.0125 × real time, ≈ 2.5 h to 1 s, held by process "
            f"{os.getpid()}\n") in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["sweep", "--resume", "two", "--runs", "3,x"])
    assert "give run ids separated by commas" in capsys.readouterr().err
    assert main(["sweep", "--resume", "two", "--runs", f"{second + 5}"]) == 2
    assert f"are not runs of sweep 'two'; its runs: {first}: Γ_f 3.5 r0 running" in capsys.readouterr().err


def _data_folder(path, exist_ok=False):
    path.mkdir(exist_ok=exist_ok)
    engine = make_engine(f"sqlite:///{path / 'shakelab.db'}")
    migrate(engine)
    return Store(engine)


def test_import_gathers_a_sweeps_runs_from_another_folder_under_new_ids(tmp_path, monkeypatch, capsys):
    """One sweep run in two data folders: the import copies what the other folder got further with —
    a run missing here (completed there), a run stopped earlier here (with its checkpoint; what this
    folder had of it goes) — and leaves runs not started there, done here, or running here."""
    from server.sweep import _claim
    from server.sweep_import import import_sweep
    from twin.frames import save_checkpoint

    spec = SweepSpec(gamma_f=(3.5, 4.0, 4.5), realizations=1, lattice=6, duration_s=0.13, name="long")
    a, b = tmp_path / "a", tmp_path / "b"
    there = _data_folder(a)
    here = _data_folder(b)
    try:
        done, stopped, idle = plan_sweep(there, spec)
        store_result(there, _result(done.run_id))
        store_result(there, _result(stopped.run_id, status="aborted"))
        there.flush()
        _, their_checkpoint = run_files(a, "long", stopped.run_id)
        save_checkpoint(their_checkpoint, {"run": "there"}, {"step": np.array([7])})
        plan_sweep(here, SweepSpec(gamma_f=(4.0,), realizations=1, lattice=6, duration_s=0.13, name="other"))
        mine = plan_sweep(here, SweepSpec(gamma_f=(4.0, 4.5), realizations=1, lattice=6, duration_s=0.13,
                                          name="long"))
        early = _result(mine[0].run_id, status="aborted")
        early["parts"] = {"samples:phi_s": early["parts"]["samples:phi_s"][:2]}
        early["progress"] = {"t_s": 1 / 30}
        store_result(here, early)
        frames, checkpoint = run_files(b, "long", mine[0].run_id)
        save_checkpoint(checkpoint, {"run": "here"}, {"step": np.array([1])})
        frames.write_bytes(b"frames of the data that goes")

        items = import_sweep(here, b, a, "long")
        assert [(i.gamma_f, i.imported) for i in items] == [(3.5, True), (4.0, True), (4.5, False)]
        assert items[2].why == "queued there: not started"
        new_id = items[0].run_id
        assert new_id not in (done.run_id, *(p.run_id for p in mine)) and items[1].run_id == mine[0].run_id
        run = here.get_run(new_id)
        assert (run.status, run.seed, run.n_escaped, run.tau_m_lower_s, run.frames_path) == (
            "completed", done.seed, 2, 0.13, None)
        np.testing.assert_array_equal(here.read_series(new_id, "phi_s").v, [1.0, 1.0, 0.9, 0.8, 0.8])
        assert [e.kind for e in here.read_events(new_id)] == ["sweep", "cube_escaped", "cube_escaped", "note"]
        assert here.read_events(new_id)[-1].detail["text"] == f"imported from {a} (run {done.run_id} there)"
        assert len(here.read_rdf(new_id)) == 1 and here.read_frames(new_id) == []
        replaced = here.get_run(mine[0].run_id)
        assert replaced.status == "interrupted" and replaced.progress["t_s"] == 0.13
        assert here.count_samples(mine[0].run_id, "phi_s") == 5
        assert checkpoint.read_bytes() == their_checkpoint.read_bytes() and not frames.exists()
        assert {r.id for r, _ in sweep_runs(here, "long")} == {new_id, mine[0].run_id, mine[1].run_id}
        assert there.get_run(stopped.run_id).status == "interrupted", "the source is only read"
        there.close()  # as a carried folder is: no write-ahead log, and none is made by the import
        there.engine.dispose()
        assert not (a / "shakelab.db-wal").exists()
        import_sweep(here, b, a, "long")
        assert sorted(p.name for p in a.iterdir()) == ["shakelab.db", "sweeps"]
        there = _data_folder(a, exist_ok=True)

        again = import_sweep(here, b, a, "long")
        assert [i.why for i in again] == ["completed here", "here it reached 0.13 s, there 0.13 s",
                                          "queued there: not started"]
        here.set_run(mine[0].run_id, progress={"t_s": 0.01})
        lock = _claim(b, "long", mine[0].run_id)
        try:
            assert import_sweep(here, b, a, "long")[1].why == "a sweep process runs it here"
        finally:
            os.close(lock)

        # a run running there is left while its process holds it, and comes as interrupted once that
        # process is gone without having stopped it
        there.set_run(idle.run_id, status="running", progress={"t_s": 0.05})
        theirs = _claim(a, "long", idle.run_id)
        try:
            assert import_sweep(here, b, a, "long")[2].why.startswith("running there: stop that sweep")
        finally:
            os.close(theirs)
        died = import_sweep(here, b, a, "long")[2]
        assert died.imported and died.run_id == mine[1].run_id and died.status == "interrupted"
        assert here.get_run(mine[1].run_id).error.startswith("found running where no process held it")
        here.set_run(mine[0].run_id, progress={"t_s": 0.01})  # for the command line below

        with pytest.raises(SweepError, match="holds no sweep named 'nope'; it holds: long"):
            import_sweep(here, b, a, "nope")
        with pytest.raises(SweepError, match="this store's own data folder"):
            import_sweep(here, b, b, "long")
        with pytest.raises(SweepError, match="no shakelab.db there"):
            import_sweep(here, b, tmp_path / "none", "long")
        plan_sweep(there, SweepSpec(gamma_f=(4.0,), realizations=1, lattice=6, duration_s=0.5, name="other"))
        there.flush()
        with pytest.raises(SweepError, match=r"'other' exists here with other parameters .*duration_s: 0.13 "
                                             r"here, 0.5 there"):
            import_sweep(here, b, a, "other")
    finally:
        there.close()
        here.close()
    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(b))
    monkeypatch.delenv("SHAKELAB_DATABASE_URL", raising=False)
    assert main(["sweep", "--import", "long", "--from", str(a)]) == 0
    out = capsys.readouterr().out
    assert f"  run {done.run_id} there: Γ_f 3.5, realization 0: left: completed here\n" in out
    assert f"long: 1 of 3 runs imported from {a}" in out, "the run stopped earlier here (0.01 s) is replaced"
    assert main(["sweep", "--import", "long"]) == 2
    assert "--import NAME and --from DIR go together" in capsys.readouterr().err


def test_the_rest_api_imports_a_sweep_into_the_services_store(tmp_path):
    """POST /api/sweeps/NAME/import gathers another folder's runs as the command line does, needs the
    token, and refuses a folder it cannot use with the reason."""
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings
    from twin.frames import save_checkpoint

    spec = SweepSpec(gamma_f=(3.5, 4.0), realizations=1, lattice=6, duration_s=0.13, name="carried")
    source = tmp_path / "carried"
    there = _data_folder(source)
    try:
        done, stopped = plan_sweep(there, spec)
        store_result(there, _result(done.run_id))
        store_result(there, _result(stopped.run_id, status="aborted"))
        there.flush()
        save_checkpoint(run_files(source, "carried", stopped.run_id)[1], {"run": "there"},
                        {"step": np.array([7])})
    finally:
        there.close()
    auth = {"Authorization": "Bearer import-token"}
    (tmp_path / "service").mkdir()
    with TestClient(create_app(Settings(data_dir=tmp_path / "service", token="import-token"))) as client:
        url, body = "/api/sweeps/carried/import", {"source": str(source)}
        assert client.post(url, json=body).status_code == 401
        reply = client.post(url, json=body, headers=auth)
        assert reply.status_code == 200, reply.text
        got = reply.json()
        assert got["imported"] == 2 and [r["status"] for r in got["runs"]] == ["completed", "interrupted"]
        shown = client.get("/api/sweeps/carried").json()["runs"]
        assert sorted(r["status"] for r in shown) == ["completed", "interrupted"]
        resumable = run_files(tmp_path / "service", "carried", got["runs"][1]["run_id"])[1]
        assert resumable.exists(), "the run not done comes with its checkpoint, to resume here"
        again = client.post(url, json=body, headers=auth).json()
        assert again["imported"] == 0 and again["runs"][0]["why"] == "completed here"
        (tmp_path / "garbage").mkdir()
        (tmp_path / "garbage" / "shakelab.db").write_bytes(b"not a database")
        for folder, says in ((tmp_path / "nothing", "no shakelab.db there"), ("x" * 999, "cannot be read"),
                             (tmp_path / "service", "this store's own data folder"),
                             (tmp_path / "garbage", "is not a shakelab store this version can read")):
            refused = client.post(url, json={"source": str(folder)}, headers=auth)
            assert refused.status_code == 422 and says in refused.json()["detail"], refused.text
        other = client.post("/api/sweeps/elsewhere/import", json=body, headers=auth)
        assert other.status_code == 422 and "it holds: carried" in other.json()["detail"]


def test_same_seed_check_says_where_two_runs_of_one_seed_part(tmp_path, tool_script, capsys):
    """tools/same_seed_check.py: identical over the span both cover (one run shorter), then one Φ_s
    sample changed and one escape moved."""
    check = tool_script("same_seed_check")
    spec = SweepSpec(gamma_f=(3.5,), realizations=1, lattice=6, duration_s=0.13)
    paths = []
    for name, cut in (("a", 5), ("b", 4)):
        store = _data_folder(tmp_path / name)
        run_id = plan_sweep(store, spec)[0].run_id
        result = _result(run_id)
        result["parts"] = {k: v[:cut] if k.startswith("samples:") else v for k, v in result["parts"].items()}
        store_result(store, result)
        store.close()
        paths.append(str(tmp_path / name / "shakelab.db"))
    assert check.main([paths[0], "1", paths[1], "1"]) == 0
    out = capsys.readouterr().out
    assert "- phi_s: 4 samples up to 0.1000 s, every one identical" in out
    assert "escapes up to 0.1000 s: 1 and 1, the same cubes at the same times" in out
    assert out.strip().endswith("the two runs agree")
    store = Store(make_engine(f"sqlite:///{paths[1]}"))
    store.append_samples(1, "phi_s", [4 / 30], [0.7])  # A has 0.8 there
    store.add_event(1, 0.08, "cube_escaped", {"cube": 9, "n_c": 1}, "twin")
    store.flush()
    store.close()
    assert check.main([paths[0], "1", paths[1], "1"]) == 1
    out = capsys.readouterr().out
    assert "- phi_s: 5 samples up to 0.1333 s; first differ at t = 0.1333 s (0.8 and 0.7)" in out
    assert "escapes up to 0.1000 s: 1 and 2, not the same" in out and "the two runs part" in out
    assert check.main([paths[0], "1"]) == 2


def test_material_overrides_name_what_is_wrong_and_what_is_allowed():
    from server.commands.sweep import parse_materials

    assert parse_materials(["friction_cube=0.235", "k_n=3e4"]) == {"friction_cube": 0.235, "k_n": 30000.0}
    assert parse_materials(["shared_contacts=true"]) == {"shared_contacts": True}
    with pytest.raises(ValueError, match=r"'speed' is not a twin.scene.Materials field.*allowed: .*friction"):
        parse_materials(["speed=2"])
    with pytest.raises(ValueError, match=r"'k_n' is not .*allowed: (?!.*k_n)"):
        parse_materials(["k_n=3e4"], exclude=("k_n",))
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        parse_materials(["friction_cube"])
    with pytest.raises(ValueError, match="must be a number"):
        parse_materials(["friction_cube=low"])
