"""Layer observables on synthetic frames: lattice, liquid, half-melted mix, lifted cubes, τ_m."""

import math

import numpy as np
import pytest

from twin.frame import Frame
from twin.observables import (
    EscapeTracker,
    LayerObservables,
    MeltingDetector,
    ObservableError,
    peak_height,
    radial_distribution,
)

D = 5e-3
BOX = 30.3 * D  # the study's box: 30 d + λ with λ = 0.3 d


def lattice_xy(n=30, a=1.001, x0=None):
    off = (30.3 - (n - 1) * a) / 2 if x0 is None else x0
    g = (off + a * np.arange(n)) * D
    X, Y = np.meshgrid(g, g, indexing="ij")
    return np.c_[X.ravel(), Y.ravel()]


def rsa_xy(n, rng, x_lo=0.5, x_hi=29.8, existing=None):
    """Random sequential addition of centres at least d apart (a non-overlapping liquid), in units of d
    inside [x_lo, x_hi] × [0.5, 29.8]; candidates are drawn in batches to keep it fast."""
    placed = np.empty((0, 2)) if existing is None else np.asarray(existing) / D
    k0 = len(placed)
    for _ in range(2000):
        if len(placed) - k0 >= n:
            break
        cand = np.c_[x_lo + rng.random(500) * (x_hi - x_lo), 0.5 + rng.random(500) * 29.3]
        if len(placed):
            d2 = ((cand[:, None, :] - placed[None, :, :]) ** 2).sum(-1).min(axis=1)
            cand = cand[d2 >= 1.0]
        for p in cand:  # in drawing order, as sequential addition demands
            if len(placed) - k0 >= n:
                break
            if len(placed) == k0 or np.min(((placed[k0:] - p) ** 2).sum(-1)) >= 1.0:
                placed = np.vstack([placed, p])
    assert len(placed) - k0 == n, "RSA could not place all points"
    return placed[k0:] * D


def quat_z(theta):
    theta = np.asarray(theta, dtype=float)
    return np.c_[np.cos(theta / 2), 0 * theta, 0 * theta, np.sin(theta / 2)]


def make_frame(xy, theta, z=None, t=0.0, floor_z=0.0, q=None):
    n = len(xy)
    z = np.full(n, 0.501 * D) if z is None else np.asarray(z, dtype=float)
    return Frame(t=t, positions=np.c_[xy, z + floor_z], orientations=quat_z(theta) if q is None else q,
                 floor_z=floor_z, side=D, box=(BOX, BOX))


def lifted_frames(xy, heights):
    """One frame per time t of ``heights`` ({t: {cube: centre height in d}}), every other cube resting."""
    frames = []
    for t, lifted in heights.items():
        z = np.full(len(xy), 0.5 * D)
        for i, h in lifted.items():
            z[i] = h * D
        frames.append(make_frame(xy, np.zeros(len(xy)), z=z, t=t))
    return frames


@pytest.fixture(scope="module")
def obs():
    return LayerObservables(side=D, box=(BOX, BOX), r_max=10 * D)


def g_near(res, r_over_d, half_width=0.06):
    m = np.abs(res.rdf_r / D - r_over_d) < half_width
    return res.rdf_g[m].max()


def test_perfect_lattice_is_all_solid_with_lattice_peaks(obs):
    res = obs.compute(make_frame(lattice_xy(), np.zeros(900)))
    assert res.phi_s == 1.0
    assert res.n_above == 0
    # nothing closer than the spacing, then sharp peaks at d, √2 d, 2 d and nothing between them
    assert np.all(res.rdf_g[res.rdf_r < 0.95 * D] == 0)
    for r in (1.001, 1.001 * math.sqrt(2), 2.002):
        assert g_near(res, r) > 3.0
    between = (res.rdf_r > 1.1 * D) & (res.rdf_r < 1.35 * D)
    assert np.all(res.rdf_g[between] == 0)


