"""The engine's refusal bound sits inside the measured stable region (benchmarks/stability_map.py):
for scenes 1 (drop), 4 (10 × 10 at Γ = 2) and 5 (10 × 10 at Γ = 4.25), a step just inside the bound
runs and stays accurate, one just outside is refused, and beyond the measured edge a forced run
raises NumericalInstability (layers without dashpots) or is refused outright (the drop: before it can
go unstable, its step would carry a cube at the speed limit beyond the overlap limit, 0.5 r_s)."""

import numpy as np
import pytest

from drivers.protocol import QuenchProtocol
from twin import accuracy_scenes as A
from twin.engine import NumericalInstability, Simulation, StepTooLarge
from twin.presets import Settings
from twin.scene import Materials, Scene
from twin.stability import step_bound

GAMMA = {"crystal": 2.0, "melt": 4.25}
LAYER_S = 0.02
UNDAMPED = Materials(restitution_wall=1.0, restitution_cube=1.0)


def _layer(name, fraction, materials=Materials(), force=False):
    """Mean kinetic energy per cube over the second half (J) and the largest overlap (m)."""
    scene = Scene(lattice=(10, 10), materials=materials)
    dt = fraction * step_bound(materials).dt_bound
    ke = []
    sim = Simulation(scene, QuenchProtocol.quench(0.0, GAMMA[name], prep_s=0, f_hz=60.0, duration_s=LAYER_S),
                     seed=0, dt=dt, threads=1, frame_interval_s=LAYER_S / 40, force_dt=force,
                     on_frame=lambda f: ke.append(float((f.velocities ** 2).sum())))
    summ = sim.run()
    return 0.5 * materials.mass_kg * float(np.mean(ke[len(ke) // 2:])) / scene.n, summ.max_overlap_m


def test_drop_just_inside_the_bound_is_accurate():
    res = A.measure_drop(Settings(dt_fraction=0.95))
    assert res.values["restitution"] == pytest.approx(0.8, abs=0.02)
    assert res.values["peak_overlap"] < 0.1 * Materials().r_s


@pytest.mark.parametrize("scene", ["drop", "crystal", "melt"])
def test_just_outside_the_bound_is_refused(scene):
    m = Materials()
    dt = 1.05 * step_bound(m).dt_bound
    sc = Scene(lattice=(1, 1) if scene == "drop" else (10, 10))
    proto = QuenchProtocol.quench(0.0, GAMMA.get(scene, 0.0), prep_s=0, f_hz=60.0, duration_s=0.01)
    with pytest.raises(StepTooLarge, match="exceeds the stability bound"):
        Simulation(sc, proto, dt=dt)


def test_drop_beyond_the_measured_edge_is_refused_even_forced():
    # at 6× the bound a step would carry a cube at the 5 m/s speed limit beyond the overlap limit
    with pytest.raises(StepTooLarge, match="beyond the overlap limit"):
        A.measure_drop(Settings(dt_fraction=6.0, force_dt=True))


@pytest.mark.parametrize("scene", ["crystal", "melt"])
def test_layer_just_inside_the_bound_is_accurate(scene):
    ke_ref, _ = _layer(scene, 0.2)
    ke, overlap = _layer(scene, 0.95)
    assert overlap < 0.1 * Materials().r_s
    assert ke == pytest.approx(ke_ref, rel=0.3)


@pytest.mark.parametrize("scene", ["crystal", "melt"])
def test_undamped_layer_beyond_the_measured_edge_blows_up_when_forced(scene):
    # measured (benchmarks/stability_map.py): stable at 1.5× the (undamped) bound; at 2× the crystal
    # runs too hot (mean kinetic energy +41 %) and the melt still runs; at 2.5× both pass the overlap
    # limit within 0.3 ms. (Before the spring's onset was averaged over the kick's window, both
    # failed at 2×.)
    _layer(scene, 1.5, UNDAMPED, force=True)
    with pytest.raises(NumericalInstability, match="overlap|faster than"):
        _layer(scene, 2.5, UNDAMPED, force=True)
