"""The calibration study (server/calibrate.py) with stand-in evaluators: the space file and its errors,
the stages on the bench's grid, an optimum found within the budget, pruning, a trial whose run fails,
Ctrl-C and a killed process leaving the study resumable, and named material sets."""

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from server.calibrate import (
    PHYSICAL_RANGES,
    CalibrationConfig,
    CalibrationError,
    StageResult,
    TrialFailed,
    bench_target,
    best_trial,
    importances,
    load_space,
    material_set,
    material_sets,
    measure,
    open_study,
    parse_space,
    plan_stages,
    run_study,
    save_best,
    study_config,
    study_summary,
    trials_done,
)
from server.database import make_engine, migrate
from twin.calibration_loss import loss, terms

SPACE = {"parameters": {"k_n": {"low": 1.2e4, "high": 9.6e4, "scale": "log"},
                        "restitution_cube": {"low": 0.5, "high": 0.99}},
         "fixed": {"kt_over_kn": 0.004}}


@pytest.fixture
def url(tmp_path):
    u = f"sqlite:///{tmp_path / 'shakelab.db'}"
    migrate(make_engine(u))
    return u


# ------------------------------------------------------------------ the space -----------------------


def test_space_from_toml_and_json(tmp_path):
    toml = tmp_path / "space.toml"
    toml.write_text(textwrap.dedent("""
        [parameters.k_n]
        low = 1.2e4
        high = 9.6e4
        scale = "log"

        [parameters.restitution_cube]
        low = 0.5
        high = 0.99

        [parameters.cube_contacts_face]
        low = 4
        high = 8

        [fixed]
        kt_over_kn = 0.004
        """))
    space = load_space(toml)
    by = {p.name: p for p in space.params}
    assert by["k_n"].log and not by["restitution_cube"].log and by["cube_contacts_face"].integer
    assert space.fixed == {"kt_over_kn": 0.004}
    js = tmp_path / "space.json"
    js.write_text(json.dumps(SPACE))
    assert load_space(js).to_dict() == parse_space(SPACE).to_dict()