def test_phi_s_is_invariant_under_the_cube_symmetry(obs):
    """A cube turned by 90° about z, or flipped onto another face, is the same crystal."""
    n = 900
    rng = np.random.default_rng(3)
    theta = rng.integers(0, 4, n) * (math.pi / 2)
    q = quat_z(theta)
    flip = rng.random(n) < 0.5
    # a quarter turn about x, composed after the z rotation (q_x ⊗ q_z)
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    w, z = q[flip, 0].copy(), q[flip, 3].copy()
    q[flip] = np.c_[c * w, s * w, -s * z, c * z]
    assert obs.compute(make_frame(lattice_xy(), theta, q=q)).phi_s == 1.0


def test_rattling_crystal_stays_solid_but_tilted_or_turned_cubes_do_not(obs):
    rng = np.random.default_rng(0)
    xy = lattice_xy() + rng.normal(0, 0.03 * D, (900, 2))
    theta = rng.normal(0, math.radians(4), 900)
    res = obs.compute(make_frame(xy, theta))
    assert res.phi_s >= 0.99
    # 100 cubes turned by 45° in place: they and only they leave the solid
    theta = np.zeros(900)
    turned = rng.choice(900, 100, replace=False)
    theta[turned] = math.pi / 4
    res = obs.compute(make_frame(lattice_xy(), theta))
    assert not res.solid_mask[turned].any()
    assert res.phi_s == pytest.approx(800 / 900)
    # cubes standing on an edge (tilted by 45° about x) are not solid
    q = quat_z(np.zeros(900))
    q[turned] = [math.cos(math.pi / 8), math.sin(math.pi / 8), 0, 0]
    res = obs.compute(make_frame(lattice_xy(), np.zeros(900), q=q))
    assert not res.solid_mask[turned].any() and res.phi_s == pytest.approx(800 / 900)


def test_a_row_slipped_by_half_a_site_is_slipped_not_solid_and_tilted_cubes_are_neither(obs):
    """Row 15 of the lattice (fixed x) slides along y by half a site: its cubes stay upright and aligned
    but their bonds to rows 14 and 16 point at ±27° and the square order is gone."""
    xy = lattice_xy().reshape(30, 30, 2)
    xy[15, :, 1] += 0.5 * D
    xy = xy.reshape(900, 2)[xy.reshape(900, 2)[:, 1] < BOX - 0.5 * D]  # the one pushed into the wall leaves
    n = len(xy)
    row = np.flatnonzero(np.isclose(xy[:, 0], lattice_xy()[15 * 30, 0]))
    res = obs.compute(make_frame(xy, np.zeros(n)))
    assert not res.solid_mask[row].any()
    assert res.slipped_mask[row].all()
    assert not (res.slipped_mask & res.solid_mask).any()
    # tilted by 45°: neither solid nor slipped
    q = quat_z(np.zeros(n))
    q[row] = [math.cos(math.pi / 8), math.sin(math.pi / 8), 0, 0]
    res = obs.compute(make_frame(xy, np.zeros(n), q=q))
    assert not res.slipped_mask[row].any() and not res.solid_mask[row].any()
    # a perfect lattice has no slipped cube
    assert not obs.compute(make_frame(lattice_xy(), np.zeros(900))).slipped_mask.any()


@pytest.mark.parametrize("aligned", [False, True])
def test_random_liquid_is_not_solid_and_its_g_tends_to_one(obs, aligned):
    """Random non-overlapping centres near jamming; with aligned=True every cube faces the walls, so
    only the positional criteria (bond count, |ψ₄|, faces on bonds) can reject them."""
    rng = np.random.default_rng(11 + aligned)
    xy = rsa_xy(550, rng)
    theta = np.zeros(len(xy)) if aligned else rng.uniform(0, 2 * math.pi, len(xy))
    res = obs.compute(make_frame(xy, theta))
    assert res.phi_s < 0.1
    far = res.rdf_r > 4 * D
    assert abs(res.rdf_g[far].mean() - 1) < 0.05
    assert np.all(np.abs(res.rdf_g[res.rdf_r > 6 * D] - 1) < 0.3)
    # the liquid's first peak sits at contact and is far lower than the lattice's
    assert 1.5 < g_near(res, 1.03, 0.05) < 4.0


