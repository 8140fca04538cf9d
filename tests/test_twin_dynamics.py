"""The twin on small scenes: energy conservation, the vibrated plate, corner-on-face impacts, the
stability bound, and the dense lattice at Γ = 2. Each assertion can fail."""

import math
from dataclasses import replace

import numpy as np
import pytest

from drivers.protocol import QuenchProtocol, Segment
from twin.accuracy_scenes import tumbling_box
from twin.engine import NumericalInstability, Simulation, StepTooLarge
from twin.kernels import integrate as I
from twin.scene import Materials, Scene, cubes_at

D = 5e-3


def still(duration: float) -> QuenchProtocol:
    return QuenchProtocol((Segment(0.0, 60.0, duration),), quench_index=0)


@pytest.mark.parametrize(("divisor", "seed", "shared"), [(1, 3, False), (4, 3, False), (1, 10, False),
                                                         (1, 3, True)])
def test_energy_is_conserved_without_damping_and_friction(divisor, seed, shared):
    """ε = 1 and μ = 0 everywhere: 4 tumbling cubes in a small box under gravity keep their energy
    (kinetic + gravitational + elastic) within 1e-3 over more than 100 collisions, at the recommended
    step and at a quarter of it. (Over 12 starting states at the recommended step the worst error in
    0.5 s has median 2.6e-4 and maximum 4.7e-4, in 1 s 3.0e-4 and 5.0e-4; with each onset window's
    closing rate advanced by its own contact's force alone, 4.2e-4 and 1.2e-3; without the spring's
    onset averaged over the kick's window, twin.kernels.contacts.onset_spring, median 5e-3. State 10
    is the one that failed with the own-force advance: 1.2e-3.)"""
    scene, state = tumbling_box(seed)
    scene = replace(scene, materials=replace(scene.materials, shared_contacts=shared))
    dt = Simulation(scene, still(1.0), initial=state).dt / divisor
    sim = Simulation(scene, still(1.0), initial=state, dt=dt, frame_interval_s=1e-4)
    onsets = []
    before = {"pairs": set(), "walls": set()}

    def count(_frame):
        # a collision = a cube pair, or a cube and the box, that start touching (sampled every 10 steps)
        pairs_now = {tuple(p) for p in sim.pairs[sim.pact > 0]}
        walls_now = set(np.flatnonzero(sim.wen > 0))
        onsets.append(len(pairs_now - before["pairs"]) + len(walls_now - before["walls"]))
        before["pairs"], before["walls"] = pairs_now, walls_now

    sim.on_frame = count

    def between_collisions():
        # compare energies when nothing touches: inside a contact of ~6 steps the leapfrog's energy
        # oscillates by a few % around the conserved value
        while (sim.pact > 0).any() or (sim.wen > 0).any():
            sim.run(until=sim.t + sim.dt)
        return sim.energy()["total"]

    e0 = between_collisions()
    worst = 0.0
    for k in range(1, 6):
        sim.run(until=0.1 * k)
        worst = max(worst, abs(between_collisions() - e0) / e0)
    assert sum(onsets) >= 100, sum(onsets)
    assert worst < 1e-3, worst


def plate_run(gamma: float, periods: int):
    scene = Scene(lattice=(1, 1), box_m=(0.03, 0.03))
    mat = scene.materials
    f = 60.0
    proto = QuenchProtocol((Segment(gamma, f, periods / f),), quench_index=0)
    z0 = 0.5 * D - mat.mass_kg * 9.80665 / (4 * mat.k_n)
    sim = Simulation(scene, proto, initial=cubes_at([[0.015, 0.015, z0]]))
    sim.frame_interval_s = sim.dt
    sim.steps_per_frame = 1
    touching = []
    sim.on_frame = lambda fr: touching.append((fr.t, sim.wen[0] > 0))
    sim.run()
    return np.array(touching), proto


def test_cube_never_leaves_a_plate_shaken_below_gamma_1():
    touching, _ = plate_run(0.9, 12)
    assert touching[:, 1].all()