@pytest.mark.parametrize("data, message", [
    ({"parameters": {"k_x": {"low": 1, "high": 2}}}, "'k_x' is not a twin.scene.Materials field; known: "
                                                      "cube_contacts_face"),
    ({"parameters": {"k_n": {"low": 1e3, "high": 1e9}}}, "outside its physical range 100 … 1e+07"),
    ({"parameters": {"friction_cube": {"low": -0.1, "high": 0.5}}}, "outside its physical range 0 … 5"),
    ({"parameters": {"k_n": {"low": 2e4, "high": 1e4}}}, "must be below high"),
    ({"parameters": {"k_n": {"low": 1e3, "high": 2e3, "scale": "ln"}}}, "allowed: log, linear"),
    ({"parameters": {"friction_cube": {"low": 0, "high": 1, "scale": "log"}}}, "log scale needs low > 0"),
    ({"parameters": {"k_n": {"low": 1e3}}}, "needs low and high"),
    ({"parameters": {"k_n": {"low": 1e3, "high": 2e3, "step": 1}}}, "unknown keys ['step']"),
    ({"parameters": {}}, "no parameters to search"),
    ({"parameters": {"k_n": {"low": 1e3, "high": 2e3}}, "fixed": {"restitution_cube": 2}},
     "fixed restitution_cube = 2 is outside its physical range"),
    ({"parameters": {"k_n": {"low": 1e3, "high": 2e3}}, "fixed": {"k_n": 1e4}}, "both searched and fixed"),
    ({"parameters": {"k_n": {"low": 1e3, "high": 2e3}}, "extra": {}}, "unknown sections ['extra']"),
    ({"parameters": {"cube_contacts_face": {"low": 1.5, "high": 4}}}, "must be integers"),
    ([1, 2], "must be a table"),
])
def test_space_errors_are_one_clear_line(data, message):
    with pytest.raises(CalibrationError) as exc:
        parse_space(data)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_malformed_space_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[parameters.k_n\nlow = 1")
    with pytest.raises(CalibrationError, match=r"bad.toml: not valid TOML"):
        load_space(bad)
    bad = tmp_path / "bad.json"
    bad.write_text("{\"parameters\": ")
    with pytest.raises(CalibrationError, match=r"bad.json: not valid JSON"):
        load_space(bad)
    with pytest.raises(CalibrationError, match="cannot be read"):
        load_space(tmp_path / "missing.toml")


def test_every_physical_range_is_one_materials_accepts():
    from twin.scene import Materials

    for name, (lo, hi, _) in PHYSICAL_RANGES.items():
        assert name in Materials.__dataclass_fields__
        for v in (lo, hi):
            Materials(**{name: v})


def test_a_boolean_field_is_chosen_or_fixed():
    """A Materials field the ranges table does not know (the contact law's switch shared_contacts) is
    handled by its type: a boolean is chosen among true/false or fixed; a range for it is refused."""
    assert "shared_contacts" not in PHYSICAL_RANGES
    space = parse_space({"parameters": {"shared_contacts": {"choices": [True, False]},
                                        "k_n": {"low": 1e4, "high": 2e4}}})
    assert space.params[0].choices == (True, False)
    assert parse_space({**SPACE, "fixed": {"shared_contacts": True}}).fixed == {"shared_contacts": True}
    with pytest.raises(CalibrationError, match="is a boolean; give choices"):
        parse_space({"parameters": {"shared_contacts": {"low": 0, "high": 1}}})
    with pytest.raises(CalibrationError, match="must be true or false"):
        parse_space({**SPACE, "fixed": {"shared_contacts": 1}})
    with pytest.raises(CalibrationError, match="choices must be true/false"):
        parse_space({"parameters": {"shared_contacts": {"choices": [0, 1]}}})


# ------------------------------------------------------------------ the stages ----------------------


def test_stages_on_the_bench_grid():
    stages = plan_stages(bench_target(), 3, 3.0)
    assert [s.gamma_f for s in stages] == [(3.9, 4.2), (3.6, 3.9, 4.2), (3.45, 3.75, 4.05)]
    assert [s.until_melted for s in stages] == [False, True, True]
    # stage 1 runs 3 × the bench's τ_6 at 3.9; stage 3 3 × its τ_m at 3.45
    assert stages[0].duration_s == pytest.approx(3 * 1.8 * 0.66 ** -1.6, abs=1e-3)
    assert stages[2].duration_s == pytest.approx(3 * 2.5 * 0.225 ** -1.8, abs=1e-3)
    assert set(stages[0].wanted) == {(o, g) for g in (3.9, 4.2) for o in ("tau_1", "tau_6", "peak_height")}
    assert {("ratio_6m", 3.6), ("tau_1", 3.6), ("peak_height", 3.6)} <= set(stages[1].wanted)
    assert {g for o, g in stages[2].wanted if o == "tau_m"} == {3.45, 3.6, 3.75, 3.9, 4.05, 4.2}
    assert len(plan_stages(bench_target(), 1, 3.0)) == 1


def test_measure_pools_runs_into_median_intervals():
    points = [{"gamma_f": 3.9, "times": {"tau_1": (1.0, False), "tau_6": (2.0, False), "tau_m": (9.0, True)},
               "tau_m": True},
              {"gamma_f": 3.9, "times": {"tau_1": (3.0, False), "tau_6": (10.0, True), "tau_m": (10.0, True)},
               "tau_m": False}]
    m = measure(points)
    assert m["tau_1"][3.9].seconds() == (pytest.approx(2.0), pytest.approx(2.0))
    assert m["tau_6"][3.9].seconds() == (pytest.approx(6.0), None)
    assert m["tau_m"][3.9].seconds() == (pytest.approx(9.0), None)  # the run not meant for τ_m left out
    assert m["ratio_6m"][3.9].lo == -math.inf


# ------------------------------------------------------------------ stand-in studies ----------------

OPT = {"k_n": 4e4, "restitution_cube": 0.8}


def _stand_in(noise=0.02, fail_when=None, interrupt_at=None, calls=None):
    """A fast evaluator with a known optimum: the loss grows with every stage's distance from OPT."""
    rng = np.random.default_rng(1)

    def evaluate(ctx, stage):
        if calls is not None:
            calls.append((ctx.trial, stage.number, dict(ctx.materials)))
        if interrupt_at is not None and (ctx.trial, stage.number) == interrupt_at:
            raise KeyboardInterrupt
        m = ctx.materials
        if fail_when is not None and fail_when(m):
            return StageResult(None, failure="run 7 (Γ_f 4.2): numerical instability: NaN in the positions")
        d = math.log(m["k_n"] / OPT["k_n"]) ** 2 + (m["restitution_cube"] - OPT["restitution_cube"]) ** 2 * 20
        return StageResult(d * (1 + 0.3 * stage.number) + noise * abs(rng.normal()))

    return evaluate


def _config(**over):
    return CalibrationConfig(**{"space": SPACE, "stages": 1, "lattice": 6, "realizations": 1,
                                "sampler_seed": 3, "pruner_startup": 3, **over})


def test_stand_in_optimum_found_within_the_budget(url):
    study = open_study(url, "opt", _config(), bench_target())
    out = run_study(study, _stand_in(), budget=40, progress=False)
    assert out.done == 40 and not out.stopped
    best = best_trial(study)
    assert abs(math.log(best["params"]["k_n"] / OPT["k_n"])) < 0.35
    assert abs(best["params"]["restitution_cube"] - OPT["restitution_cube"]) < 0.08
    assert best["materials"]["kt_over_kn"] == 0.004  # the fixed value is part of the trial's materials
    imp = importances(study)
    assert set(imp) == {"k_n", "restitution_cube"}


def test_far_trials_are_pruned_after_an_early_stage(url):
    study = open_study(url, "prune", _config(stages=3, pruner_startup=3), bench_target())
    calls = []
    run_study(study, _stand_in(calls=calls), budget=16, progress=False)
    s = study_summary(study)
    assert s["counts"].get("pruned", 0) >= 1, s["counts"]
    pruned = [t for t in study.trials if t.state.name == "PRUNED"]
    # a pruned trial ran fewer stages than the last one
    assert all(t.user_attrs["stage_reached"] < 3 for t in pruned)
    assert {k for _, k, _ in calls} == {1, 2, 3}


def test_a_study_goes_on_in_a_new_store_from_its_trials_file(url, tmp_path):
    """--show's trials, kept as a dataset file, seed a copy of the study in another store: complete and
    pruned trials come across with their values and stage results (once, however often imported), the
    copy's sampler goes on from them, and a copy with other settings is refused."""
    from server.calibrate import import_trials, trial_row

    study = open_study(url, "first", _config(stages=2, pruner_startup=2), bench_target())
    run_study(study, _stand_in(fail_when=lambda m: m["k_n"] > 8e4), budget=10, progress=False)
    shown = json.loads(json.dumps({**study_summary(study), "trials": [trial_row(t) for t in study.trials]},
                                  default=str))
    kept = [t for t in study.trials if t.state.name in ("COMPLETE", "PRUNED")]
    elsewhere = f"sqlite:///{tmp_path / 'elsewhere.db'}"
    migrate(make_engine(elsewhere))
    copy = open_study(elsewhere, "first", _config(stages=2, pruner_startup=2), bench_target())
    assert import_trials(copy, shown) == len(kept) and import_trials(copy, shown) == 0
    assert [(t.params, t.value, t.state.name) for t in copy.trials] == \
        [(t.params, t.value, t.state.name) for t in kept]
    assert copy.trials[0].user_attrs["stage_1"] == kept[0].user_attrs["stage_1"]
    assert best_trial(copy)["value"] == best_trial(study)["value"]
    run_study(copy, _stand_in(), budget=len(kept) + 2, progress=False)
    assert trials_done(copy) == len(kept) + 2
    other = open_study(elsewhere, "other", _config(stages=1), bench_target())
    with pytest.raises(CalibrationError, match="other settings \\(stages\\)"):
        import_trials(other, shown)


def test_the_peak_height_ranks_settings_that_lose_no_cube():
    """Two settings censored alike at both Γ_f: the one whose cubes rose higher has the lower loss; a run
    that lost cubes has no height term; a Γ_f whose runs have no height says nothing of it."""
    (stage,) = plan_stages(bench_target(), 1, 2.0)
    censored = {"tau_1": (7.0, True), "tau_6": (7.0, True)}

    def loss_of(peaks):
        points = [{"gamma_f": g, "times": censored, "peak_height_d": h} for g, h in peaks.items()]
        items = terms(measure(points, with_tau_m=False), bench_target(), stage.wanted)
        return {(i["observable"], i["gamma_f"]): i["term"] for i in items}, loss(items)

    low, high = loss_of({4.2: 0.8, 3.9: 0.7}), loss_of({4.2: 1.0, 3.9: 0.9})
    assert high[1] < low[1]
    assert high[0][("peak_height", 4.2)] == pytest.approx(math.log(1.2 / 1.0) ** 2)
    assert high[0][("tau_1", 4.2)] == low[0][("tau_1", 4.2)]  # the bound alone cannot tell them apart
    assert loss_of({4.2: 1.3, 3.9: None})[0][("peak_height", 4.2)] == 0.0
    assert loss_of({4.2: 1.3, 3.9: None})[0][("peak_height", 3.9)] == 0.0
    # a target whose cubes did not leave at a Γ_f (a lab's runs, censored): any height matches it
    from server.calibrate import with_escape_heights
    from twin.calibration_loss import LogInterval

    lab = with_escape_heights({"tau_1": {3.3: LogInterval.at_least(50.0)}})
    assert lab["peak_height"][3.3].lo == -math.inf


def test_imported_trials_are_restated_under_the_studys_loss(url):
    """A trial measured before the peak height was a term (its stage results hold τ terms and the peak
    height beside them) comes in with the loss the study now computes."""
    from server.calibrate import import_trials

    study = open_study(url, "restate", _config(), bench_target())
    (stage,) = plan_stages(bench_target(), 1, study_config(study).duration_scale)
    target = bench_target()
    old = [{"observable": o, "gamma_f": g, "trial": {"lo": 7.0, "hi": None, "exact": False},
            "target": target[o][g].to_dict()} for o, g in stage.wanted if o != "peak_height"]
    row = {"number": 4, "state": "complete", "params": {"k_n": 3e4, "restitution_cube": 0.7},
           "materials": {"k_n": 3e4, "restitution_cube": 0.7, "kt_over_kn": 0.004}, "value": 1.4,
           "stage_reached": 1, "intermediate": {},
           "stages": {"stage_1": {"loss": 1.4, "terms": old, "peak_height_d": {"4.2": 0.9, "3.9": 0.8}}}}
    shown = {"name": "restate", "config": study_config(study).to_dict(), "trials": [row]}
    assert import_trials(study, shown) == 1
    taus = sum(math.log(7.0 / target[o][g].seconds()[0]) ** 2 for o, g in stage.wanted if o != "peak_height")
    heights = math.log(1.2 / 0.9) ** 2 + math.log(1.2 / 0.8) ** 2
    assert study.trials[0].value == pytest.approx((taus + heights) / 6)
    broken = {**row, "params": {"k_n": 4e4, "restitution_cube": 0.7},
              "stages": {"stage_1": {"loss": 1.4, "terms": old[:1]}}}
    with pytest.raises(CalibrationError, match="trial 4: its stage results do not give this study's loss"):
        import_trials(study, {**shown, "trials": [broken]})


def test_an_enqueued_setting_runs_next_with_the_sampler_choosing_the_rest(url):
    from server.calibrate import enqueue_settings

    study = open_study(url, "queued", _config(), bench_target())
    run_study(study, _stand_in(), budget=2, progress=False)
    assert enqueue_settings(study, {"restitution_cube": 0.95}) == {"restitution_cube": 0.95}
    run_study(study, _stand_in(), budget=3, progress=False)
    third = study.trials[2]
    assert third.params["restitution_cube"] == 0.95 and 1.2e4 <= third.params["k_n"] <= 9.6e4
    with pytest.raises(CalibrationError, match="k_n = 100000.0: allowed 12000 … 96000"):
        enqueue_settings(study, {"k_n": 1e5})


def test_a_failing_run_fails_its_trial_with_the_reason_and_the_study_goes_on(url):
    study = open_study(url, "fails", _config(), bench_target())
    run_study(study, _stand_in(fail_when=lambda m: m["k_n"] > 5e4), budget=8, progress=False)
    failed = [t for t in study.trials if t.state.name == "FAIL"]
    assert failed and all("numerical instability" in t.user_attrs["fail_reason"] for t in failed)
    assert trials_done(study) == 8  # a failure counts against the budget: it would fail again
    assert any(t.state.name == "COMPLETE" for t in study.trials)


def test_ctrl_c_leaves_the_study_resumable_with_the_trial_queued_again(url):
    study = open_study(url, "ctrlc", _config(stages=2), bench_target())
    calls = []
    with pytest.raises(KeyboardInterrupt):
        run_study(study, _stand_in(interrupt_at=(2, 2), calls=calls), budget=5, progress=False)
    interrupted = study.trials[2]
    assert interrupted.state.name == "FAIL" and interrupted.user_attrs["interrupted"]
    assert trials_done(study) == 2
    resumed = open_study(url, "ctrlc")  # the settings come from the store
    calls.clear()
    out = run_study(resumed, _stand_in(calls=calls), budget=5, progress=False)
    assert out.done == 5
    retry = resumed.trials[3]
    assert retry.user_attrs["retry_of"] == 2 and retry.params == interrupted.params
    assert calls[0][0] == 3 and calls[0][2]["k_n"] == interrupted.params["k_n"]


def test_a_killed_process_loses_at_most_its_running_trial(url, tmp_path):
    """kill -9 mid-trial: the heartbeat stops; the next start fails the trial and queues it again."""
    script = tmp_path / "child.py"
    script.write_text(textwrap.dedent(f"""
        import json, time
        import server.calibrate as cal
        cal.HEARTBEAT_S, cal.GRACE_S = 1, 2
        from server.calibrate import StageResult, open_study, run_study, bench_target
        config = cal.CalibrationConfig(**json.loads({json.dumps(_config().to_dict())!r}))
        study = open_study({url!r}, "killed", config, bench_target())
        def evaluate(ctx, stage):
            if ctx.trial == 2:
                # Optuna's heartbeat thread writes the trial's first beat on its own; a trial killed
                # before that beat has none and is never seen as stale, so say "running" after it.
                from sqlalchemy import create_engine, text
                tid = study._storage.get_trial_id_from_study_id_trial_number(study._study_id, 2)
                beats = text("SELECT count(*) FROM trial_heartbeats WHERE trial_id = :t")
                engine = create_engine({url!r})
                while True:
                    with engine.connect() as c:
                        if c.execute(beats, {{"t": tid}}).scalar():
                            break
                    time.sleep(0.05)
                print("running", flush=True)
                time.sleep(600)
            return StageResult(float(ctx.trial))
        run_study(study, evaluate, budget=5, progress=False)
        """))
    child = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                             cwd=os.getcwd())
    try:
        assert child.stdout.readline().strip() == "running"
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    import server.calibrate as cal

    time.sleep(3.5)  # past the grace period
    old = cal.HEARTBEAT_S, cal.GRACE_S
    cal.HEARTBEAT_S, cal.GRACE_S = 1, 2
    try:
        study = open_study(url, "killed")
        assert [t.state.name for t in study.trials] == ["COMPLETE", "COMPLETE", "RUNNING"]
        out = run_study(study, lambda ctx, stage: StageResult(1.0), budget=5, progress=False)
    finally:
        cal.HEARTBEAT_S, cal.GRACE_S = old
    states = [t.state.name for t in study.trials]
    assert states[2] == "FAIL" and out.done == 5, states
    retry = [t for t in study.trials if t.system_attrs.get("failed_trial") == 2]
    assert len(retry) == 1 and retry[0].params == study.trials[2].params


