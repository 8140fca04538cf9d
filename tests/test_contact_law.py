"""The contact law, cube by cube: a cube landing flat, on an edge or on a vertex, on the floor and on
another cube, rebounds with the restitution set when the contacts are shared (Materials.shared_contacts);
a cube on a tilted floor sticks below atan μ_w and slides above it; a cube pushed across another
decelerates at μ_m g. docs/contact_law.md gives the law and the figures these scenes reproduce."""

import math

import numpy as np
import pytest

from drivers.protocol import G
from twin.contact_scenes import LANDINGS, TARGETS, V_IMPACT, recommended_dt, restitution, still
from twin.engine import Simulation
from twin.scene import Materials, Scene, cubes_at

PHASES = 8  # impacts per case, each meeting the contact 1/8 step later than the one before
TARGET_OF = {"floor": "restitution_wall", "cube": "restitution_cube"}
CASES = [(on, landing) for on in TARGETS for landing in LANDINGS]


@pytest.mark.parametrize(("on", "landing"), CASES)
def test_shared_contacts_rebound_with_the_restitution_set(on, landing):
    """At the recommended step a contact lasts a few steps, so one impact's restitution depends on
    where in a step it begins: the mean over the phases is within 5 % of the value set. With 8× smaller
    steps every impact is within 1 %."""
    mat = Materials(shared_contacts=True)
    target = getattr(mat, TARGET_OF[on])
    dt = recommended_dt(mat)
    eps = [restitution(on, landing, mat, dt, k / PHASES) for k in range(PHASES)]
    assert abs(np.mean(eps) - target) < 0.05 * target, eps
    fine = [restitution(on, landing, mat, dt / 8, f) for f in (0.0, 0.5)]
    for e in fine:
        assert abs(e - target) < 0.01 * target, fine


@pytest.mark.parametrize("on", TARGETS)
def test_unshared_contacts_damp_a_vertex_landing_too_little(on):
    """Without sharing each dashpot is set for the flat configuration: a landing on one vertex, with
    a single dashpot, rebounds more than 5 % above the value set (docs/contact_law.md: floor 0.89 for
    0.8, cube 0.82 for 0.6), while a flat landing keeps it."""
    mat = Materials()
    target = getattr(mat, TARGET_OF[on])
    dt = recommended_dt(mat) / 8
    assert restitution(on, "vertex", mat, dt) > 1.05 * target
    assert abs(restitution(on, "flat", mat, dt) - target) < 0.01 * target


@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("offset_deg", [-0.5, 0.5])
def test_a_cube_sticks_below_and_slides_above_the_floors_friction_angle(shared, offset_deg):
    mat = Materials(shared_contacts=shared)
    mu = mat.friction_wall
    theta = math.atan(mu) + math.radians(offset_deg)
    g = (G * math.sin(theta), 0.0, -G * math.cos(theta))  # the floor tilted by θ about y
    scene = Scene(lattice=(1, 1), box_m=(1.0, 0.05), walls=False, gravity=g, materials=mat)
    z0 = 0.5 * mat.side_m - mat.mass_kg * G * math.cos(theta) / (4 * mat.k_n)
    sim = Simulation(scene, still(1.3), initial=cubes_at([[0.1, 0.025, z0]]))
    ts, xs = [], []
    for k in range(2, 13):
        sim.run(until=0.1 * k)
        ts.append(sim.t)
        xs.append(sim.pos[0, 0])
    if offset_deg < 0:
        assert abs(xs[-1] - xs[0]) < 1e-6, xs  # no creep beyond 1 µm in 1 s
    else:
        acc = 2 * np.polyfit(ts, xs, 2)[0]
        expected = G * (math.sin(theta) - mu * math.cos(theta))  # 0.087 m/s² at 0.5° above the angle
        assert abs(acc - expected) < 0.01 * expected, (acc, expected)


@pytest.mark.parametrize("shared", [False, True])
def test_a_cube_pushed_across_another_decelerates_at_mu_m_g(shared):
    """The upper cube of a stack slides across the lower one, which the floor holds (μ_w 2.0): the
    Coulomb limit of the cube–cube contact brakes it at μ_m g."""
    mat = Materials(shared_contacts=shared, friction_wall=2.0)
    d = mat.side_m
    squeeze = mat.mass_kg * G / (4 * mat.k_n)  # each of the 4 vertex springs under the upper cube
    z_low = 0.5 * d - 2 * squeeze
    z_up = z_low + d - squeeze
    v0 = 0.05
    scene = Scene(lattice=(2, 1), box_m=(0.05, 0.05), walls=False, materials=mat)
    sim = Simulation(scene, still(0.05), initial=cubes_at([[0.025, 0.025, z_low], [0.025, 0.025, z_up]],
                                                           velocities=[[0, 0, 0], [v0, 0, 0]]))
    ts, vs = [], []
    for k in range(1, 31):
        sim.run(until=k * 5e-4)
        ts.append(sim.t)
        vs.append(sim.vel[1, 0] - sim.vel[0, 0])
    ts, vs = np.array(ts), np.array(vs)
    sliding = (vs > 0.15 * v0) & (vs < 0.85 * v0)
    assert sliding.sum() >= 5, vs
    decel = -np.polyfit(ts[sliding], vs[sliding], 1)[0]
    expected = mat.friction_cube * G
    assert abs(decel - expected) < 0.02 * expected, (decel, expected)
    assert abs(sim.vel[0, 0]) < 1e-3  # the floor held the lower cube


def test_crossed_edges_rebound_with_the_cube_restitution():
    """Two cubes meeting edge to edge, their edges crossed at right angles at their middles: no
    vertex is anywhere near the other cube, so the edge–edge term alone must stop the upper cube and
    send it back with the restitution set (the mean over the phases within 5 %, as for the landings).
    An edge pair culled wrongly lets the cubes pass through each other."""
    mat = Materials(shared_contacts=True)
    h, r = mat.half_core, mat.r_s
    c, s = math.cos(math.pi / 8), math.sin(math.pi / 8)
    turned_x, turned_y = [c, s, 0.0, 0.0], [c, 0.0, s, 0.0]  # 45°: an edge along x on top, along y below
    dt = recommended_dt(mat)
    scene = Scene(lattice=(2, 1), box_m=(0.1, 0.1), gravity=(0.0, 0.0, 0.0), walls=False, materials=mat)
    eps = []
    for k in range(PHASES):
        z_up = 0.03 + 2 * (h * math.sqrt(2) + r) + 1e-4 + k / PHASES * V_IMPACT * dt
        sim = Simulation(scene, still(0.004), dt=dt,
                         initial=cubes_at([[0.05, 0.05, 0.03], [0.05, 0.05, z_up]], [turned_x, turned_y],
                                          velocities=[[0, 0, 0], [0, 0, -V_IMPACT]]))
        sim.run()
        assert 0.0 < sim.max_overlap_m < 0.1 * r
        eps.append((sim.vel[1, 2] - sim.vel[0, 2]) / V_IMPACT)
    assert abs(np.mean(eps) - mat.restitution_cube) < 0.05 * mat.restitution_cube, eps