def test_g_of_ideal_gas_is_one_at_every_distance_despite_the_walls():
    rng = np.random.default_rng(5)
    xy = rng.uniform(0, BOX, (3000, 2))
    r, g = radial_distribution(xy, (BOX, BOX), r_max=10 * D, n_bins=20)
    assert np.all(np.abs(g - 1) < 0.03)
    # the same counts normalised as if the box were periodic would sink by ~40 % at 10 d
    area = BOX**2
    edges = np.linspace(0, 10 * D, 21)
    periodic = 3000 * 2999 / area * math.pi * np.diff(edges**2)
    g_periodic = g * (
        3000 * 2999 / area**2
        * np.diff(math.pi * area * edges**2 - 4 / 3 * 2 * BOX * edges**3 + edges**4 / 2)
    ) / periodic
    assert g_periodic[-1] < 0.7


def test_g_of_ideal_gas_in_a_long_narrow_box_with_a_margin():
    """The correction depends on both sides (W + H) and on the region the centres can reach."""
    rng = np.random.default_rng(6)
    lx, ly, margin = 0.2, 0.05, 0.005
    xy = np.c_[rng.uniform(margin, lx - margin, 4000), rng.uniform(margin, ly - margin, 4000)]
    r, g = radial_distribution(xy, (lx, ly), r_max=0.035, n_bins=7, margin=margin)
    assert np.all(np.abs(g - 1) < 0.03)
    _, g_no_margin = radial_distribution(xy, (lx, ly), r_max=0.035, n_bins=7)
    # the wrong region (the whole box): density underestimated, g too high at every r
    assert np.all(g_no_margin > 1.05)


def test_half_melted_layer_gives_its_constructed_fraction(obs):
    rng = np.random.default_rng(2)
    crystal = lattice_xy()
    crystal = crystal[crystal[:, 0] < 15.5 * D]  # 15 columns of the lattice: 450 cubes
    liquid = rsa_xy(250, rng, x_lo=crystal[:, 0].max() / D + 1.0, x_hi=29.8, existing=crystal)
    xy = np.r_[crystal, liquid]
    theta = np.r_[np.zeros(len(crystal)), rng.uniform(0, 2 * math.pi, len(liquid))]
    res = obs.compute(make_frame(xy, theta))
    built = len(crystal) / len(xy)
    assert abs(res.phi_s - built) < 0.05
    assert res.solid_mask[: len(crystal)].mean() > 0.95


def test_cubes_on_top_of_the_layer_are_escaped_and_project_inside_contact(obs):
    xy = lattice_xy()
    z = np.full(900, 0.501 * D)
    top = np.array([100, 400, 401])
    z[top] = 1.5 * D
    xy = xy.copy()
    xy[top] += 0.5 * D  # resting in the hollow between four cubes
    res = obs.compute(make_frame(xy, np.zeros(900), z=z, floor_z=0.2 * D))
    assert res.n_above == 3
    assert set(np.flatnonzero(res.escaped_mask)) == set(top)
    assert not res.solid_mask[top].any()
    assert res.rdf_g[res.rdf_r < 0.9 * D].sum() > 0
    assert [res.states()[i] for i in top] == ["escaped"] * 3


def test_a_bouncing_lifted_cube_is_one_escape():
    xy = lattice_xy()
    xy[7] += 0.5 * D  # over the hollow between cubes 7, 8, 37 and 38: on top of the layer
    tracker = EscapeTracker(side=D)
    # from t = 1 s cube 7 bounces on top of the layer, dipping to 0.9 d between bounces: below the
    # escape height (1.2 d), above the return height (0.8 d); without hysteresis that is 18 escapes
    events = []
    for t in np.arange(0, 3, 1e-3):
        z = np.full(900, 0.5 * D)
        if t >= 1.0:
            z[7] = (0.9 + 1.2 * abs(math.sin(2 * math.pi * 3 * (t - 1.0)))) * D
        floor = 0.05 * D * math.sin(2 * math.pi * 60 * t)
        events += tracker.update(make_frame(xy, np.zeros(900), z=z, t=t, floor_z=floor))
    assert len(events) == 1 and events[0].cube == 7
    assert 1.0 <= events[0].t_s < 1.02
    assert tracker.n_c == 1 and tracker.tau_nc(1) == events[0].t_s and tracker.tau_nc(2) is None
    assert tracker.n_out == 1