def test_bad_study_inputs(url):
    with pytest.raises(CalibrationError, match="no calibration study named 'nope'; known: none"):
        open_study(url, "nope")
    open_study(url, "there", _config(), bench_target())
    with pytest.raises(CalibrationError, match="no calibration study named 'nope'; known: there"):
        open_study(url, "nope")
    with pytest.raises(CalibrationError, match="exists; resume it with --resume there"):
        open_study(url, "there", _config(), bench_target())
    with pytest.raises(CalibrationError, match="--name"):
        open_study(url, ".hidden", _config(), bench_target())
    with pytest.raises(CalibrationError, match="--stages 4: allowed 1 … 3"):
        _config(stages=4)
    with pytest.raises(CalibrationError, match="lattice"):
        _config(lattice=1)
    with pytest.raises(CalibrationError, match="--budget 0"):
        run_study(open_study(url, "there"), _stand_in(), budget=0, progress=False)
    with pytest.raises(TrialFailed):
        raise TrialFailed("x")


def test_best_trial_saved_as_a_material_set(url):
    engine = make_engine(url)
    study = open_study(url, "save", _config(), bench_target())
    with pytest.raises(CalibrationError, match="no completed trial"):
        save_best(study, engine, "best-1")
    run_study(study, _stand_in(), budget=3, progress=False)
    saved = save_best(study, engine, "best-1")
    assert saved["origin"]["study"] == "save" and saved["materials"]["kt_over_kn"] == 0.004
    assert material_set(engine, "best-1") == best_trial(study)["materials"]
    assert [s["name"] for s in material_sets(engine)] == ["best-1"]
    with pytest.raises(CalibrationError, match="exists"):
        save_best(study, engine, "best-1")
    with pytest.raises(CalibrationError, match="no material set named 'other'; known: best-1"):
        material_set(engine, "other")


