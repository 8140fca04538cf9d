"""The camera driver: files written in the test, a scripted capture for live cameras' faults."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from drivers.camera import Camera, CameraStream, VideoRecorder, parse_source, read_times, source_kind
from drivers.errors import InstrumentError, SetpointError


def _write_video(path, n=12, size=(160, 120), fps=30.0):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    assert w.isOpened()
    for k in range(n):
        img = np.zeros((size[1], size[0], 3), np.uint8)
        cv2.rectangle(img, (5 + 5 * k, 20), (25 + 5 * k, 40), (255, 255, 255), -1)
        w.write(img)
    w.release()


class ScriptedCapture:
    """VideoCapture look-alike: frames of ``sizes[k]`` at bench times ``times[k]``; None: no frame."""

    model = "scripted"

    def __init__(self, clock, times, sizes=None):
        self.clock, self.times = clock, list(times)
        self.sizes = sizes or [(64, 48)] * len(self.times)
        self.k = -1
        self.opened = True
        self.reopens = 0

    def isOpened(self):
        return self.opened

    def grab(self):
        self.k += 1
        if self.k >= len(self.times) or self.times[self.k] is None:
            return False
        self.clock.t = self.times[self.k]
        return True

    def retrieve(self):
        w, h = self.sizes[self.k]
        return True, np.full((h, w, 3), self.k, np.uint8)

    def get(self, prop):
        return 30.0 if prop == cv2.CAP_PROP_FPS else 0.0

    def set(self, prop, value):
        return True

    def release(self):
        pass

    def reopen(self):
        self.reopens += 1


class FakeClock:
    speed = 1.0

    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t


def test_sources_are_parsed_into_kinds():
    assert parse_source("0") == 0 and source_kind(parse_source(2)) == "index"
    assert source_kind(parse_source("/dev/video1")) == "device"
    assert source_kind(parse_source("rtsp://cam.local/stream")) == "url"
    assert source_kind(parse_source("runs/run-3.mp4")) == "file"
    assert source_kind(parse_source("sim")) == "sim"
    for bad in (None, True, -1, ""):
        with pytest.raises(SetpointError):
            parse_source(bad)


def test_a_file_is_read_frame_by_frame_on_its_own_time_line(tmp_path):
    path = tmp_path / "clip.mp4"
    _write_video(path, n=12)
    cam = Camera(path, t0_s=-0.1)
    frames = []
    while (f := cam.read()) is not None:
        frames.append(f)
    assert len(frames) == 12
    assert [f.index for f in frames] == list(range(12))
    assert np.allclose([f.t_s for f in frames], -0.1 + np.arange(12) / 30.0)
    assert frames[0].image.shape == (120, 160, 3)
    # the bright square moves 5 px per frame
    xs = [np.flatnonzero(f.image[30, :, 0] > 128)[0] for f in frames]
    assert np.all(np.diff(xs) > 0)
    ids = cam.identity()
    assert ids["kind"] == "file" and ids["frames"] == 12 and ids["dropped"] == 0


def test_a_file_that_is_not_a_video_is_refused(tmp_path):
    p = tmp_path / "notes.mp4"
    p.write_text("this is not a video\n" * 50)
    with pytest.raises(InstrumentError, match="not a video"):
        Camera(p)
    with pytest.raises(InstrumentError, match="no such video file"):
        Camera(tmp_path / "missing.mp4")


def test_dropped_frames_are_counted_and_flagged():
    clock = FakeClock()
    times = [0.0, 1 / 30, 2 / 30, 5 / 30, 6 / 30]  # frames 3 and 4 lost
    cam = Camera("sim", clock, capture=ScriptedCapture(clock, times))
    got = [cam.read() for _ in range(5)]
    assert got[3].flags == ("dropped",) and got[3].dropped_before == 2
    assert [f.index for f in got] == [0, 1, 2, 5, 6]
    assert cam.dropped == 2 and cam.identity()["dropped"] == 2


def test_wrong_size_and_out_of_order_frames_are_flagged_and_skipped():
    clock = FakeClock()
    times = [0.0, 1 / 30, 2 / 30, 1.5 / 30, 3 / 30]
    sizes = [(64, 48), (32, 24), (64, 48), (64, 48), (64, 48)]
    cam = Camera("sim", clock, capture=ScriptedCapture(clock, times, sizes))
    a, b, c = cam.read(), cam.read(), cam.read()
    assert [f.t_s for f in (a, b, c)] == [0.0, 2 / 30, 3 / 30]
    assert cam.bad_frames == 2


def test_a_camera_that_stops_leaves_a_flagged_gap_and_the_stream_resumes(tmp_path):
    clock = FakeClock()
    times = [0.0, 1 / 30, None, None, 0.5, 0.5 + 1 / 30]
    cap = ScriptedCapture(clock, times)
    cam = Camera("sim", clock, capture=cap)
    got, gaps = [], []
    rec = VideoRecorder(tmp_path / "run.mp4", fps=30, size=(64, 48))
    stream = CameraStream(cam, on_frame=got.append, recorder=rec, on_gap=lambda a, b: gaps.append((a, b)),
                          reconnect_s=0.01)
    stream.start()
    deadline = time.monotonic() + 5
    while len(got) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    stream.stop()
    assert len(got) == 4 and stream.error is None
    assert got[2].flags[-1] == "after_gap" and "dropped" in got[2].flags
    assert gaps[0][1] is None and gaps[1] == (gaps[0][0], 0.5)
    assert cap.reopens >= 1
    assert np.allclose(read_times(tmp_path / "run.mp4"), [0.0, 1 / 30, 0.5, 0.5 + 1 / 30])
    back = Camera(tmp_path / "run.mp4")
    assert sum(1 for _ in iter(back.read, None)) == 4


def test_recorder_refuses_an_unknown_container(tmp_path):
    with pytest.raises(SetpointError, match="allowed video suffixes"):
        VideoRecorder(tmp_path / "x.gif", fps=30, size=(64, 48))


def test_the_simulated_bench_has_a_camera_among_its_identities():
    from drivers.bench import BenchConfig, open_bench

    with open_bench("sim", BenchConfig(speed=5.0, camera_width=320, camera_height=256)) as bench:
        ids = bench.identities()
        assert ids["camera"]["connected"] and ids["camera"]["kind"] == "sim"
        assert ids["camera"]["settings"]["width"] == 320
        frame = bench.camera.read()
        assert frame.image.shape == (256, 320, 3)
        assert 0 <= frame.t_s <= bench.clock.now()  # stamped on the bench's clock
    with open_bench("sim", BenchConfig(speed=5.0, camera="none")) as bench:
        assert bench.camera is None and bench.identities()["camera"] is None


def test_camera_settings_and_faults_are_checked_in_the_bench_config():
    from drivers.bench import BenchConfig, open_bench

    with pytest.raises(SetpointError, match="camera_fps"):
        BenchConfig(camera_fps=0)
    with pytest.raises(SetpointError, match="source"):
        BenchConfig(camera="")
    with pytest.raises(SetpointError, match="allowed drop_after, back_after"):
        open_bench("sim", BenchConfig(faults={"camera": "explode=1"}))
