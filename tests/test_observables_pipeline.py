"""Frames → Φ_s, N_c, τ_m → JMAK: a synthetic melting run read the way the twin worker reads one."""

import math

import numpy as np
import pytest

from twin.fits import fit_jmak
from twin.frame import Frame
from twin.observables import EscapeTracker, LayerObservables, MeltingDetector

D = 5e-3
BOX = 30.3 * D


def expected_solid(gone, lifted):
    """Solid by construction: untouched cubes (index = 30 ix + iy) with at least 3 bonds, counting
    lattice neighbours still in the layer and the walls next to edge cubes."""
    solid = np.ones(900, dtype=bool)
    solid[gone] = False
    in_layer = np.ones((30, 30), dtype=bool)
    in_layer.flat[lifted] = False
    padded = np.pad(in_layer, 1, constant_values=True)  # a wall bonds like a neighbour
    bonds = padded[:-2, 1:-1].astype(int) + padded[2:, 1:-1] + padded[1:-1, :-2] + padded[1:-1, 2:]
    return solid & (bonds.ravel() >= 3)


def test_a_synthetic_melting_run_gives_back_its_rate_onset_and_melting_time():
    """Cubes leave the crystal one by one — turned in place, or lifted onto the layer — so that the
    solid fraction follows exp(−k (t − t0)) by construction (less the few cubes that lifted neighbours
    leave short of bonds); the pipeline must recover k, t0 and the
    time Φ_s reaches the liquid threshold, and count each lifted cube once."""
    rng = np.random.default_rng(8)
    k, t0 = 0.05, 20.0
    off = (30.3 - 29 * 1.001) / 2
    g = (off + 1.001 * np.arange(30)) * D
    x, y = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    order = rng.permutation(900)  # the order in which cubes leave the crystal
    lifted = set(order[::10].tolist())  # every tenth leaver climbs on top of the layer
    obs = LayerObservables(side=D, box=(BOX, BOX))
    tracker = EscapeTracker(side=D)
    det = MeltingDetector(hold_s=2.0)
    times = np.arange(0.0, 80.0, 0.25)
    phi, n_c, built = [], [], []
    for t in times:
        target = 1.0 if t < t0 else math.exp(-k * (t - t0))
        gone = order[: int(round((1 - target) * 900))]
        theta = np.zeros(900)
        theta[gone] = rng.uniform(math.radians(20), math.radians(70), gone.size)
        z = np.full(900, 0.5 * D)
        up = np.array([i for i in gone if i in lifted], dtype=int)
        z[up] = (1.5 + 0.5 * rng.random(up.size)) * D  # bouncing on top, over the hollow next to its site
        shift = np.zeros(900)
        shift[up] = 0.5 * D
        q = np.c_[np.cos(theta / 2), 0 * theta, 0 * theta, np.sin(theta / 2)]
        floor = 0.04 * D * math.sin(2 * math.pi * 60 * t)
        frame = Frame(t=float(t), positions=np.c_[x + shift, y + shift, z + floor], orientations=q,
                      floor_z=floor, side=D, box=(BOX, BOX))
        res = obs.compute(frame)
        tracker.update(frame)
        det.update(frame.t, res.phi_s)
        phi.append(res.phi_s)
        n_c.append(tracker.n_c)
        built.append(expected_solid(gone, up))
        assert np.array_equal(res.solid_mask, built[-1])
    phi = np.array(phi)
    # a cube left standing stays solid unless lifted neighbours leave it fewer than 3 bonds
    assert np.array_equal(phi, [b.mean() for b in built])
    assert n_c[-1] == len([i for i in order[: int(round((1 - math.exp(-k * 60)) * 900))] if i in lifted])
    assert np.all(np.diff(n_c) >= 0)
    fit = fit_jmak(times, phi, gamma_free=False)
    assert fit.k == pytest.approx(k, rel=0.02)
    assert fit.t0 == pytest.approx(t0, abs=0.3)
    tau = det.result(times[-1])
    assert not tau.censored
    assert tau.value_s == pytest.approx(t0 + math.log(1 / 0.2) / k, abs=0.3)
