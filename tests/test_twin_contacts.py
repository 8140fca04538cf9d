"""Single-cube and two-cube validation of the twin's contact law: rest on the floor, restitution,
static and sliding friction, momentum conservation. Small scenes; each assertion can fail."""

import math

import numpy as np
import pytest

from drivers.protocol import G, QuenchProtocol, Segment
from twin.engine import Simulation
from twin.scene import Materials, Scene, cubes_at

D = 5e-3


def still(duration: float) -> QuenchProtocol:
    """A floor at rest at z = 0 for ``duration`` s."""
    return QuenchProtocol((Segment(0.0, 60.0, duration),), quench_index=0)


def test_cube_comes_to_rest_flat_with_the_overlap_k_predicts():
    mat = Materials()
    scene = Scene(lattice=(1, 1), box_m=(0.03, 0.03))
    tilt = np.array([math.cos(0.05), math.sin(0.05), 0.0, 0.0])  # 5.7° about x: lands on an edge first
    sim = Simulation(scene, still(1.5), initial=cubes_at([[0.015, 0.015, 0.5 * D + 2e-3]], [tilt]))
    sim.run()
    z = sim.pos[0, 2]
    predicted = 0.5 * D - mat.mass_kg * G / (4 * mat.k_n)  # 4 vertex springs carry mg
    assert abs((0.5 * D - z) - (0.5 * D - predicted)) < 0.01 * (0.5 * D - predicted)
    up = np.abs(sim.R[0, 2, :]).max()  # the most vertical body axis (a yaw about z is allowed)
    assert math.degrees(math.acos(min(1.0, up))) < 0.01  # flat again
    assert np.abs(sim.vel).max() < 1e-6


def test_flat_drop_rebounds_with_the_wall_restitution():
    mat = Materials()
    scene = Scene(lattice=(1, 1), box_m=(0.03, 0.03), gravity=(0.0, 0.0, 0.0))
    v_in = -0.3
    sim = Simulation(scene, still(0.02),
                     initial=cubes_at([[0.015, 0.015, 0.5 * D + 1e-4]], velocities=[[0, 0, v_in]]))
    sim.run(until=0.01)
    eps = sim.vel[0, 2] / -v_in
    assert abs(eps - mat.restitution_wall) < 0.03 * mat.restitution_wall, eps


def face_collision(dt=None, gap=1e-4, v=0.1):
    scene = Scene(lattice=(2, 1), box_m=(0.1, 0.1), gravity=(0.0, 0.0, 0.0), walls=False)
    z = 0.03  # far above the floor
    sim = Simulation(scene, still(0.005), dt=dt, initial=cubes_at(
        [[0.05 - 0.5 * D - gap, 0.05, z], [0.05 + 0.5 * D + gap, 0.05, z]],
        velocities=[[v, 0, 0], [-v, 0, 0]]))
    sim.run()
    return (sim.vel[1, 0] - sim.vel[0, 0]) / (2 * v), sim.dt


def test_face_to_face_collision_gives_the_cube_restitution():
    """At the recommended dt a face-to-face contact (8 springs in parallel, reduced mass m/2) lasts
    only ~5.6 steps, so one collision's restitution depends on where in a step the faces meet: it
    scatters by up to ±10 % (0.55–0.68 for ε = 0.6, measured). The mean over impact phases is the
    chosen ε within 3 %; with 8× smaller steps every single collision is within 3 %."""
    mat = Materials()
    dt = Simulation(Scene(lattice=(1, 1)), still(0.01)).dt  # the recommended step
    # each cube's gap grows by 0.1 m/s · dt / 8 per sample: the faces meet 1/8 step later each time
    eps = [face_collision(gap=1e-4 + k * 0.1 * dt / 8)[0] for k in range(8)]
    assert abs(np.mean(eps) - mat.restitution_cube) < 0.03 * mat.restitution_cube, eps
    assert np.ptp(eps) > 0.01  # the phase dependence is real (if it vanished, tighten the test)
    fine = [face_collision(dt=dt / 8, gap=1e-4 + 0.1 * f * dt / 8) for f in (0.0, 0.33, 0.66)]
    for e, _ in fine:
        assert abs(e - mat.restitution_cube) < 0.03 * mat.restitution_cube, fine


def test_corner_impact_is_less_damped_than_the_flat_one():
    """Documents the calibration: dashpots are set for 4 parallel vertex contacts (a flat landing),
    so a single-vertex landing loses less energy."""
    mat = Materials()
    scene = Scene(lattice=(1, 1), box_m=(0.03, 0.03), gravity=(0.0, 0.0, 0.0))
    # body diagonal (1,1,1) turned onto -z: one vertex down
    axis = np.cross([1, 1, 1], [0, 0, -1]) / np.linalg.norm(np.cross([1, 1, 1], [0, 0, -1]))
    ang = math.acos(-1 / math.sqrt(3))
    q = np.r_[math.cos(ang / 2), math.sin(ang / 2) * axis]
    h = mat.half_core
    z0 = h * math.sqrt(3) + mat.r_s + 1e-4
    sim = Simulation(scene, still(0.01), initial=cubes_at([[0.015, 0.015, z0]], [q],
                                                          velocities=[[0, 0, -0.3]]))
    sim.run()
    assert sim.vel[0, 2] > mat.restitution_wall * 0.3  # rebound faster than a flat landing would give
    assert sim.max_overlap_m < 0.5 * mat.r_s


