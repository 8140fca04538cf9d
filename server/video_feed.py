"""The camera during a bench run: the video recorded into the data folder, and Φ_s, N_c and τ_m from it.

    feed = VideoFeed(bench, store, run_id, data_dir, t_quench=lambda: proc._t_quench)
    feed.start(); ...; feed.stop()

A thread reads the bench's camera (``bench.camera``, see drivers/bench.py), writes each frame it reads
to ``<data dir>/video/run-<id>.mp4`` (its bench times in ``….mp4.times.csv``), finds the box in the
first frames and, from the quench on, analyses frames (drivers.video_analysis: the twin's observables
on the tracked cubes) into the run's ``phi_s`` and ``n_c`` series, ``cube_escaped`` events and τ_m
(all source "video"), and the last analysed frame with its detections drawn
(``video/run-<id>.jpg``, GET /api/runs/{id}/video/image) for the run page. It reads at most
``rate_hz`` frames per second of real time (BenchConfig.video_rate_hz; the simulated camera renders
each one, and a 2-core machine has a quench to run too), so a sped-up simulated bench samples its
video sparsely; dropped frames are counted by the camera. A camera that stops gives a ``video_gap``
event and the analysis resumes when frames come back; nothing here ever stops the quench: an error
is a ``video_failed`` event.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

log = logging.getLogger("shakelab.video")


class VideoFeed:
    def __init__(self, bench, store, run_id: int, data_dir, t_quench, rate_hz: float = 1.0,
                 camera_height_m: float = 0.5, lattice: int = 30, side_m: float = 5e-3,
                 light_azimuth_deg: float | None = None):
        self.bench, self.store, self.run_id = bench, store, run_id
        self.folder = Path(data_dir) / "video"
        self.t_quench = t_quench
        self.rate_hz = float(rate_hz)
        self.camera_height_m = camera_height_m
        self.light_azimuth_deg = light_azimuth_deg
        self.box = ((lattice + 0.3) * side_m, (lattice + 0.3) * side_m)  # twin.scene.Scene's box
        self.side = side_m
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.analyser = None
        self.recorder = None
        self.frames = 0
        self.escapes_sent = 0
        self.error: str | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name=f"shakelab-video-{self.run_id}", daemon=True)
        self._thread.start()

    def stop(self, wait_s: float = 10.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(wait_s)

    def _sim_view(self):
        """The simulated camera's view (the box it renders, its light), or None for a real camera."""
        if self.bench.sim is None:
            return None
        return getattr(getattr(self.bench.camera, "_cap", None), "view", None)

    def _light_azimuth(self) -> float | None:
        view = self._sim_view()
        return view.light_azimuth_deg if view is not None else self.light_azimuth_deg

    def _geometry(self, images):
        from drivers.video_analysis import find_box

        # the simulated camera knows the box it renders; a real one looks at the run's lattice
        view = self._sim_view()
        box = view.box if view is not None else self.box
        side = view.side if view is not None else self.side
        return find_box(images, box, side, self.camera_height_m)

    def _loop(self) -> None:
        from drivers.camera import VideoRecorder
        from drivers.video_analysis import VideoAnalyser

        cam = self.bench.camera
        first, gap_since = [], None
        period = 1.0 / self.rate_hz
        try:
            while not self._stop.is_set():
                t_next = time.monotonic() + period
                frame = cam.read()
                if frame is None:
                    if gap_since is None:
                        gap_since = self.bench.clock.now()
                        self._event(None, "video_gap", {"from_bench_s": gap_since, "error": cam.error})
                    self._stop.wait(period)
                    cam.reconnect()
                    continue
                if gap_since is not None:
                    self._event(None, "video_gap", {"from_bench_s": gap_since, "to_bench_s": frame.t_s})
                    gap_since = None
                if self.recorder is None:
                    self.folder.mkdir(parents=True, exist_ok=True)
                    h, w = frame.image.shape[:2]
                    self.recorder = VideoRecorder(self.folder / f"run-{self.run_id}.mp4", fps=cam.fps,
                                                  size=(w, h))
                self.recorder.write(frame)
                if self.analyser is None:
                    first.append(frame.image)
                    if len(first) >= 2:
                        self.analyser = VideoAnalyser(self._geometry(first), fps=None,
                                                      light_azimuth_deg=self._light_azimuth())
                        self._event(None, "video", {"file": f"video/run-{self.run_id}.mp4",
                                                    "box": self.analyser.geo.to_dict()})
                t_q = self.t_quench()
                if self.analyser is not None and t_q is not None:
                    self._analyse(frame, frame.t_s - t_q)
                self._stop.wait(max(0.0, t_next - time.monotonic()))
        except Exception as exc:  # noqa: BLE001 - the quench goes on; the run says why the video stopped
            self.error = f"{type(exc).__name__}: {exc}"
            log.warning("video of run %s: %s", self.run_id, self.error)
            self._event(None, "video_failed", {"error": self.error})
        finally:
            if self.recorder is not None:
                self.recorder.close()

    def _analyse(self, frame, t: float) -> None:
        va = self.analyser
        if t <= va.t_last:
            return
        res = va.update(t, frame.image)
        self.frames += 1
        self._snapshot(frame.image, res)
        self.store.append_samples(self.run_id, "phi_s", [t], [res.phi_s])
        self.store.append_samples(self.run_id, "n_c", [t], [float(res.n_c)])
        for e in va.escapes.events[self.escapes_sent:]:
            self.escapes_sent += 1
            self.store.add_event(self.run_id, float(e.t_s), "cube_escaped", {"n_c": self.escapes_sent},
                                 "video")
        if self.frames % 10 == 1:
            lay = res.layer
            self.store.add_rdf(self.run_id, t, lay.rdf_r.tolist(), lay.rdf_g.tolist())
        if res.tau_m_s is not None and not getattr(self, "_melted", False):
            self._melted = True
            self.store.add_event(self.run_id, float(res.tau_m_s), "melted", {"tau_m_s": res.tau_m_s}, "video")
            self.store.update_run_batched(self.run_id, tau_m_s=float(res.tau_m_s), tau_m_censored=False,
                                          tau_m_lower_s=None)

    def _snapshot(self, image, res) -> None:
        """The frame with its detections, 640 px wide, as ``video/run-<id>.jpg`` (the run page's camera
        panel, GET /api/runs/{id}/video/image); replaced atomically."""
        import os

        import cv2

        from drivers.video_analysis import draw_detections

        drawn = draw_detections(image, res, self.analyser.geo)
        h, w = drawn.shape[:2]
        if w > 640:
            drawn = cv2.resize(drawn, (640, int(round(h * 640 / w))), interpolation=cv2.INTER_AREA)
        ok, jpg = cv2.imencode(".jpg", drawn, [cv2.IMWRITE_JPEG_QUALITY, 80])
        if ok:
            path = self.folder / f"run-{self.run_id}.jpg"
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_bytes(jpg.tobytes())
            os.replace(tmp, path)

    def _event(self, t_s, kind: str, detail: dict) -> None:
        self.store.add_event(self.run_id, t_s, kind, detail, "video")


__all__ = ["VideoFeed"]
