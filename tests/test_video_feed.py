"""Hardware in the loop with the simulated camera: a bench run on the simulated bench records its video
and fills its phi_s and n_c series from it; a camera unplugged mid-run leaves a flagged gap and the
quench completes."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from drivers.camera import Camera
from server.app import create_app
from server.settings import Settings

pytest.importorskip("drivers.quench")

TOKEN = "feed-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def _run(tmp_path, **bench_config):
    config = {"camera_width": 640, "camera_height": 512, "video_rate_hz": 4.0, **bench_config}
    settings = Settings(data_dir=tmp_path, token=TOKEN, sim_speedup=2.0, flush_interval_s=0.1,
                        bench_config=config)
    with TestClient(create_app(settings)) as client:
        r = client.post("/api/runs", json={"kind": "bench", "gamma_f": 3.36, "prep_s": 0.5, "duration": 6.0},
                        headers=AUTH)
        assert r.status_code == 201, r.text
        run_id = r.json()["id"]
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline:
            run = client.get(f"/api/runs/{run_id}").json()
            if run["status"] not in ("queued", "running"):
                break
            time.sleep(0.3)
        phi = client.get(f"/api/runs/{run_id}/series/phi_s").json()
        n_c = client.get(f"/api/runs/{run_id}/series/n_c").json()
        events = client.get(f"/api/runs/{run_id}/events").json()["items"]
        image = client.get(f"/api/runs/{run_id}/video/image")
        run["_image"] = (image.status_code, image.headers.get("content-type"), image.content[:3])
        return run, phi, n_c, events


def test_a_bench_run_on_the_simulated_bench_measures_its_layer_from_video(tmp_path):
    run, phi, n_c, events = _run(tmp_path)
    assert run["status"] == "completed", run
    assert run["instruments"]["camera"]["kind"] == "sim"
    assert len(phi["t"]) >= 2 and all(t >= -0.5 for t in phi["t"])  # from the quench (prep 0.5 s)
    assert min(phi["v"]) >= 0.95  # the crystal at rest, seen at 640 × 512 (d ≈ 14 px)
    assert n_c["v"] and max(n_c["v"]) == 0
    video = [e for e in events if e["kind"] == "video"]
    assert video and video[0]["detail"]["file"] == f"video/run-{run['id']}.mp4"
    assert run["_image"] == (200, "image/jpeg", b"\xff\xd8\xff")  # the camera panel's frame, drawn over
    cam = Camera(tmp_path / "video" / f"run-{run['id']}.mp4")
    assert cam.read().image.shape == (512, 640, 3)


def test_a_camera_unplugged_mid_run_is_a_gap_and_the_quench_goes_on(tmp_path):
    run, phi, n_c, events = _run(tmp_path, faults={"camera": "drop_after=0&back_after=1e9"})
    assert run["status"] == "completed", run
    assert any(e["kind"] == "video_gap" for e in events)
    assert not phi["t"] and run["_image"][0] == 404