# ------------------------------------------------------------------ the sweep evaluator, on the store


@pytest.fixture
def store(url):
    from server.store import Store

    s = Store(make_engine(url), flush_interval_s=0.05)
    s.start()
    yield s
    s.close()


def _finish(store, spec, escapes_by_gamma, status="completed", error=None):
    """Give the planned runs of ``spec`` an end: escape events at the given times, then ``status``."""
    from server.sweep import plan_sweep

    for run in plan_sweep(store, spec):
        for t in escapes_by_gamma.get(run.gamma_f, []):
            store.add_event(run.run_id, t, "cube_escaped", {"cube": 0}, "twin")
        store.set_run(run.run_id, status=status, error=error, progress={"t_s": spec.duration_s},
                      tau_m_censored=True, tau_m_lower_s=spec.duration_s)
    store.flush()


def test_sweep_evaluator_measures_the_stored_runs(store, tmp_path):
    """A stage whose sweep is done already: the evaluator reads its runs' escapes and censoring from the
    store (no cluster needed), tags them with the study and trial, and computes the terms."""
    from server.calibrate import SweepEvaluator, TrialContext

    config = _config()
    target = bench_target()
    (stage,) = plan_stages(target, 1, config.duration_scale)
    ev = SweepEvaluator(store, tmp_path, None, config, target)
    ctx = TrialContext("st", 0, {"k_n": 2e4, "restitution_cube": 0.7, "kt_over_kn": 0.004})
    spec = ev.spec(ctx, stage)
    assert spec.sweep_name.startswith("cal-st-s1-") and spec.duration_s == stage.duration_s
    # at 4.2 six escapes, the first at 1.49 s (the bench's τ_1) and the sixth at 3.84 s (2 × its τ_6);
    # at 3.9 one escape only: τ_6 is a bound at the run's end
    tau1_42, tau6_42 = 1.4 * 0.955 ** -1.35, 1.8 * 0.96 ** -1.6
    _finish(store, spec, {4.2: [tau1_42, 2.0, 2.1, 2.2, 2.3, 2 * tau6_42], 3.9: [0.5]})
    result = ev(ctx, stage)
    assert result.failure is None and len(result.runs) == 2
    by = {(t["observable"], t["gamma_f"]): t for t in result.terms}
    assert by[("tau_1", 4.2)]["term"] == pytest.approx(0.0, abs=1e-6)
    assert by[("tau_6", 4.2)]["term"] == pytest.approx(math.log(2.0) ** 2)
    assert by[("tau_6", 3.9)]["trial"]["hi"] is None  # a lower bound, not a value
    assert by[("tau_1", 3.9)]["term"] == pytest.approx(math.log(1.4 * 0.655 ** -1.35 / 0.5) ** 2)
    # no frame files here: the peak heights are unknown, and say nothing
    assert by[("peak_height", 4.2)]["term"] == by[("peak_height", 3.9)]["term"] == 0.0
    assert result.loss == pytest.approx(sum(t["term"] for t in result.terms) / 6)
    tags = [e.detail for r in result.runs for e in store.read_events(r) if e.kind == "calibration"]
    assert tags == [{"study": "st", "trial": 0, "stage": 1}] * 2
    ev(ctx, stage)  # evaluated again: tagged once
    assert sum(e.kind == "calibration" for r in result.runs for e in store.read_events(r)) == 2


