"""``shakelab calibrate`` for real, CI-sized: a 6 × 6 lattice, one stage, one realization, runs of a
fraction of a second on one LocalCluster worker. Its trials land in Optuna's tables of the store's
SQLite file, its runs are the store's runs tagged with study and trial, a resume adds the trials the
budget asks for, and the best trial becomes a named material set that a sweep runs by name. Bad input is
one line naming what to change."""

import json
import sqlite3

import pytest

from server.cli import main

SPACE = """
[parameters.k_n]
low = 1.2e4
high = 9.6e4
scale = "log"

[parameters.restitution_cube]
low = 0.5
high = 0.99

[fixed]
kt_over_kn = 0.004
"""
# a preparation of 0.05 s instead of the bench's 5 s: the protocol's path, at a CI test's cost
CI = ["--lattice", "6", "--stages", "1", "--workers", "1", "--realizations", "1", "--duration-scale", "0.1",
      "--prep-s", "0.05", "--no-progress"]


@pytest.fixture
def data(tmp_path, monkeypatch):
    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.delenv("SHAKELAB_DATABASE_URL", raising=False)
    (tmp_path / "space.toml").write_text(SPACE)
    return tmp_path


@pytest.mark.slow
def test_ci_study_stores_trials_resumes_and_saves_the_best(data, capsys):
    space = str(data / "space.toml")
    assert main(["calibrate", "--name", "ci", "--space", space, "--budget", "1", *CI]) == 0
    assert main(["calibrate", "--name", "ci", "--resume", "--budget", "2", "--workers", "1", "--no-progress",
                 "--save-as", "ci-best"]) == 0
    out = capsys.readouterr().out
    assert "ci: 2/2 trials, best loss" in out and "as material set 'ci-best'" in out
    db = sqlite3.connect(data / "data" / "shakelab.db")
    assert db.execute("SELECT study_name FROM studies").fetchall() == [("ci",)]
    assert db.execute("SELECT number, state FROM trials ORDER BY number").fetchall() == [(0, "COMPLETE"),
                                                                                         (1, "COMPLETE")]
    # every trial's stage 1 is a sweep at Γ_f 3.9 and 4.2, its runs tagged with the study and the trial
    runs = db.execute("SELECT r.gamma_f, r.status, e.detail FROM runs r JOIN events e ON e.run_id = r.id "
                      "WHERE e.kind = 'calibration' ORDER BY r.id").fetchall()
    assert [(g, s) for g, s, _ in runs] == [(3.9, "completed"), (4.2, "completed")] * 2
    assert [d for _, _, d in runs] == ['{"study": "ci", "trial": 0, "stage": 1}'] * 2 + \
        ['{"study": "ci", "trial": 1, "stage": 1}'] * 2
    assert db.execute("SELECT name FROM material_sets").fetchall() == [("ci-best",)]
    # each stage records how high a cube got over the layer, from its runs' frame files
    assert main(["calibrate", "--name", "ci", "--show"]) == 0
    for trial in json.loads(capsys.readouterr().out)["trials"]:
        peaks = trial["stages"]["stage_1"]["peak_height_d"]
        assert set(peaks) == {"3.9", "4.2"} and all(0.45 < h < 3.0 for h in peaks.values()), peaks
    # --list names the study; a sweep runs the saved set by name
    assert main(["calibrate", "--list"]) == 0
    assert capsys.readouterr().out.startswith("ci: complete 2; best ")
    assert main(["sweep", "--gamma-f", "4.0", "--realizations", "1", "--lattice", "6", "--duration", "0.1",
                 "--material-set", "ci-best", "--plan-only"]) == 0
    assert '"run_ids"' in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--name", "x", "--resume", "--budget", "2"], "--resume x: no calibration study named 'x'; known: none"),
    (["--name", "x", "--budget", "2"], "--space FILE: a new study needs its search space"),
    (["--name", "x", "--space", "{space}", "--budget", "2", "--stages", "5"], "--stages 5: allowed 1 … 3"),
    (["--name", "x", "--space", "{bad}", "--budget", "2"],
     "'k_x' is not a twin.scene.Materials field; known:"),
    (["--name", "x", "--space", "{space}", "--budget", "2", "--target", "store:none"],
     "--target store:none: no sweep named 'none' in the store; known: none"),
    (["--name", "x", "--space", "{space}", "--budget", "2", "--target", "lab"],
     "--target 'lab': allowed bench"),
    (["--name", "x", "--space", "{space}", "--budget", "2", "--workers", "1", "--scheduler", "tcp://h:1"],
     "not both"),
    (["--name", "x", "--space", "{space}"], "give --budget N"),
    (["--budget", "2"], "give --name NAME"),
])
def test_bad_input_is_one_line(data, capsys, argv, message):
    (data / "bad.toml").write_text("[parameters.k_x]\nlow = 1\nhigh = 2\n")
    argv = [a.format(space=data / "space.toml", bad=data / "bad.toml") for a in argv]
    assert main(["calibrate", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


@pytest.fixture
def kept(data):
    """A study "kept" stored (no trials yet) in the data folder's store; its URL."""
    from server.calibrate import CalibrationConfig, bench_target, load_space, open_study
    from server.database import make_engine, migrate

    url = f"sqlite:///{data / 'data' / 'shakelab.db'}"
    (data / "data").mkdir()
    migrate(make_engine(url))
    config = CalibrationConfig(space=load_space(data / "space.toml").to_dict())
    open_study(url, "kept", config, bench_target())
    return url


def test_show_prints_the_study_and_carry_refuses_what_it_cannot_do(data, kept, capsys):
    from server.calibrate import claim_process

    assert main(["calibrate", "--name", "kept", "--show"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["name"] == "kept" and shown["trials"] == [] and shown["config"]["lattice"] == 30
    for argv, message in ((["--carry", "kept"], "--carry NAME and --to DIR go together"),
                          (["--carry", "gone", "--to", str(data / "c1")], "no study named 'gone'; known: "),
                          (["--show"], "--show: give --name NAME")):
        assert main(["calibrate", *argv]) == 2
        assert message in capsys.readouterr().err
    # the trials file --show printed seeds another copy; a file that is not one is one line
    (data / "kept.json").write_text(json.dumps(shown))
    assert main(["calibrate", "--name", "kept", "--resume", "--budget", "0", "--import-trials",
                 str(data / "kept.json")]) == 0
    assert "imported 0 trial(s)" in capsys.readouterr().out
    assert main(["calibrate", "--name", "kept", "--resume", "--budget", "0", "--import-trials",
                 str(data / "space.toml")]) == 2
    assert "cannot be read as --show's JSON" in capsys.readouterr().err
    claim = claim_process(data / "data", "kept")
    try:
        assert main(["calibrate", "--carry", "kept", "--to", str(data / "c2")]) == 2
        assert "is running (process" in capsys.readouterr().err
    finally:
        import os

        os.close(claim)
    assert main(["calibrate", "--carry", "kept", "--to", str(data / "c3")]) == 0
    assert "carried kept: the store and 0 checkpoints" in capsys.readouterr().out
    assert (data / "c3" / "shakelab.db").stat().st_size > 0
    assert main(["calibrate", "--carry", "kept", "--to", str(data / "c3")]) == 2
    assert "not empty; carry into a new folder" in capsys.readouterr().err


def test_resume_refuses_new_settings(data, kept, capsys):
    assert main(["calibrate", "--name", "kept", "--resume", "--budget", "3", "--lattice", "8"]) == 2
    assert "keeps the settings it was created with; drop --lattice" in capsys.readouterr().err
    assert main(["calibrate", "--name", "kept", "--space", str(data / "space.toml"), "--budget", "3"]) == 2
    assert "a study of that name exists; resume it with --resume kept" in capsys.readouterr().err


@pytest.mark.slow
def test_a_stopped_study_resumes_its_trial_from_the_sweeps_checkpoints(tmp_path):
    """CalibrationControl.stop (what the REST stop and SIGTERM do) in the middle of a real trial: its runs
    checkpoint, the trial is failed "interrupted" and queued again; the next start runs the same
    parameters, finds the same sweep and continues its runs from their checkpoints."""
    import threading
    import time

    from server.calibrate import (
        CalibrationConfig,
        CalibrationControl,
        SweepEvaluator,
        bench_target,
        carry_study,
        open_study,
        run_study,
    )
    from server.database import make_engine, migrate
    from server.store import Store
    from server.sweep import close_client, sweep_client, sweep_runs

    url = f"sqlite:///{tmp_path / 'shakelab.db'}"
    engine = make_engine(url)
    migrate(engine)
    store = Store(engine, flush_interval_s=0.05)
    store.start()
    client = sweep_client(workers=1)
    try:
        config = CalibrationConfig(space={"parameters": {"k_n": {"low": 2e4, "high": 3e4}}}, stages=1,
                                   lattice=6, realizations=1, duration_scale=1.0, sampler_seed=0, prep_s=0.05)
        target = bench_target()
        study = open_study(url, "stop", config, target)
        control = CalibrationControl()
        evaluator = SweepEvaluator(store, tmp_path, client, config, target, control=control)
        done = {}

        def go():
            done["out"] = run_study(study, evaluator, 1, control=control, progress=False)

        worker = threading.Thread(target=go)
        worker.start()
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:  # stop once a run has got somewhere
            runs = [r for name in _sweeps(store) for r, _ in sweep_runs(store, name)]
            if any((r.progress or {}).get("t_s", 0) > 0.3 for r in runs):
                break
            time.sleep(0.2)
        control.stop()
        worker.join(120)
        assert done["out"].stopped and done["out"].done == 0
        first, queued = study.trials
        assert first.state.name == "FAIL" and first.user_attrs["interrupted"]
        assert queued.state.name == "WAITING" and queued.user_attrs["retry_of"] == 0
        (sweep,) = _sweeps(store)
        assert {r.status for r, _ in sweep_runs(store, sweep)} <= {"interrupted", "completed"}
        assert "interrupted" in {r.status for r, _ in sweep_runs(store, sweep)}

        # carried to another data folder (another machine's), it goes on there from the same checkpoints
        elsewhere = tmp_path / "elsewhere"
        carried = carry_study(store, url, tmp_path, "stop", elsewhere)
        assert carried["checkpoints"] and {c.parent.name for c in carried["checkpoints"]} == {sweep}
        there_url = f"sqlite:///{elsewhere / 'shakelab.db'}"
        there = Store(make_engine(there_url), flush_interval_s=0.05)
        there.start()
        resumed = open_study(there_url, "stop")
        evaluator = SweepEvaluator(there, elsewhere, client, config, target)
        out = run_study(resumed, evaluator, 1, progress=False)
        assert out.done == 1
        retry = resumed.trials[1]
        assert retry.state.name == "COMPLETE" and retry.params == first.params
        assert retry.user_attrs["stage_1"]["sweep"] == sweep  # the same sweep, continued
        notes = [e.detail["text"] for r, _ in sweep_runs(there, sweep) for e in there.read_events(r.id)
                 if e.kind == "note"]
        assert any(n.startswith("resumed from its checkpoint") for n in notes), notes
        there.close()
        assert open_study(url, "stop").trials[1].state.name == "WAITING"  # the original is left as it was
    finally:
        close_client(client)
        store.close()


def _sweeps(store):
    from server.sweep import sweep_names

    return [n for n in sweep_names(store) if n.startswith("cal-stop-")]


@pytest.mark.slow
def test_a_real_two_stage_study_prunes_by_its_first_stage(tmp_path):
    """Two real trials of two stages (a soft and a stiff k_n): the second is pruned after stage 1 exactly
    when its stage-1 loss is above the first trial's (the median pruner after one complete trial), and
    otherwise runs stage 2 with the τ_6/τ_m terms."""
    from server.calibrate import CalibrationConfig, SweepEvaluator, bench_target, open_study, run_study
    from server.database import make_engine, migrate
    from server.store import Store
    from server.sweep import close_client, sweep_client

    url = f"sqlite:///{tmp_path / 'shakelab.db'}"
    engine = make_engine(url)
    migrate(engine)
    store = Store(engine, flush_interval_s=0.05)
    store.start()
    client = sweep_client(workers=2)
    try:
        config = CalibrationConfig(space={"parameters": {"k_n": {"low": 1.2e4, "high": 9.6e4}}}, stages=2,
                                   lattice=6, realizations=1, duration_scale=0.05, pruner_startup=1,
                                   prep_s=0.05)
        target = bench_target()
        study = open_study(url, "prune", config, target)
        study.enqueue_trial({"k_n": 1.2e4})
        study.enqueue_trial({"k_n": 9.6e4})
        run_study(study, SweepEvaluator(store, tmp_path, client, config, target), 2, progress=False)
        first, second = study.trials
        assert first.state.name == "COMPLETE" and first.user_attrs["stage_reached"] == 2
        assert any(t["observable"] == "ratio_6m" for t in first.user_attrs["stage_2"]["terms"])
        worse = second.intermediate_values[1] > first.intermediate_values[1]
        assert second.state.name == ("PRUNED" if worse else "COMPLETE"), (first.intermediate_values,
                                                                          second.intermediate_values)
        assert second.user_attrs["stage_reached"] == (1 if worse else 2)
    finally:
        close_client(client)
        store.close()


def test_enqueue_queues_a_setting_or_names_what_is_wrong(data, kept, capsys):
    import optuna

    from server.calibrate import open_study

    argv = ["calibrate", "--name", "kept", "--resume", "--budget", "0", "--enqueue"]
    for given, message in (('{"restitution_cube": 0.995}', "restitution_cube = 0.995: allowed 0.5 … 0.99"),
                           ('{"mu": 0.3}', "'mu' is not searched by this study; it searches k_n, "),
                           ('{"k_n": "big"}', 'k_n = "big": allowed 12000 … 96000'),
                           ("[0.9]", "give a JSON object of parameters"),
                           ("{nope", "not JSON")):
        assert main([*argv, given]) == 2, given
        assert message in capsys.readouterr().err
    assert main([*argv, '{"restitution_cube": 0.9}']) == 0
    assert 'queued {"restitution_cube": 0.9}' in capsys.readouterr().out
    (queued,) = open_study(kept, "kept").get_trials(states=(optuna.trial.TrialState.WAITING,))
    assert queued.system_attrs["fixed_params"] == {"restitution_cube": 0.9}
