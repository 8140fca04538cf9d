"""The selector picks the cheapest preset and lattice meeting a request and says why; the plate-only
scene gives Γ(t) without the particle engine."""

import math

import numpy as np
import pytest

from drivers.protocol import QuenchProtocol
from twin import selector
from twin.plate_only import plate_run
from twin.presets import PRESETS
from twin.selector import SceneRequest, SelectionError, choose


def test_plate_only_needs_no_particle_engine():
    pick = choose(SceneRequest(needs={"gamma": 0.01}))
    assert pick.plate_only and pick.preset is None and pick.lattice == 0
    assert "no particle engine" in pick.reason


def test_cheapest_preset_meeting_the_tolerances():
    loose = PRESETS["draft"].stated_errors["restitution"]
    assert choose(SceneRequest(needs={"restitution": loose})).preset == "draft"
    # the draft's contact time is off by its softer springs: a contact-time need rules it out
    pick = choose(SceneRequest(needs={"restitution": loose, "contact_time": 0.1}))
    assert pick.preset == "standard"
    assert "draft misses contact_time" in pick.reason
    tight = PRESETS["reference"].stated_errors["contact_time"]
    assert choose(SceneRequest(needs={"contact_time": tight})).preset == "reference"


def test_unmeetable_request_names_the_need_and_the_best_available():
    with pytest.raises(SelectionError, match=r"contact_time ≤ 1e-05 \(best stated: 0.002\)"):
        choose(SceneRequest(needs={"contact_time": 1e-5}))


def test_layer_needs_keep_the_calibrated_model_and_the_lattice_without_data(monkeypatch):
    monkeypatch.setattr(selector, "FINITE_SIZE", {})
    pick = choose(SceneRequest(needs={"tau_m": 0.2}, lattice=30))
    assert (pick.preset, pick.lattice) == ("standard", 30)
    assert "no finite-size measurement" in pick.reason
    monkeypatch.setattr(selector, "FINITE_SIZE", {10: {"tau_m_rel_err": 0.5}, 16: {"tau_m_rel_err": 0.1},
                                                   30: {"tau_m_rel_err": 0.0}})
    assert choose(SceneRequest(needs={"tau_m": 0.2}, lattice=30)).lattice == 16
    assert choose(SceneRequest(needs={"tau_m": 0.05}, lattice=30)).lattice == 30


def test_measured_finite_size_answers_phi_s_and_tau_m_on_a_smaller_lattice():
    # Φ_s(1 s) at Γ = 4.25: 10 × 10 is within 0.49 % of 30 × 30, 16 × 16 within 0.26 %, 20 × 20 0.39 %
    assert choose(SceneRequest(needs={"phi_s": 0.01}, lattice=30)).lattice == 10
    assert choose(SceneRequest(needs={"phi_s": 0.004}, lattice=30)).lattice == 16
    assert choose(SceneRequest(needs={"phi_s": 0.002}, lattice=30)).lattice == 30
    # τ_m at Γ_f = 8: 10 × 10 melts 43 % sooner than 30 × 30, 16 × 16 20 %, 20 × 20 22 %
    assert choose(SceneRequest(needs={"tau_m": 0.5}, lattice=30)).lattice == 10
    assert choose(SceneRequest(needs={"tau_m": 0.25}, lattice=30)).lattice == 16
    assert choose(SceneRequest(needs={"tau_m": 0.1}, lattice=30)).lattice == 30
    assert choose(SceneRequest(needs={"tau_m": 0.25, "phi_s": 0.003}, lattice=30)).lattice == 16
    assert choose(SceneRequest(needs={"tau_m": 0.5, "phi_s": 0.003}, lattice=30)).lattice == 16


def test_bad_requests_are_named():
    with pytest.raises(ValueError, match="unknown observable 'speed'"):
        SceneRequest(needs={"speed": 1.0})
    with pytest.raises(ValueError, match="tolerance must be a positive"):
        SceneRequest(needs={"restitution": 0})
    with pytest.raises(ValueError, match="at least one observable"):
        SceneRequest(needs={})


def test_plate_only_gamma_follows_the_quench():
    proto = QuenchProtocol.quench(1.68, 3.5, f0_hz=125.0, f_hz=78.0, prep_s=0.5, duration_s=0.5)
    run = plate_run(proto, sample_rate_hz=20000.0)
    steady_before = (run.t > -0.3) & (run.t < -0.01)
    steady_after = run.t > 0.2  # 40 settling times after the switch
    assert np.nanmedian(run.gamma[steady_before]) == pytest.approx(1.68, rel=0.01)
    assert np.nanmedian(run.gamma[steady_after]) == pytest.approx(3.5, rel=0.01)
    assert np.isnan(run.gamma[0])
    # displacement of the steady sine after the switch: A = Γ g / ω²
    amp = 0.5 * (run.z[steady_after].max() - run.z[steady_after].min())
    assert amp == pytest.approx(3.5 * 9.80665 / (2 * math.pi * 78.0) ** 2, rel=1e-3)
    with pytest.raises(ValueError, match="at least 4 samples per period"):
        plate_run(proto, sample_rate_hz=200.0)
