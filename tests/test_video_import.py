"""Recorded videos into the run store: `shakelab video analyse` and POST /api/runs/{id}/video, on a
small video generated here (a 10 × 10 crystal from which two cubes climb onto the layer)."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from drivers.camera import CameraFrame, VideoRecorder
from drivers.sim_camera import CameraView, lattice_poses, render
from server.app import create_app
from server.cli import main
from server.settings import Settings

D = 0.005
BOX = ((10 + 0.3) * D, (10 + 0.3) * D)
TOKEN = "video-test-token"


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """18 frames at 30 /s: 6 of the crystal at rest, two cubes jumping up (2 frames) and sliding half
    over a neighbour (3 frames), then 7 frames lying there. The first frame is 0.2 s before the quench."""
    view = CameraView(box=BOX, side=D, width=640, height=512, noise=2.0, blur_px=0.8)
    p0, q = lattice_poses(BOX, D, 10)
    climbers, shifts = [33, 66], np.array([[0.5, 0.0], [0.0, 0.5]]) * D
    path = tmp_path_factory.mktemp("video") / "run.mp4"
    rec = VideoRecorder(path, fps=30, size=(640, 512))
    for k in range(18):
        pos = p0.copy()
        j = k - 6
        if j >= 0:
            pos[climbers, 2] = 0.5 * D + min(1.0, (j + 1) / 2) * D
            pos[climbers, :2] += shifts * min(1.0, max(0.0, (j - 1) / 3))
        rec.write(CameraFrame(k, k / 30, render(view, positions=pos, orientations=q)))
    rec.close()
    return path


def test_the_command_line_stores_a_video_as_a_bench_run(video, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(tmp_path))
    out_json = tmp_path / "analysis.json"
    rc = main(["video", "analyse", str(video), "--lattice", "10", "--t0", "-0.2", "--gamma-f", "3.45",
               "--json", str(out_json)])
    said = capsys.readouterr().out
    assert rc == 0, said
    assert "N_c = 2" in said and "18 frames" in said and "stored as run 1" in said
    assert out_json.exists()
    from server.database import make_engine
    from server.store import Store

    store = Store(make_engine(f"sqlite:///{tmp_path / 'shakelab.db'}"))
    run = store.get_run(1)
    assert run.kind == "bench" and run.status == "completed" and run.gamma_f == 3.45
    assert run.n_escaped == 2 and run.tau_m_censored and run.tau_m_s is None
    phi = store.read_series(1, "phi_s")
    n_c = store.read_series(1, "n_c")
    assert phi and n_c
    escapes = [e for e in store.read_events(1) if e.kind == "cube_escaped"]
    assert [e.source for e in escapes] == ["video", "video"]
    # the escapes are after the climb began (frame 6, 0.0 s after the quench) and within its frames
    assert all(0.0 <= e.t_s <= 0.2 for e in escapes)


def test_the_light_s_azimuth_is_an_analysis_setting_and_a_bench_field(video, tmp_path, capsys):
    import json

    from drivers.bench import BenchConfig
    from drivers.errors import SetpointError

    out_json = tmp_path / "lit.json"
    assert main(["video", "analyse", str(video), "--lattice", "10", "--light-azimuth", "30",
                 "--json", str(out_json)]) == 0
    assert "N_c = 2" in capsys.readouterr().out
    assert json.loads(out_json.read_text())["settings"]["light_azimuth_deg"] == 30.0
    with pytest.raises(SetpointError, match="camera_light_azimuth_deg=400: allowed -360..360"):
        BenchConfig(camera_light_azimuth_deg=400)


def test_a_file_that_is_not_a_video_or_shows_no_box_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "notes.mp4"
    bad.write_text("not a video\n" * 100)
    assert main(["video", "analyse", str(bad)]) == 2
    assert "not a video" in capsys.readouterr().err
    dark = tmp_path / "dark.mp4"
    rec = VideoRecorder(dark, fps=30, size=(320, 256))
    for k in range(6):
        rec.write(CameraFrame(k, k / 30, np.full((256, 320), 35, np.uint8)))
    rec.close()
    assert main(["video", "analyse", str(dark)]) == 2
    assert "--box-corners" in capsys.readouterr().err


def test_the_api_analyses_a_video_into_its_bench_run(video, tmp_path):
    (tmp_path / "video").mkdir()
    shutil.copy(video, tmp_path / "video" / "run.mp4")
    app = create_app(Settings(data_dir=tmp_path, token=TOKEN, flush_interval_s=0.05))
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with TestClient(app) as client:
        store = app.state.store
        (run,) = store.create_runs([{
            "kind": "bench", "role": "bench", "status": "completed", "gamma0": 1.68, "gamma_f": 3.4,
            "f0_hz": 125.0, "f_hz": 78.0, "prep_s": 0.0, "duration": 1.0, "lattice": 10,
            "model": "spherocube", "preset": "standard", "seed": 0, "protocol": {}}])
        body = {"path": "video/run.mp4", "lattice": 10, "t0_s": -0.2}
        assert client.post(f"/api/runs/{run.id}/video", json=body).status_code == 401
        r = client.post(f"/api/runs/{run.id}/video", json={**body, "path": "../elsewhere.mp4"}, headers=auth)
        assert r.status_code == 422 and "inside the data folder" in r.json()["detail"]
        r = client.post(f"/api/runs/{run.id}/video", json=body, headers=auth)
        assert r.status_code == 202, r.text
        deadline = time.monotonic() + 120
        kinds = []
        while time.monotonic() < deadline:
            kinds = [e["kind"] for e in client.get(f"/api/runs/{run.id}/events").json()["items"]]
            if "video" in kinds or "video_failed" in kinds:
                break
            time.sleep(0.2)
        assert "video" in kinds, kinds
        assert kinds.count("cube_escaped") == 2
        got = client.get(f"/api/runs/{run.id}").json()
        assert got["n_escaped"] == 2 and got["tau_m"]["censored"]
        assert len(client.get(f"/api/runs/{run.id}/series/phi_s").json()["t"]) == 18
        again = client.post(f"/api/runs/{run.id}/video", json=body, headers=auth)
        assert again.status_code == 409 and "Φ_s" in again.json()["detail"]