def test_sweep_evaluator_fails_the_trial_with_the_runs_reason(store, tmp_path):
    from server.calibrate import SweepEvaluator, TrialContext

    config = _config()
    (stage,) = plan_stages(bench_target(), 1, config.duration_scale)
    ev = SweepEvaluator(store, tmp_path, None, config, bench_target())
    ctx = TrialContext("st", 3, {"k_n": 9e4, "restitution_cube": 0.9, "kt_over_kn": 0.004})
    _finish(store, ev.spec(ctx, stage), {}, status="failed",
            error="numerical instability: a cube left the box at t = 0.41 s\nmore")
    result = ev(ctx, stage)
    assert result.loss is None
    assert "(Γ_f 3.9): numerical instability: a cube left the box at t = 0.41 s" in result.failure
    assert "more" not in result.failure


def test_each_stage_runs_its_own_realizations(tmp_path):
    """The runs of a Γ_f two stages share are independent (own seeds), not the earlier trajectories
    again, so pooling them in the loss adds realizations."""
    from server.calibrate import SweepEvaluator, TrialContext

    config = _config(stages=2)
    s1, s2 = plan_stages(bench_target(), 2, config.duration_scale)
    ev = SweepEvaluator(None, tmp_path, None, config, bench_target())
    ctx = TrialContext("st", 0, {"k_n": 2e4, "restitution_cube": 0.7, "kt_over_kn": 0.004})
    a, b = ev.spec(ctx, s1), ev.spec(ctx, s2)
    assert a.run_seed(4.2, 0) != b.run_seed(4.2, 0) and a.sweep_name != b.sweep_name
    assert b.stop_when_melted and not a.stop_when_melted
    # stage 1 measures τ_1 and τ_6 only: its runs end at their sixth escape; stage 2 goes on to melt
    assert (a.stop_after_escapes, b.stop_after_escapes) == (6, 0)


