"""The presets' stated errors, re-measured on the single-cube scenes 1–3 (drop, incline, vibrated plate)
against the converged reference run, and the physics those scenes must reproduce."""

import math

import pytest

from drivers.protocol import G
from twin import accuracy_scenes as A
from twin.presets import PRESETS, REFERENCE, Settings, apply_preset, get
from twin.scene import Scene
from twin.stability import step_bound


@pytest.fixture(scope="module")
def reference():
    return {name: fn(REFERENCE) for name, fn in A.SCENES.items()}


@pytest.fixture(scope="module")
def measured():
    return {}


def _measure(name, measured):
    if name not in measured:
        measured[name] = {s: fn(PRESETS[name].settings) for s, fn in A.SCENES.items()}
    return measured[name]


def test_reference_run_reproduces_the_rigid_limits(reference):
    # the restitution is calibrated to 0.8 for a flat landing; the rest are a rigid block's values
    assert reference["drop"].values["restitution"] == pytest.approx(0.8, abs=0.005)
    th, mu = math.radians(A.INCLINE_ABOVE_DEG), 0.2
    assert reference["incline"].values["slide_accel"] == pytest.approx(
        G * (math.sin(th) - mu * math.cos(th)), rel=1e-3)
    assert abs(reference["incline"].values["creep"]) < 1e-6
    # take-off when the plate decelerates faster than g: asin(1/Γ); the springs' relaxation delays it
    rigid = math.asin(1.0 / A.GAMMA_TAKEOFF)
    assert rigid < reference["plate"].values["takeoff_phase"] < rigid + 0.02
    # contact time of a flat landing on 4 springs in parallel (the dashpot ends it a little early)
    m = Scene().materials
    half_period = math.pi / math.sqrt(4 * m.k_n / m.mass_kg)
    assert 0.85 * half_period < reference["drop"].values["contact_time"] < 1.1 * half_period


@pytest.mark.parametrize("name", list(PRESETS))
def test_stated_errors_hold(name, reference, measured):
    errs = A.errors(_measure(name, measured), reference)
    stated = PRESETS[name].stated_errors
    assert set(stated) == set(A.OBSERVABLES)
    over = {k: (errs[k], stated[k]) for k in stated if errs[k] > stated[k]}
    assert not over, f"{name}: measured error above the stated one (measured, stated): {over}"


def test_softer_contacts_keep_restitution_and_lengthen_contacts(reference, measured):
    # the draft preset's k_n/4: damping re-derived, so ε stays; the contact lasts √4 = 2 times longer
    draft = _measure("draft", measured)["drop"].values
    ref = reference["drop"].values
    assert draft["restitution"] == pytest.approx(0.8, abs=0.01)
    k = PRESETS["draft"].settings.k_scale
    assert draft["contact_time"] / ref["contact_time"] == pytest.approx(1 / math.sqrt(k), rel=0.03)


def test_apply_preset_scales_stiffness_and_step():
    base = Scene(lattice=(4, 4))
    std = apply_preset("standard", base)
    assert std.scene == base and std.dt == step_bound(base.materials).dt_recommended
    draft = apply_preset("draft", base)
    assert draft.scene.materials.k_n == pytest.approx(0.25 * base.materials.k_n)
    assert draft.scene.materials.restitution_wall == base.materials.restitution_wall
    assert draft.dt == pytest.approx(0.8 * step_bound(draft.scene.materials).dt_bound)
    assert draft.dt > std.dt
    assert apply_preset("reference", base).dt < std.dt


def test_bad_preset_and_settings_are_named():
    with pytest.raises(ValueError, match="allowed draft, standard, reference"):
        get("fast")
    with pytest.raises(ValueError, match="k_scale"):
        Settings(k_scale=0)
    with pytest.raises(ValueError, match="model"):
        Settings(model="sphere")