def test_a_cube_that_falls_back_and_leaves_again_counts_once_but_each_cube_counts():
    xy = lattice_xy()
    xy[[3, 5]] += 0.5 * D  # over hollows of the layer when lifted
    tracker = EscapeTracker(side=D)
    heights = {0.0: {}, 1.0: {3: 1.5}, 2.0: {3: 0.5}, 3.0: {3: 1.5, 5: 1.3}, 4.0: {3: 0.9, 5: 1.3}}
    for frame in lifted_frames(xy, heights):
        tracker.update(frame)
    assert tracker.n_c == 2
    assert list(tracker.escape_times) == [1.0, 3.0]
    assert [e.cube for e in tracker.events] == [3, 5]
    assert tracker.n_out == 2  # cube 3 at 0.9 d is still above the return height


def test_tracker_and_detector_restored_from_their_state_go_on_as_if_never_stopped():
    """What a twin checkpoint carries so that a run resumes without its frame file."""
    xy = lattice_xy()
    xy[[3, 5]] += 0.5 * D
    heights = {0.0: {}, 1.0: {3: 1.5}, 2.0: {3: 0.9}, 3.0: {3: 0.5, 5: 1.3}, 4.0: {3: 1.5, 5: 0.9}}
    frames = lifted_frames(xy, heights)
    whole, first = EscapeTracker(side=D), EscapeTracker(side=D)
    assert EscapeTracker(side=D).state()["out_mask"].size == 0  # nothing seen yet is a state too
    for fr in frames:
        whole.update(fr)
    for fr in frames[:2]:  # cube 3 escaped and is still out of the layer (0.9 d, above the return)
        first.update(fr)
    later = EscapeTracker(side=D)
    later.restore(first.state())
    assert later.n_out == 1 and later.n_c == 1
    for fr in frames[2:]:
        later.update(fr)
    assert [(e.cube, e.t_s) for e in later.events] == [(e.cube, e.t_s) for e in whole.events] == [
        (3, 1.0), (5, 3.0)], "cube 3 leaving again at 4 s is not a second escape"
    np.testing.assert_array_equal(later.out_mask, whole.out_mask)
    with pytest.raises(ObservableError, match="not after"):
        later.update(frames[-1])

    t = np.arange(0, 10, 0.1)
    phi = np.where(t < 5, 0.9, 0.1)
    whole_det, _ = run_detector(t, phi)
    split = int(np.searchsorted(t, 6.0))  # mid-hold: a candidate at 5 s, not confirmed yet
    half, _ = run_detector(t[:split], phi[:split])
    assert half.value_s is None
    resumed = MeltingDetector()
    resumed.restore(half.state())
    confirmed = [v for ti, p in zip(t[split:], phi[split:], strict=True)
                 if (v := resumed.update(ti, p)) is not None]
    assert confirmed == [whole_det.value_s] == [pytest.approx(5.0)]


def test_peak_height_is_the_highest_cube_over_its_layer_after_the_quench():
    """A layer that loses no cube: the peak is the highest centre over the layer's base after t_from,
    however high a cube got before it, and one frame's whole layer in flight does not count."""
    xy = lattice_xy()
    frames = lifted_frames(xy, {-0.5: {7: 1.4}, 0.0: {}, 0.3: {100: 0.8, 101: 0.7}, 0.6: {100: 0.65}})
    flying = make_frame(xy, np.zeros(len(xy)), z=np.full(len(xy), 1.3 * D), t=0.9)
    h, t = peak_height([*frames, flying], D)
    assert h == pytest.approx(0.8 * D, abs=1e-9) and t == 0.3
    assert peak_height(frames, D, t_from=0.5)[0] == pytest.approx(0.65 * D, abs=1e-9)
    assert peak_height(frames[:1], D) is None


def test_tracker_rejects_bad_frames():
    tracker = EscapeTracker(side=D)
    xy = lattice_xy()
    tracker.update(make_frame(xy, np.zeros(900), t=1.0))
    with pytest.raises(ObservableError, match="not after"):
        tracker.update(make_frame(xy, np.zeros(900), t=1.0))
    with pytest.raises(ObservableError, match="900"):
        tracker.update(make_frame(xy[:10], np.zeros(10), t=2.0))
    with pytest.raises(ObservableError, match="hysteresis"):
        EscapeTracker(side=D, escape_height=1.0, return_height=1.1)