def test_cube_takes_off_at_the_phase_where_the_plate_decelerates_faster_than_g():
    gamma = 1.2
    touching, proto = plate_run(gamma, 12)
    table = proto.plate().table()
    omega, phase0 = table[0, 2], table[0, 3]
    t, on = touching[:, 0], touching[:, 1].astype(bool)
    after = t > 0.1  # past the shaker's 5 ms start-up transient
    leaving = t[1:][after[1:] & on[:-1] & ~on[1:]]
    # the first take-off of each period (the cube then lands and chatters before the next one)
    period = np.floor((omega * leaving + phase0) / (2 * np.pi))
    takeoffs = leaving[np.r_[True, np.diff(period) > 0]]
    assert takeoffs.size >= 4
    phases = np.degrees(np.mod(omega * takeoffs + phase0, 2 * np.pi))
    expected = math.degrees(math.asin(1.0 / gamma))  # -A ω² sin φ = -g
    assert np.all(np.abs(phases - expected) < 3.0), (phases, expected)


def corner_drop(model: str):
    """Cube A, a vertex pointing down, falls at 0.3 m/s onto the centre of cube B's top face (no
    gravity, B free). Returns the smallest centre distance reached and the final relative velocity."""
    scene = Scene(lattice=(2, 1), model=model, box_m=(0.05, 0.05), gravity=(0.0, 0.0, 0.0), walls=False)
    mat = scene.materials
    axis = np.cross([1.0, 1.0, 1.0], [0.0, 0.0, -1.0])
    axis /= np.linalg.norm(axis)
    ang = math.acos(-1 / math.sqrt(3))
    q = np.r_[math.cos(ang / 2), math.sin(ang / 2) * axis]
    touch = 0.5 * D + mat.r_s + mat.half_core * math.sqrt(3)  # spherocube: vertex sphere on the face
    zb = 0.02
    state = cubes_at([[0.025, 0.025, zb + touch + 2e-4], [0.025, 0.025, zb]], [q, [1, 0, 0, 0]],
                     velocities=[[0, 0, -0.3], [0, 0, 0]])
    sim = Simulation(scene, still(0.02), initial=state, frame_interval_s=1e-5)
    closest = []
    sim.on_frame = lambda fr: closest.append(np.linalg.norm(fr.positions[0] - fr.positions[1]))
    sim.run()
    return min(closest), sim.vel[0, 2] - sim.vel[1, 2], touch, mat


def test_corner_first_drop_bounces_off_a_spherocube_face():
    dmin, v_rel, touch, mat = corner_drop("spherocube")
    assert v_rel > 0.05  # bounced: the cubes separate
    assert dmin > touch - 0.05 * mat.r_s  # the vertex stopped at the face, within 5 % of r_s


def test_corner_first_drop_into_the_wireframe_face_opening():
    """The study's wireframe has no faces: the vertex sphere (0.2 d wide) goes through the 0.6 d
    opening of the face and the cubes interpenetrate until edges meet edges, far deeper than a
    spherocube allows. This documents that behaviour (a reason for the spherocube model)."""
    dmin, _, touch, mat = corner_drop("wireframe")
    assert dmin < touch - 2 * mat.r_s


def test_a_step_beyond_the_stability_bound_is_refused():
    scene = Scene(lattice=(6, 6))
    proto = QuenchProtocol.quench(1.68, 2.0, prep_s=0, f_hz=60, duration_s=0.2)
    ref = Simulation(scene, proto)
    assert ref.dt < ref.bound.dt_bound < 2.0 / ref.bound.omega_max
    with pytest.raises(StepTooLarge, match="stability bound"):
        Simulation(scene, proto, dt=1.2 * ref.bound.dt_bound)


def test_forced_large_step_raises_numerical_instability_in_the_dense_lattice():
    scene = Scene(lattice=(6, 6), spacing=1.0, height=0.5)  # cubes in face contact from the start
    proto = QuenchProtocol.quench(1.68, 2.0, prep_s=0, f_hz=60, duration_s=0.2)
    bound = Simulation(scene, proto).bound
    sim = Simulation(scene, proto, dt=2.5 * bound.dt_bound, force_dt=True)
    with pytest.raises(NumericalInstability, match="dt"):
        sim.run()
    assert sim.t < 0.2