def test_the_example_space_loads():
    from pathlib import Path

    space = load_space(Path(__file__).resolve().parents[1] / "examples" / "calibrate_space.toml")
    assert {p.name for p in space.params} == {"k_n", "kt_over_kn", "restitution_cube", "friction_cube"}
    assert space.fixed["shared_contacts"] is True
    law = load_space(Path(__file__).resolve().parents[1] / "examples" / "contact_law_space.toml")
    assert {p.name for p in law.params} == {"shared_contacts", "restitution_cube", "restitution_wall",
                                           "kt_over_kn", "friction_wall", "rounding"}


def test_trials_run_the_bench_protocol_unless_told_otherwise(tmp_path):
    """The bench's laws were measured after 5 s at Γ₀ 1.68 and 125 Hz, then at 78 Hz: a trial's sweeps
    run that protocol by default, and another when the study says so."""
    from server.calibrate import SweepEvaluator, TrialContext

    target = bench_target()
    for config, expected in ((_config(), (1.68, 125.0, 5.0, 78.0)),
                             (_config(prep_s=0.0, f_hz=60.0), (1.68, 125.0, 0.0, 60.0))):
        evaluator = SweepEvaluator(None, tmp_path, None, config, target)
        stage = plan_stages(target, 1, config.duration_scale)[0]
        spec = evaluator.spec(TrialContext(study="s", trial=0, materials={"k_n": 2e4}), stage)
        assert (spec.gamma0, spec.f0_hz, spec.prep_s, spec.f_hz) == expected
    with pytest.raises(CalibrationError, match="f_hz"):
        _config(f_hz=-1.0)