def test_observables_reject_bad_input(obs):
    xy = lattice_xy()
    bad = xy.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ObservableError, match="NaN"):
        obs.compute(make_frame(bad, np.zeros(900)))
    with pytest.raises(ObservableError, match="orientations"):
        obs.compute(Frame(0.0, np.c_[xy, np.zeros(900)], np.zeros((900, 3)), 0.0, D, (BOX, BOX)))
    with pytest.raises(ObservableError, match="zero quaternion"):
        obs.compute(Frame(0.0, np.c_[xy, np.zeros(900)], np.zeros((900, 4)), 0.0, D, (BOX, BOX)))
    with pytest.raises(ObservableError, match="box"):
        obs.compute(Frame(0.0, np.c_[xy, np.zeros(900)], quat_z(np.zeros(900)), 0.0, D, (BOX, 2 * BOX)))
    with pytest.raises(ObservableError, match="r_max"):
        LayerObservables(side=D, box=(BOX, BOX), r_max=40 * D)
    with pytest.raises(ObservableError, match="side"):
        LayerObservables(side=-1.0, box=(BOX, BOX))


def run_detector(t, phi, **kw):
    det = MeltingDetector(**kw)
    confirmed = [v for ti, p in zip(t, phi, strict=True) if (v := det.update(ti, p)) is not None]
    return det, confirmed


def test_melting_time_is_robust_to_noise_and_to_a_brief_dip():
    rng = np.random.default_rng(4)
    t = np.arange(0, 60, 0.1)
    phi = np.where(t < 20, 1.0, np.exp(-(t - 20) / 5.0)) + rng.normal(0, 0.04, t.size)
    phi[(t > 10) & (t < 10.5)] = 0.1  # a short dip of the crystal that recovers
    phi = np.clip(phi, 0, 1)
    det, confirmed = run_detector(t, phi, hold_s=2.0)
    res = det.result(60.0)
    # Φ_s = 0.2 at t = 20 + 5 ln 5 ≈ 28.05 s; noise moves the first crossing by a few tenths
    assert not res.censored and res.lower_bound_s is None
    assert abs(res.value_s - (20 + 5 * math.log(5))) < 1.0
    assert confirmed == [res.value_s]


def test_a_run_that_ends_before_melting_is_censored_never_a_value():
    t = np.arange(0, 30, 0.1)
    det, confirmed = run_detector(t, np.full(t.size, 0.9))
    res = det.result(30.0)
    assert confirmed == [] and res.value_s is None and res.censored and res.lower_bound_s == 30.0
    # it crossed the liquid threshold at 29 s but ended before the hold: τ_m >= 29 s
    phi = np.where(t < 29, 0.9, 0.1)
    det, _ = run_detector(t, phi)
    res = det.result(30.0)
    assert res.value_s is None and res.censored and res.lower_bound_s == pytest.approx(29.0)
    assert res.to_dict() == {"value_s": None, "censored": True, "lower_bound_s": res.lower_bound_s}


def test_detector_rejects_bad_samples():
    det = MeltingDetector()
    det.update(0.0, 1.0)
    with pytest.raises(ObservableError, match="not after"):
        det.update(0.0, 1.0)
    with pytest.raises(ObservableError, match="finite"):
        det.update(1.0, float("nan"))
    with pytest.raises(ObservableError, match=r"\[0, 1\]"):
        det.update(2.0, 1.5)
    with pytest.raises(ObservableError, match="phi_liquid"):
        MeltingDetector(phi_liquid=0.5, phi_recover=0.3)


def test_a_layer_thrown_up_whole_stays_solid_and_only_a_cube_on_top_escapes():
    # At Γ > 1 the plate throws the whole layer up once per period; a frame taken in that flight must
    # not read as a melted, escaped layer. Measured from the floor alone, every cube here would be
    # 1.1 d above it: out of the layer (Φ_s = 0) and escaped.
    xy = lattice_xy()
    z = np.full(900, 1.1 * D)
    z[7] = 2.1 * D  # one cube lying on top of the flying layer
    xy[7] += 0.5 * D
    frame = make_frame(xy, np.zeros(900), z=z, t=0.5)
    res = LayerObservables(side=D, box=(BOX, BOX)).compute(frame)
    assert res.escaped_mask.sum() == 1 and res.escaped_mask[7]
    assert res.phi_s >= 0.99
    tracker = EscapeTracker(side=D)
    events = tracker.update(frame)
    assert [e.cube for e in events] == [7]


