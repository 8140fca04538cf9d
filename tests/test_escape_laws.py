"""benchmarks/escape_laws.py runs the first-escape test as a stored sweep: CI-sized here (4 × 4 cubes with
the soft tangential spring at Γ_f 8, which lose six cubes within a fraction of a second), its runs
stopped at their sixth escape, summarised against the bench's laws, and not run again by a rerun."""

import importlib.util
import json
import sqlite3
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("bench_escape_laws", ROOT / "benchmarks" / "escape_laws.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_the_escape_test_is_a_stored_sweep_whose_runs_end_at_the_sixth_escape(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.delenv("SHAKELAB_DATABASE_URL", raising=False)
    script = _script()
    runs = tmp_path / "earlier.jsonl"
    argv = ["--protocol", "study60", "--lattice", "4", "--gamma-f", "8", "--realizations", "2",
            "--duration", "3", "--material", "kt_over_kn=0.003", "--laws", "fixed", "--workers", "1",
            "--runs", str(runs)]
    assert script.main(argv) == 0
    rows = json.loads(runs.with_suffix(".json").read_text())
    assert [(r["n_c"], r["runs"], r["law"], r["protocol"]) for r in rows] == [(1, 2, "fixed", "study60"),
                                                                               (6, 2, "fixed", "study60")]
    tau1, tau6 = (r["median_s"] for r in rows)
    assert not any(r["censored"] for r in rows) and 0 < tau1 <= tau6 < 3.0
    assert rows[0]["bench_law_s"] == pytest.approx(1.4 * (8 - 3.245) ** -1.35)
    assert rows[0]["materials"] == {"shared_contacts": False, "kt_over_kn": 0.003}
    db = sqlite3.connect(tmp_path / "data" / "shakelab.db")
    stored = db.execute("SELECT status, n_escaped FROM runs").fetchall()
    assert [s for s, _ in stored] == ["completed"] * 2 and all(n >= 6 for _, n in stored)
    ends = [json.loads(p)["t_s"] for (p,) in db.execute("SELECT progress FROM runs")]
    assert max(ends) < 3.0  # each stopped at its sixth escape, well before its 3 s
    assert len(runs.read_text().splitlines()) == 2  # the runs file keeps the store's runs
    capsys.readouterr()
    assert script.main(argv) == 0  # a rerun finds the sweep done and runs nothing
    assert "0 run(s) finished, 2 already done" in capsys.readouterr().out
    assert len(runs.read_text().splitlines()) == 2  # each run once
    # runs of the earlier runs file count beside the store's
    earlier = {"key": "k", "law": "fixed", "shared_contacts": False, "protocol": "study60", "lattice": 4,
               "gamma_f": 8.0, "f_hz": 60.0, "materials": {"kt_over_kn": 0.003},
               "tau_nc": {str(k): None for k in range(1, 7)}, "t_end_s": 0.01}
    runs.write_text(json.dumps(earlier) + "\n")
    assert script.main([*argv, "--table"]) == 0
    assert [r["runs"] for r in json.loads(runs.with_suffix(".json").read_text())] == [3, 3]
    assert len(runs.read_text().splitlines()) == 3


def test_escape_tests_are_this_scripts_sweeps_and_any_other_that_ends_at_the_sixth_escape():
    script = _script()
    first_stage = {"stop_after_escapes": 6, "f_hz": 78.0}
    assert script.is_escape_test("escape-bench-fixed-0123456789", {"f_hz": 78.0})
    assert script.is_escape_test("cal-contact-law-s1-0123456789", first_stage)
    assert not script.is_escape_test("sweep-1", {**first_stage, "stop_after_escapes": 1})
    assert not script.is_escape_test("sweep-2", {"stop_when_melted": True, "f_hz": 78.0})
    assert not script.is_escape_test("sweep-3", {**first_stage, "margin": 0.16})  # not the study's box
