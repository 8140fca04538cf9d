"""The shared protocol / plate-motion interface: steady Γ, continuity at a switch, round trip."""

import math

import numpy as np
import pytest

from drivers.protocol import G, ProtocolError, QuenchProtocol, Segment


def test_quench_protocol_times():
    p = QuenchProtocol.quench(1.68, 3.36, f0_hz=125, f_hz=78, prep_s=2.0, duration_s=10.0)
    assert p.t_start == -2.0
    assert p.t_end == 10.0
    assert p.gamma0 == 1.68 and p.gamma_f == 3.36
    assert p.segment_at(-0.5).f_hz == 125
    assert p.segment_at(0.0).f_hz == 78


def test_steady_state_gamma_matches_segment():
    p = QuenchProtocol.quench(1.68, 3.36, prep_s=1.0, duration_s=2.0)
    plate = p.plate()
    for t0, seg in ((-0.5, p.segments[0]), (1.5, p.segments[1])):
        t = t0 + np.linspace(0, 1 / seg.f_hz, 400, endpoint=False)
        _, _, a = plate.state(t)
        assert (a.max() - a.min()) / 2 / G == pytest.approx(seg.gamma, rel=1e-3)


def test_displacement_and_velocity_continuous_at_switch():
    p = QuenchProtocol.quench(1.68, 3.36, prep_s=0.5013, duration_s=1.0)
    plate = p.plate()
    eps = 1e-9
    z0, v0, _ = plate.state(-eps)
    z1, v1, _ = plate.state(eps)
    seg = p.segments[1]
    assert abs(z1 - z0) < 1e-6 * seg.amplitude_m
    assert abs(v1 - v0) < 1e-5 * seg.amplitude_m * seg.omega


def test_first_segment_starts_from_rest():
    p = QuenchProtocol.quench(0.0, 2.0, prep_s=0, f_hz=60, duration_s=1.0)
    z, v, _ = p.plate().state(0.0)
    assert z == pytest.approx(0.0, abs=1e-15) and v == pytest.approx(0.0, abs=1e-12)


def test_round_trip_and_bad_values():
    p = QuenchProtocol.quench(1.68, 4.0, prep_s=3, duration_s=7)
    assert QuenchProtocol.from_dict(p.to_dict()) == p
    with pytest.raises(ProtocolError, match="f_hz"):
        Segment(2.0, -5.0, 1.0)
    with pytest.raises(ProtocolError, match="gamma"):
        Segment(-1.0, 60.0, 1.0)
    with pytest.raises(ProtocolError, match="duration_s"):
        Segment(1.0, 60.0, math.nan)