@pytest.mark.parametrize("factor", [0.8, 1.5])
def test_friction_on_an_inclined_floor(factor):
    mat = Materials()
    mu = mat.friction_wall
    theta = factor * math.atan(mu)
    g = (G * math.sin(theta), 0.0, -G * math.cos(theta))  # the floor tilted by θ about y
    scene = Scene(lattice=(1, 1), box_m=(1.0, 0.05), walls=False, gravity=g)
    z0 = 0.5 * D - mat.mass_kg * G * math.cos(theta) / (4 * mat.k_n)
    sim = Simulation(scene, still(1.3), initial=cubes_at([[0.1, 0.025, z0]]))
    sim.run(until=0.2)
    x1, t1 = sim.pos[0, 0], sim.t
    if factor < 1:
        sim.run(until=1.2)
        assert abs(sim.pos[0, 0] - x1) < 1e-6  # no creep beyond 1 µm in 1 s
    else:
        xs, ts = [x1], [t1]
        for k in range(1, 7):
            sim.run(until=0.2 + 0.05 * k)
            xs.append(sim.pos[0, 0])
            ts.append(sim.t)
        acc = 2 * np.polyfit(ts, xs, 2)[0]
        expected = G * (math.sin(theta) - mu * math.cos(theta))
        assert abs(acc - expected) < 0.05 * expected, (acc, expected)


def oblique_floor_impact(mat: Materials, dt: float) -> np.ndarray:
    """A flat cube landing on the floor at 0.3 m/s down and 0.3 m/s along x (no gravity): its velocity
    after the impact, m/s."""
    scene = Scene(lattice=(1, 1), box_m=(0.1, 0.1), gravity=(0.0, 0.0, 0.0), materials=mat)
    sim = Simulation(scene, still(0.01), dt=dt, initial=cubes_at(
        [[0.05, 0.05, 0.5 * D + 1e-4]], velocities=[[0.3, 0.0, -0.3]]))
    sim.run()
    return sim.vel[0].copy()


def test_the_floor_takes_its_own_tangential_stiffness():
    """kt_over_kn_wall sets the planes' k_t apart from the cube–cube one: a single cube on the floor
    moves as with the default materials when the planes keep 2/7, and loses far less of its sliding
    speed in an impact when they follow a soft cube–cube k_t (the tangential spring does not load
    within the contact's ~0.1 ms)."""
    dt = 5e-6
    default = oblique_floor_impact(Materials(), dt)
    split = oblique_floor_impact(Materials(kt_over_kn=0.003, kt_over_kn_wall=2 / 7), dt)
    soft = oblique_floor_impact(Materials(kt_over_kn=0.003), dt)
    assert np.array_equal(split, default)
    lost_default, lost_soft = 0.3 - default[0], 0.3 - soft[0]
    assert lost_default > 0.02  # friction does act on the default floor
    assert lost_soft < 0.25 * lost_default, (lost_soft, lost_default)
    with pytest.raises(ValueError, match="kt_over_kn_wall"):
        Materials(kt_over_kn_wall=0.0)


def test_free_collision_conserves_linear_and_angular_momentum():
    mat = Materials()
    scene = Scene(lattice=(2, 1), box_m=(0.1, 0.1), gravity=(0.0, 0.0, 0.0), walls=False)
    z = 0.03
    rot = np.array([math.cos(0.2), 0.0, math.sin(0.2), 0.0])
    state = cubes_at([[0.05 - 0.55 * D, 0.05, z], [0.05 + 0.55 * D, 0.05 + 0.2 * D, z + 0.1 * D]],
                     [[1, 0, 0, 0], rot], velocities=[[0.2, 0.01, 0.0], [-0.15, -0.02, -0.01]],
                     angular_velocities=[[0, 0, 30.0], [5.0, -10.0, 0.0]])
    sim = Simulation(scene, still(0.02), initial=state)

    def momenta():
        p = mat.mass_kg * sim.vel.sum(axis=0)
        l_orb = mat.mass_kg * np.cross(sim.pos, sim.vel).sum(axis=0)
        return p, l_orb + mat.inertia * sim.omg.sum(axis=0)

    p0, l0 = momenta()
    sim.run()
    p1, l1 = momenta()
    assert sim.max_overlap_m > 0  # they did collide
    assert np.linalg.norm(sim.vel[0] - state.velocities[0]) > 0.05
    assert np.abs(p1 - p0).max() < 1e-12 * np.abs(p0).max() * 1e3
    assert np.abs(l1 - l0).max() < 1e-9 * np.abs(l0).max()


@pytest.mark.parametrize("delta_over_s", [-1.5, -1.0, -0.6, 0.0, 0.3, 0.99, 1.0, 2.0])
def test_spring_onset_is_the_mean_over_the_kicks_window(delta_over_s):
    # the kick at t carries the spring over [t - dt/2, t + dt/2]: along a straight path at the rate
    # u that is the mean of max(δ', 0), and the potential G integrates it
    from twin.kernels.contacts import onset_spring
    u, dt = 0.2, 1e-5
    s = 0.5 * u * dt
    delta = delta_over_s * s
    g, pot, phi = onset_spring(delta, u, dt, 1.0)
    path = delta + u * np.linspace(-0.5 * dt, 0.5 * dt, 200001)
    assert g == pytest.approx(np.maximum(path, 0.0).mean(), rel=1e-4, abs=1e-12 * s)
    assert phi == pytest.approx((path > 0).mean(), abs=1e-4)
    dd = 1e-4 * s
    g_lo, pot_lo, _ = onset_spring(delta - dd, u, dt, 1.0)
    g_hi, pot_hi, _ = onset_spring(delta + dd, u, dt, 1.0)
    assert (pot_hi - pot_lo) / (2 * dd) == pytest.approx(g, rel=1e-3, abs=1e-9 * s)
    # far from the kink nothing changes, and the window never exceeds its cap
    assert onset_spring(3 * s, u, dt, 1.0)[0] == 3 * s
    assert onset_spring(-0.5 * s, u, dt, 0.1 * s)[0] == 0.0