@pytest.mark.filterwarnings("ignore:Heartbeat of storage is supposed to be used with Study.optimize")
def test_a_trial_killed_before_its_first_heartbeat_is_failed_and_queued_again(url):
    """A RUNNING trial with no heartbeat at all (its process died within milliseconds of starting it)
    is invisible to Optuna's stale-trial check; past the grace period the next start fails it and
    queues its parameters again, and it does not count against the budget."""
    import server.calibrate as cal

    study = open_study(url, "beatless", _config(), bench_target())
    run_study(study, lambda ctx, stage: StageResult(1.0), budget=1, progress=False)
    orphan = study.ask()  # started outside optimize(): no heartbeat thread, as if killed at once
    orphan.suggest_float("k_n", 1e4, 1e5, log=True)
    old = cal.GRACE_S
    cal.GRACE_S = 0.5
    try:
        assert cal.fail_beatless(study) == []  # not yet past the grace period
        time.sleep(1.0)
        out = run_study(open_study(url, "beatless"), lambda ctx, stage: StageResult(2.0), budget=3,
                        progress=False)
    finally:
        cal.GRACE_S = old
    trials = open_study(url, "beatless").trials
    assert trials[1].state.name == "FAIL" and "first heartbeat" in trials[1].user_attrs["fail_reason"]
    retry = [t for t in trials if t.user_attrs.get("retry_of") == 1]
    assert len(retry) == 1 and retry[0].state.name == "COMPLETE"
    assert retry[0].params["k_n"] == trials[1].params["k_n"]
    assert out.done == 3 and [t.state.name for t in trials].count("COMPLETE") == 3