def test_step_status_reports_an_overlap_beyond_the_limit_on_a_plane_or_a_pair():
    flags, wov, pov = np.zeros(5, dtype=np.int64), np.full(5, 1e-6), np.full(7, 1e-6)
    assert I.step_status(flags, wov, pov, 2e-6) == I.STATUS_OK
    flags[3] = I.STATUS_REBUILD
    assert I.step_status(flags, wov, pov, 2e-6) == I.STATUS_REBUILD
    for ov in (wov, pov):
        ov[-1] = 3e-6
        assert I.step_status(flags, wov, pov, 2e-6) == I.STATUS_OVERLAP
        ov[-1] = 1e-6
    pov[0] = 3e-6
    flags[3], flags[1] = I.STATUS_OK, I.STATUS_BAD  # a NaN or runaway cube: reported as such, not its overlap
    assert I.step_status(flags, wov, pov, 2e-6) == I.STATUS_BAD


DENSE_MARGIN = 0.1
"""λ / d that gives a 10 × 10 layer the study's filling fraction, 0.98 (30 × 30 in a box 30.3 d wide)."""


@pytest.fixture(scope="module")
def lattices_at_gamma_2():
    """λ / d → (scene, simulation, frames) of the 10 × 10 layer after 2 s at Γ = 2."""
    out = {}
    for margin in (DENSE_MARGIN, 0.3):
        scene = Scene(lattice=(10, 10), margin=margin)
        proto = QuenchProtocol.quench(1.68, 2.0, prep_s=0, f_hz=60, duration_s=2.0)
        sim = Simulation(scene, proto, seed=0, frame_interval_s=0.05)
        frames = []
        sim.on_frame = frames.append
        sim.run()
        out[margin] = scene, sim, frames
    return out


def test_lattice_at_gamma_2_stays_crystalline(lattices_at_gamma_2):
    for margin, (scene, sim, frames) in lattices_at_gamma_2.items():
        sites = scene.lattice_sites()
        for fr in frames:
            height = fr.positions[:, 2] - fr.floor_z
            assert height.max() < 0.9 * D, margin  # nobody climbed onto the layer
            assert np.abs(fr.positions[:, :2] - sites[:, :2]).max() < 0.5 * D, margin  # nobody left its site
        assert sim.max_overlap_m < 0.005 * D, margin


def test_no_cube_of_the_dense_lattice_at_gamma_2_rotates_more_than_10_degrees(lattices_at_gamma_2):
    """At the study's density. With the study's λ = 0.3 d a 10 × 10 layer fills only 94 % of its box
    and its hopping cubes rock further: 8.9–10.2° (benchmarks/lattice_rotation.py, seeds 0–3, frames
    every 50 ms; 9.6–10.4° at a quarter of the step), where at 98 % they stay within 3.7–4.5°
    (3.7–4.2°) and the study's own 30 × 30 within 6.4–7.1° (seeds 0–2, every 10 ms)."""
    _, _, frames = lattices_at_gamma_2[DENSE_MARGIN]
    for fr in frames:
        rotation = np.degrees(2 * np.arccos(np.clip(np.abs(fr.orientations[:, 0]), 0, 1)))
        assert rotation.max() < 10.0


@pytest.mark.parametrize(("model", "shared"), [("spherocube", False), ("wireframe", False),
                                               ("spherocube", True)])
def test_cube_resting_on_a_cube_face_stays_put(model, shared):
    """Face on face. Aligned, the contact is 4 coincident corners seen from both cubes (8 springs): the
    top cube sinks by mg/(8 k_n). Shifted by a quarter side, it is carried by the 4 corners of the
    overlap rectangle (spheres on spheres, and on edge cylinders for the wireframe): it rests level
    without tipping or sliding off."""
    scene = Scene(lattice=(2, 1), model=model, box_m=(0.05, 0.05), walls=False,
                  materials=Materials(shared_contacts=shared))
    mat = scene.materials
    w = mat.mass_kg * 9.80665
    bottom = 0.5 * D - 2 * w / (4 * mat.k_n)
    for shift in (0.0, 0.25 * D):
        sim = Simulation(scene, still(0.6), initial=cubes_at([[0.025, 0.025, bottom],
                                                              [0.025 + shift, 0.025, bottom + D]]))
        sim.run()
        assert np.abs(sim.vel).max() < 1e-4
        assert abs(sim.pos[1, 0] - (0.025 + shift)) < 1e-6  # no sliding off
        for c in (0, 1):
            up = np.abs(sim.R[c, 2, :]).max()
            assert math.degrees(math.acos(min(1.0, up))) < 0.05  # level
        if shift == 0.0:
            sink = D - (sim.pos[1, 2] - sim.pos[0, 2])
            assert abs(sink - w / (8 * mat.k_n)) < 0.01 * w / (8 * mat.k_n)