def test_a_region_of_the_layer_in_flight_stays_solid_and_only_cubes_on_top_escape():
    # In a 30 × 30 lattice the plate does not throw the whole layer up at once: here the left half
    # flies 0.8 d above the floor while the right half rests. Measured from the floor (or from one
    # base for the whole layer) the 450 flying cubes would be out of the layer and escaped.
    xy = lattice_xy()
    z = np.where(xy[:, 0] < 15 * D, 1.3 * D, 0.5 * D)
    on_flying = int(np.argmin(np.hypot(xy[:, 0] - 7.5 * D, xy[:, 1] - 7.5 * D)))
    on_resting = int(np.argmin(np.hypot(xy[:, 0] - 22.5 * D, xy[:, 1] - 22.5 * D)))
    z[on_flying] = 2.3 * D  # lying on the flying half
    z[on_resting] = 1.5 * D  # lying on the resting half
    xy[[on_flying, on_resting]] += 0.5 * D  # over the hollows next to their sites
    frame = make_frame(xy, np.zeros(900), z=z, t=0.5)
    res = LayerObservables(side=D, box=(BOX, BOX)).compute(frame)
    assert sorted(np.flatnonzero(res.escaped_mask)) == sorted([on_flying, on_resting])
    assert res.phi_s >= 0.99
    events = EscapeTracker(side=D).update(frame)
    assert sorted(e.cube for e in events) == sorted([on_flying, on_resting])
    # the same from the heights compute() already has
    assert [e.cube for e in EscapeTracker(side=D).update(frame, res)] == [e.cube for e in events]


def test_a_cube_thrown_up_above_its_own_site_has_not_escaped():
    # At Γ_f ≈ 4 single cubes jump ~0.8 d straight up between resting neighbours and fall back into
    # their sites: out of the layer (not solid) while up, but not on top of it, so not an escape.
    xy = lattice_xy()
    z = np.full(900, 0.5 * D)
    z[[40, 41, 500]] = 1.35 * D
    frame = make_frame(xy, np.zeros(900), z=z, t=0.1)
    res = LayerObservables(side=D, box=(BOX, BOX)).compute(frame)
    assert not res.escaped_mask.any()
    assert not res.in_layer_mask[[40, 41, 500]].any() and not res.solid_mask[[40, 41, 500]].any()
    assert EscapeTracker(side=D).update(frame) == []


def test_escape_stays_tells_a_cube_that_dropped_back_from_one_still_on_top(tool_script):
    """tools/escape_stays.py: the distinct escapes (the twin's τ_{N_c}) beside the cubes out at once."""
    xy = lattice_xy()
    xy[[3, 5]] += 0.5 * D  # over hollows of the layer when lifted
    heights = {0.0: {}, 1.0: {3: 1.5}, 2.0: {3: 1.3}, 2.5: {3: 0.5}, 3.0: {5: 1.3}, 4.0: {3: 1.5, 5: 1.3},
               5.0: {3: 1.5, 5: 1.4}}
    frames = lifted_frames(xy, heights)
    got = tool_script("escape_stays").stays(frames)
    assert got["distinct"] == [1.0, 3.0] and got["t_end_s"] == 5.0
    # one out from 1 s, none at 2.5 s, one again at 3 s, two at once only from 4 s (cube 3 again)
    assert got["at_once"] == [1.0, 4.0, None, None, None, None]
    assert list(got["stays"]) == [1.5], "cube 3's first stay: 1 s to its drop below 0.8 d at 2.5 s"
    assert list(got["open"]) == [2.0], "cube 5 is still on top at the last frame, 2 s after it escaped"
    with pytest.raises(ValueError, match="no frames to replay"):
        tool_script("escape_stays").stays([])
