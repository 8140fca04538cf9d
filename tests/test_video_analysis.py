"""The video analysis on frames of the simulated camera, whose truth is known; the simulated camera
through the camera driver."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.camera import Camera
from drivers.sim_camera import CameraView, SimCapture, StaticPoses, lattice_poses, render
from drivers.video_analysis import BoxGeometry, VideoAnalyser, VideoAnalysisError, find_box
from twin.frame import Frame
from twin.observables import LayerObservables

BOX, D = (0.1515, 0.1515), 0.005
HARD = dict(noise=3.0, blur_px=1.0, uneven=0.3, tilt_deg=(1.0, -0.5))


def _scene(seed=1):
    """A 30 × 30 crystal with 60 cubes turned, 3 of them lying on top of the layer, 5 tilted."""
    pos, q = lattice_poses(BOX, D, 30)
    rng = np.random.default_rng(seed)
    idx = rng.choice(900, 60, replace=False)
    th = rng.uniform(-0.6, 0.6, 60)
    q[idx] = np.c_[np.cos(th / 2), np.zeros(60), np.zeros(60), np.sin(th / 2)]
    top = idx[:3]
    pos[top, 2] = 1.5 * D
    pos[top, :2] += np.array([[0.5, 0.0], [0.0, -0.55], [0.15, 0.5]]) * D  # over a neighbour
    tilted = idx[3:8]
    q[tilted] = [math.cos(0.15), math.sin(0.15), 0, 0]
    pos[tilted, 2] = 0.6 * D
    return pos, q, top


def _truth(pos, q):
    obs = LayerObservables(side=D, box=BOX, r_max=10 * D)
    return obs.compute(Frame(t=0.0, positions=pos, orientations=q, floor_z=0.0, side=D, box=BOX))


@pytest.fixture(scope="module", params=["clean", "noise, blur, uneven light, tilted camera"])
def analysed(request):
    opts = {} if request.param == "clean" else HARD
    view = CameraView(box=BOX, side=D, **opts)
    p0, q0 = lattice_poses(BOX, D, 30)
    first = render(view, positions=p0, orientations=q0)
    geo = find_box(first, BOX, D, camera_height_m=view.height_m)
    va = VideoAnalyser(geo, fps=30)
    r0 = va.update(0.0, first)
    pos, q, top = _scene()
    # over four frames the cubes turn and tilt, and those escaping jump up, then slide over the layer
    for k in (1, 2, 3):
        s = k / 4
        qk = q0 * (1 - s) + q * s
        pk = p0 * (1 - s) + pos * s
        pk[top, 2] = pos[top, 2]
        pk[top, :2] = p0[top, :2] + (pos[top, :2] - p0[top, :2]) * max(0.0, 2 * s - 1)
        qk /= np.linalg.norm(qk, axis=1, keepdims=True)
        va.update(k / 30, render(view, positions=pk, orientations=qk))
    image = render(view, positions=pos, orientations=q)
    va.update(4 / 30, image)
    r1 = va.update(5 / 30, image)  # on top: seen so in two frames running
    return request.param, view, geo, p0, r0, pos, q, top, r1


def test_the_box_corners_are_found_to_a_pixel(analysed):
    name, view, geo, *_ = analysed
    err = np.abs(geo.corners_px - view.box_corners_px()).max()
    assert err < (0.5 if name == "clean" else 1.5), err
    assert abs(geo.camera[2] - view.height_m) < 0.01
    assert np.linalg.norm(geo.camera[:2] - view.centre[:2]) < 0.01


def test_the_crystal_is_found_cube_by_cube(analysed):
    name, view, geo, p0, r0, *_ = analysed
    assert r0.n_detected == 900
    err = np.linalg.norm(r0.positions[:, None, :2] - p0[None, :, :2], axis=2).min(axis=1) / D
    assert err.max() < (0.05 if name == "clean" else 0.15), err.max()
    assert np.median(err) < 0.05
    assert np.abs(np.degrees(r0.theta)).max() < 4.0
    assert r0.phi_s >= 0.99 and r0.n_c == 0


def test_cubes_on_top_are_told_from_the_layer(analysed):
    name, view, geo, p0, r0, pos, q, top, r1 = analysed
    found = r1.positions[r1.on_top, :2]
    assert found.shape[0] == 3
    for i in top:
        assert np.linalg.norm(found - pos[i, :2], axis=1).min() < 0.15 * D
    truth = _truth(pos, q)
    assert truth.n_above == 3 and r1.n_c == 3
    assert abs(r1.phi_s - truth.phi_s) <= 0.02, (r1.phi_s, truth.phi_s)
    # the turned cubes' angles: each visible turned cube is matched by a track with its angle
    turned = np.flatnonzero(np.abs(truth.theta) > math.radians(5))
    seen = ~r1.hidden & ~r1.on_top
    near = np.linalg.norm(r1.positions[None, seen, :2] - pos[turned, None, :2], axis=2)
    j = near.argmin(axis=1)
    ok = near[np.arange(turned.size), j] < 0.15 * D
    dth = (r1.theta[seen][j[ok]] - truth.theta[turned[ok]] + math.pi / 4) % (math.pi / 2) - math.pi / 4
    err = np.degrees(np.abs(dth))
    assert ok.mean() > 0.9 and np.percentile(err, 90) < 6.0 and np.median(err) < 2.0, err


def test_frames_of_another_size_or_out_of_order_are_refused(analysed):
    _, view, geo, *_ = analysed
    va = VideoAnalyser(geo)
    img = render(view, positions=lattice_poses(BOX, D, 30)[0], orientations=lattice_poses(BOX, D, 30)[1])
    va.update(0.0, img)
    with pytest.raises(VideoAnalysisError, match="out of order"):
        va.update(0.0, img)
    with pytest.raises(VideoAnalysisError, match="px"):
        va.update(0.1, img[:500])


def test_a_box_that_cannot_be_found_says_what_to_give():
    with pytest.raises(VideoAnalysisError, match="--box-corners"):
        find_box(np.full((1024, 1280), 40, np.uint8), BOX, D, camera_height_m=0.5)
    with pytest.raises(VideoAnalysisError, match="not a box"):
        BoxGeometry.from_corners([[0, 0], [3, 0], [3, 3], [0, 3]], BOX, D, 0.5, (1280, 1024))


def test_corners_given_at_the_floor_place_the_cubes_as_well():
    view = CameraView(box=BOX, side=D)
    p0, q0 = lattice_poses(BOX, D, 30)
    img = render(view, positions=p0, orientations=q0)
    geo = BoxGeometry.from_corners(view.box_corners_px(0.0), BOX, D, view.height_m, (view.width, view.height))
    r = VideoAnalyser(geo).update(0.0, img)
    err = np.linalg.norm(r.positions[:, None, :2] - p0[None, :, :2], axis=2).min(axis=1) / D
    assert err.max() < 0.05


class StepClock:
    speed = 1.0

    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t

    def sleep(self, s):
        self.t += s


def test_the_simulated_camera_through_the_driver_gives_frames_on_the_bench_clock():
    clock = StepClock()
    view = CameraView(box=BOX, side=D, width=320, height=256)
    cap = SimCapture(view, StaticPoses(box=BOX, side=D, n=30), clock, fps=30.0, drop_after=0.1,
                     back_after=0.2)
    cam = Camera("sim", clock, capture=cap)
    got = [cam.read() for _ in range(3)]
    assert np.allclose([f.t_s for f in got], [0.0, 1 / 30, 2 / 30])
    assert got[0].image.shape == (256, 320, 3)
    assert cam.read() is None and cam.error  # unplugged at 0.1 s
    clock.t = 0.25
    assert cam.reconnect()
    back = cam.read()
    assert back.t_s >= 0.25 and "after_gap" in back.flags and "dropped" in back.flags


# -- cubes above the layer: in flight and tilted, as a shaken twin's escapes are ---------------------


def _tilted(q_axis_angle):
    """Quaternion of a tilt by ``angle`` about the in-plane axis at azimuth ``axis``."""
    axis, angle = q_axis_angle
    s = math.sin(angle / 2)
    return [math.cos(angle / 2), math.cos(axis) * s, math.sin(axis) * s, 0.0]


def _truth_escapes(frames):
    from twin.observables import EscapeTracker

    esc, obs = EscapeTracker(side=D), LayerObservables(side=D, box=BOX, r_max=10 * D)
    for f in frames:
        esc.update(f, obs.compute(f))
    return esc


def _analyse(frames, light_azimuth_deg=30.0, opts=HARD):
    view = CameraView(box=BOX, side=D, **opts)
    imgs = [render(view, f) for f in frames]
    geo = find_box(imgs[0], BOX, D, camera_height_m=view.height_m)
    va = VideoAnalyser(geo, fps=30, light_azimuth_deg=light_azimuth_deg)
    res = [va.update(f.t, img) for f, img in zip(frames, imgs, strict=True)]
    return va, res


def _site(p0, col, row):
    """Index of the cube at lattice column ``col``, row ``row``."""
    x, y = (col + 0.5) * BOX[0] / 30, (row + 0.5) * BOX[1] / 30
    return int(np.argmin(np.hypot(p0[:, 0] - x, p0[:, 1] - y)))


def test_a_cube_in_flight_over_its_neighbour_is_told_by_its_shadow_and_dated_to_its_first_frame():
    """Cube A flies 1.3 d above the layer, 0.35 d over its neighbour and tilted 25°; cube B is thrown as
    high straight above its own site (over no cube: not escaped); a 3 × 3 region of the layer flies
    0.35 d up (no escape). The twin's EscapeTracker on the poses counts A alone, at its first frame;
    so must the video."""
    p0, q0 = lattice_poses(BOX, D, 30)
    a, b = _site(p0, 10, 12), _site(p0, 20, 18)
    region = [_site(p0, c, r) for c in (5, 6, 7) for r in (22, 23, 24)]
    frames = [Frame(t=0.0, positions=p0, orientations=q0, floor_z=0.0, side=D, box=BOX)]
    for k in range(1, 5):
        pos, q = p0.copy(), q0.copy()
        pos[a, :2] += [0.35 * D, 0.05 * D * k]
        pos[a, 2] = 1.8 * D
        q[a] = _tilted((0.3 * k, math.radians(25)))
        pos[b, 2] = 1.8 * D
        pos[region, 2] = 0.85 * D
        frames.append(Frame(t=k / 30, positions=pos, orientations=q, floor_z=0.0, side=D, box=BOX))
    truth = _truth_escapes(frames)
    assert [e.cube for e in truth.events] == [a] and truth.events[0].t_s == pytest.approx(1 / 30)
    va, res = _analyse(frames)
    assert va.escapes.n_c == 1, va.escapes.events
    (ev,) = va.escapes.events
    assert np.hypot(*(res[-1].positions[ev.cube, :2] - frames[-1].positions[a, :2])) < 0.3 * D
    assert ev.t_s == pytest.approx(1 / 30)  # the first frame it was seen in, though sure a frame later
    assert res[-1].on_top.sum() == 1


def test_a_cube_in_flight_crossing_the_layer_fast_keeps_its_identity():
    """A cube flies 1.2 d above the layer, tumbling (20°), 0.6 d a frame across it, hiding a new cube
    each frame: the tracks of the cubes it passes over must not take its face (one escape, not one
    per cube: three without VideoAnalyser._reclaim)."""
    p0, q0 = lattice_poses(BOX, D, 30)
    a = _site(p0, 8, 15)
    frames = [Frame(t=0.0, positions=p0, orientations=q0, floor_z=0.0, side=D, box=BOX)]
    for k in range(1, 9):
        pos, q = p0.copy(), q0.copy()
        pos[a, :2] += [0.5 * D + 0.6 * D * k, 0.5 * D]
        pos[a, 2] = 1.7 * D
        q[a] = _tilted((0.5 * k, math.radians(20)))
        frames.append(Frame(t=k / 30, positions=pos, orientations=q, floor_z=0.0, side=D, box=BOX))
    assert _truth_escapes(frames).n_c == 1
    va, res = _analyse(frames)
    assert va.escapes.n_c == 1, va.escapes.events
    assert res[-1].on_top.sum() == 1
    top = np.flatnonzero(res[-1].on_top)[0]
    assert np.hypot(*(res[-1].positions[top, :2] - frames[-1].positions[a, :2])) < 0.3 * D


def test_the_light_azimuth_must_be_a_number():
    view = CameraView(box=BOX, side=D)
    p0, q0 = lattice_poses(BOX, D, 30)
    geo = find_box(render(view, positions=p0, orientations=q0), BOX, D, camera_height_m=view.height_m)
    with pytest.raises((TypeError, ValueError)):
        VideoAnalyser(geo, light_azimuth_deg="south")


def test_a_cube_on_top_that_jumps_past_its_track_keeps_its_escape():
    """A cube in flight crosses the layer 0.4 d a frame, then jumps 1.6 d in one frame, beyond where
    its track can follow: its face, seen over the layer again by another track, is the same cube (one
    escape; two without VideoAnalyser._hand_over)."""
    p0, q0 = lattice_poses(BOX, D, 30)
    a = _site(p0, 8, 15)
    frames = [Frame(t=0.0, positions=p0, orientations=q0, floor_z=0.0, side=D, box=BOX)]
    x = 0.5
    for k in range(1, 11):
        pos, q = p0.copy(), q0.copy()
        x += 1.6 if k == 5 else 0.4
        pos[a, :2] += [x * D, 0.5 * D]
        pos[a, 2] = 1.7 * D
        q[a] = _tilted((0.5 * k, math.radians(15)))
        frames.append(Frame(t=k / 30, positions=pos, orientations=q, floor_z=0.0, side=D, box=BOX))
    assert _truth_escapes(frames).n_c == 1
    va, res = _analyse(frames)
    assert va.escapes.n_c == 1, va.escapes.events
    top = np.flatnonzero(res[-1].on_top)
    assert top.size == 1 and top[0] == va.escapes.events[0].cube
    assert np.hypot(*(res[-1].positions[top[0], :2] - frames[-1].positions[a, :2])) < 0.3 * D


def test_a_face_seen_in_part_keeps_its_cube_centre():
    """A cube lies on the layer 0.45 d past its site, hiding nearly half of its neighbour's face: the
    neighbour's track stays where the cube is (its face is a square of the crystal's face size, the part
    not seen is where it was), not at the centroid of the part seen (0.2 d off without
    VideoAnalyser._square_fit)."""
    p0, q0 = lattice_poses(BOX, D, 30)
    a, b = _site(p0, 12, 14), _site(p0, 13, 14)
    frames = [Frame(t=0.0, positions=p0, orientations=q0, floor_z=0.0, side=D, box=BOX)]
    pos = p0.copy()
    pos[a, 0] += 0.45 * D
    pos[a, 2] = 1.5 * D
    frames.append(Frame(t=1 / 30, positions=pos, orientations=q0, floor_z=0.0, side=D, box=BOX))
    va, res = _analyse(frames)
    j = int(np.argmin(np.hypot(*(res[0].positions[:, :2] - p0[b, :2]).T)))  # b's track
    assert not res[-1].on_top[j]
    assert np.hypot(*(res[-1].positions[j, :2] - p0[b, :2])) < 0.06 * D


def test_a_cube_is_tilted_once_its_face_is_foreshortened_in_two_views_running():
    """Two cubes tilt by 45° onto an edge; one stays so, the other is upright again a frame later. A
    face foreshortened in a single view is no tilt yet (a face cut short by a cube in flight passing over
    it, or by its shadow, looks so for a frame; a tilted cube rests on its edge): neither is tilted after
    the first frame (both without TILT_FRAMES), the one that stays is after the second."""
    p0, q0 = lattice_poses(BOX, D, 30)
    c, e = _site(p0, 12, 14), _site(p0, 18, 9)
    lean = math.radians(45)
    frames = [Frame(t=0.0, positions=p0, orientations=q0, floor_z=0.0, side=D, box=BOX)]
    for k, tilted in ((1, (c, e)), (2, (c,))):
        pos, q = p0.copy(), q0.copy()
        for i in tilted:
            q[i] = _tilted((math.pi, lean))
            pos[i, 2] = 0.5 * D * (math.cos(lean) + math.sin(lean))
        frames.append(Frame(t=k / 30, positions=pos, orientations=q, floor_z=0.0, side=D, box=BOX))
    view = CameraView(box=BOX, side=D, **HARD)
    imgs = [render(view, f) for f in frames]
    va = VideoAnalyser(find_box(imgs[0], BOX, D, camera_height_m=view.height_m), fps=30,
                       light_azimuth_deg=30.0)
    va.update(0.0, imgs[0])
    tc, te = (int(np.argmin(np.hypot(*(va.tracks - p0[i, :2]).T))) for i in (c, e))
    va.update(1 / 30, imgs[1])
    assert va.tilt[tc] == 0 and va.tilt[te] == 0
    va.update(2 / 30, imgs[2])
    assert math.radians(30) < va.tilt[tc] < math.radians(55) and va.tilt[te] == 0


def test_a_cube_not_seen_moves_with_the_cubes_seen_around_it():
    """The crystal drifts 0.03 d a frame along x for six frames while one of its cubes is not seen (its
    face missing from the images, as under a cube on top): the observables place it where the cubes
    around it have taken it (VideoAnalyser._follow_flow), not where it was last seen (0.17 d behind
    without it)."""
    p0, q0 = lattice_poses(BOX, D, 30)
    c = _site(p0, 15, 15)
    keep = np.arange(p0.shape[0]) != c
    view = CameraView(box=BOX, side=D, **HARD)
    first = render(view, positions=p0, orientations=q0)
    va = VideoAnalyser(find_box(first, BOX, D, camera_height_m=view.height_m), fps=30,
                       light_azimuth_deg=30.0)
    va.update(0.0, first)
    tc = int(np.argmin(np.hypot(*(va.tracks - p0[c, :2]).T)))
    for k in range(1, 7):
        pos = p0.copy()
        pos[:, 0] += 0.03 * D * k
        res = va.update(k / 30, render(view, positions=pos[keep], orientations=q0[keep]))
    assert res.hidden[tc]
    assert np.hypot(*(res.positions[tc, :2] - pos[c, :2])) < 0.05 * D


def test_a_cube_on_top_whose_track_is_left_on_the_layer_keeps_its_escape_wherever_it_lands():
    """Cube A lies on top of its neighbour B, hiding it, and the two slide half a site; A is then out of
    view (thrown high) for 20 frames, its track left on B's face, and lands on the layer 11 d away.
    The track left on the layer is released within RELEASE frames (B is in the layer again: on top
    for 20 frames with RELEASE = 30), and there is one escape: the released track's escape is handed
    to the face seen over the layer again, however far it landed (two without RECYCLE, or with the
    hand-over's reach capped at 6 d)."""
    p0, q0 = lattice_poses(BOX, D, 30)
    a, b, c = _site(p0, 8, 15), _site(p0, 9, 15), _site(p0, 19, 15)
    keep = np.arange(p0.shape[0]) != a
    poses = [(p0.copy(), True)]
    for k in range(1, 21):
        pos = p0.copy()
        if k == 1:
            pos[a, :2] += [0.5 * D, 0.0]
        elif k <= 4:
            pos[a, :2] = p0[b, :2]
        else:
            pos[b, 0] -= 0.5 * D * min(1.0, (k - 4) / 3)
            pos[a, :2] = pos[b, :2]
        pos[a, 2] = 1.5 * D
        poses.append((pos, True))
    for _ in range(20):
        pos = poses[-1][0].copy()
        pos[a, 2] = 4.0 * D
        poses.append((pos, False))
    for k in range(4):
        pos = poses[-1][0].copy()
        pos[a, :2] = p0[c, :2] + [0.5 * D, 0.05 * D * k]
        pos[a, 2] = 1.5 * D
        poses.append((pos, True))
    frames = [Frame(t=k / 30, positions=p, orientations=q0, floor_z=0.0, side=D, box=BOX)
              for k, (p, _) in enumerate(poses)]
    assert _truth_escapes(frames).n_c == 1
    view = CameraView(box=BOX, side=D, **HARD)
    imgs = [render(view, positions=p if seen else p[keep], orientations=q0 if seen else q0[keep])
            for p, seen in poses]
    va = VideoAnalyser(find_box(imgs[0], BOX, D, camera_height_m=view.height_m), fps=30,
                       light_azimuth_deg=30.0)
    res = [va.update(f.t, img) for f, img in zip(frames, imgs, strict=True)]
    assert not res[-5].on_top.any()
    assert va.escapes.n_c == 1, va.escapes.events
    top = np.flatnonzero(res[-1].on_top)
    assert top.size == 1 and top[0] == va.escapes.events[0].cube
    assert np.hypot(*(res[-1].positions[top[0], :2] - frames[-1].positions[a, :2])) < 0.3 * D


def test_a_cube_leaving_the_layer_over_its_neighbours_is_dated_to_its_first_frame():
    """A cube leaves the layer 1.7 d up and tilted, flying 0.5 d a frame over its neighbours: its face
    goes from the track of one cube it passes over to the next, none seeing it over the layer in two
    frames of three. One escape, dated to the first frame, as the twin's EscapeTracker dates it
    (frame 4 without VideoAnalyser._carry)."""
    p0, q0 = lattice_poses(BOX, D, 30)
    a = _site(p0, 8, 15)
    frames = [Frame(t=0.0, positions=p0, orientations=q0, floor_z=0.0, side=D, box=BOX)]
    for k in range(1, 6):
        pos, q = p0.copy(), q0.copy()
        pos[a, :2] += [0.45 * D + 0.5 * D * (k - 1), 0.3 * D]
        pos[a, 2] = 1.7 * D
        q[a] = _tilted((0.5 * k, math.radians(20)))
        frames.append(Frame(t=k / 30, positions=pos, orientations=q, floor_z=0.0, side=D, box=BOX))
    truth = _truth_escapes(frames)
    assert truth.n_c == 1 and truth.events[0].t_s == pytest.approx(1 / 30)
    va, res = _analyse(frames)
    assert va.escapes.n_c == 1, va.escapes.events
    assert va.escapes.events[0].t_s == pytest.approx(1 / 30), va.escapes.events
    assert res[-1].on_top.sum() == 1
