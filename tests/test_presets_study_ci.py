"""The reduced speed–accuracy study and stability map (the CI version of the documented commands)."""

import importlib.util
import sys
from pathlib import Path

import pytest

from twin.presets import PRESETS

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


class _Args:
    ci = True
    repeats = 1


def test_reduced_presets_and_knobs():
    sa = _load("speed_accuracy")
    out = sa.cmd_presets(_Args())
    for name, p in out["presets"].items():
        for obs, err in p["errors"].items():
            assert err <= PRESETS[name].stated_errors[obs], (name, obs, err)
        assert p["cost"]["cube_steps_per_s"] > 0 and p["cost"]["real_time_factor"] > 0
    pts = {(p["knob"], p["value"]): p for p in sa.cmd_knobs(_Args())}
    # a longer step costs accuracy in the contact time; softer contacts lengthen it by √(1/k) − 1
    assert pts[("dt", 0.8)]["errors"]["contact_time"] > pts[("dt", 0.2)]["errors"]["contact_time"]
    assert pts[("stiffness", 0.25)]["errors"]["contact_time"] == pytest.approx(1.0, rel=0.05)
    assert pts[("dt", 0.8)]["steps"] < pts[("dt", 0.2)]["steps"]


def test_reduced_stability_map():
    sm = _load("stability_map")
    outcome = {(r["scene"], r["dt_fraction"]): r["outcome"] for r in sm.run_map(ci=True)}
    assert outcome == {("drop", 0.8): "stable", ("drop", 6.0): "refused", ("crystal", 1.5): "stable"}
