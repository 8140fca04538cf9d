"""Sweeps through the REST API on a real SQLite file: refused requests name the field and create
nothing, control needs the token, and a tiny sweep started with POST /api/sweeps runs in its own
process (a one-worker LocalCluster) and ends with its run completed in the service's own store."""

import os
import time

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings

TOKEN = "sweep-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def client(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, token=TOKEN, flush_interval_s=0.05))) as c:
        yield c


@pytest.mark.parametrize(("body", "says"), [
    ({"gamma_f": "4:3:0.1"}, "stop must not be below start"),
    ({"gamma_f": [13.0]}, "0 < Γ_f ≤ 12"),
    ({"gamma_f": "3.5", "lattice": 1}, "lattice"),
    ({"gamma_f": "3.5", "preset": "turbo"}, "preset"),
    ({"gamma_f": "3.5", "materials": {"stiffness": 1.0}}, "stiffness"),
    ({"gamma_f": "3.5", "materials": {"shared_contacts": 1.0}}, "shared_contacts"),
    ({"gamma_f": "3.5", "scheduler": "localhost:8786"}, "tcp://"),
    ({"gamma_f": "3.5", "speed": 2}, "not a field"),
    ({"gamma_f": "3.5", "after_melted_s": 8.0}, "only with stop_when_melted"),
])
def test_refused_sweeps_say_why_and_create_nothing(client, body, says):
    reply = client.post("/api/sweeps", json=body, headers=AUTH)
    assert reply.status_code == 422, reply.text
    assert says in reply.json()["detail"]
    assert client.get("/api/runs").json()["total"] == 0
    assert client.get("/api/sweeps").json()["items"] == []


def test_control_needs_the_token_and_unknown_sweeps_are_404(client):
    assert client.post("/api/sweeps", json={"gamma_f": "3.5"}).status_code == 401
    assert client.get("/api/sweeps/nothing-here").status_code == 404
    assert client.post("/api/sweeps/nothing-here/stop", headers=AUTH).status_code == 404


class FakeProcess:
    """What the launcher returns for a started process that keeps running."""

    pid = 4242

    def poll(self):
        return None


# a process that holds a run's claim as `shakelab sweep` does; the lock's path comes by the environment so
# that the holder's command line says "sweep" only where the test means it to
HOLDER = """
import fcntl, os, signal, sys
fd = os.open(os.environ["LOCK"], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)
os.ftruncate(fd, 0)
if os.environ.get("WRITE_PID"):
    os.write(fd, str(os.getpid()).encode())
signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
print("held", flush=True)
sys.stdin.read()
"""


def _hold(lock, *, write_pid: bool, says_sweep: bool):
    import subprocess
    import sys

    code = HOLDER + ("# shakelab sweep\n" if says_sweep else "")
    env = dict(os.environ, LOCK=str(lock), WRITE_PID="1" if write_pid else "")
    holder = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True, env=env)
    assert holder.stdout.readline().strip() == "held"
    return holder


def test_a_sweep_run_by_another_process_is_shown_and_stopped_through_its_lock(client, tmp_path):
    """A sweep started from a terminal (or left running by an earlier start of the service) on this data
    folder: the service names the process that holds its runs and stops it with SIGTERM, but signals
    nothing where the lock names no pid or a pid that is not a sweep process."""
    from server.sweep import run_files

    client.app.state.sweep_launcher = lambda cmd, env, log_path: None  # plans only
    body = {"gamma_f": [3.5], "realizations": 2, "lattice": 4, "duration": 0.1, "name": "elsewhere"}
    first, _ = client.post("/api/sweeps", json=body, headers=AUTH).json()["run_ids"]
    lock = run_files(tmp_path, "elsewhere", first)[0].with_suffix(".lock")
    assert client.get("/api/sweeps/elsewhere").json()["held_by"] == []
    for write_pid, says_sweep, why in ((False, True, "did not record its pid"),
                                       (True, False, "is not a sweep process; nothing was signalled")):
        holder = _hold(lock, write_pid=write_pid, says_sweep=says_sweep)
        try:
            reply = client.post("/api/sweeps/elsewhere/stop", headers=AUTH)
            assert reply.status_code == 409 and why in reply.json()["detail"], reply.text
            assert holder.poll() is None
        finally:
            holder.stdin.close()
            holder.wait(timeout=10)
    holder = _hold(lock, write_pid=True, says_sweep=True)
    try:
        shown = client.get("/api/sweeps/elsewhere").json()
        assert shown["held_by"] == [holder.pid] and shown["running"] is False
        assert client.get("/api/sweeps").json()["items"][0]["held_by"] == [holder.pid]
        stopped = client.post("/api/sweeps/elsewhere/stop", headers=AUTH)
        assert stopped.status_code == 200, stopped.text
        assert holder.wait(timeout=5) == 0, "SIGTERM reached the holder"
        assert stopped.json()["held_by"] == []
    finally:
        if holder.poll() is None:
            holder.kill()
        holder.wait(timeout=10)


def test_resume_names_the_runs_it_takes_on_and_refuses_unknown_ones(client):
    launched = []
    client.app.state.sweep_launcher = lambda cmd, env, log_path: launched.append(cmd)  # plans only
    body = {"gamma_f": [3.5, 4.0], "realizations": 2, "lattice": 4, "duration": 0.1, "name": "resumed"}
    planned = client.post("/api/sweeps", json=body, headers=AUTH).json()["run_ids"]
    assert len(planned) == 4 and launched[-1][-3:] == ["--resume", "resumed", "--no-progress"]

    assert client.post("/api/sweeps/resumed/resume", json={"runs": [1]}).status_code == 401
    assert client.post("/api/sweeps/nothing-here/resume", headers=AUTH).status_code == 404
    unknown = client.post("/api/sweeps/resumed/resume", json={"runs": [planned[0], 999]}, headers=AUTH)
    assert unknown.status_code == 422 and "[999]" in unknown.json()["detail"], unknown.text
    assert str(planned[1]) in unknown.json()["detail"]  # says which ids there are
    assert client.post("/api/sweeps/resumed/resume", json={"runs": []}, headers=AUTH).status_code == 422
    n_launched = len(launched)

    chosen = sorted(planned[2:])
    reply = client.post("/api/sweeps/resumed/resume", json={"runs": chosen[::-1], "retry_failed": True,
                                                            "workers": 1}, headers=AUTH)
    assert reply.status_code == 202, reply.text
    assert reply.json()["run_ids"] == chosen and len(launched) == n_launched + 1
    cmd = launched[-1]
    assert cmd[cmd.index("--runs") + 1] == ",".join(map(str, chosen))
    assert "--retry-failed" in cmd and cmd[cmd.index("--workers") + 1] == "1"
    assert client.get("/api/runs").json()["total"] == 4  # resuming plans nothing new

    everything = client.post("/api/sweeps/resumed/resume", headers=AUTH)  # no body: every run not done
    assert everything.status_code == 202 and sorted(everything.json()["run_ids"]) == sorted(planned)
    assert "--runs" not in launched[-1] and "--retry-failed" not in launched[-1]

    client.app.state.sweep_launcher = lambda cmd, env, log_path: FakeProcess()
    assert client.post("/api/sweeps/resumed/resume", headers=AUTH).json()["running"] is True
    busy = client.post("/api/sweeps/resumed/resume", headers=AUTH)
    assert busy.status_code == 409 and "running already" in busy.json()["detail"]


@pytest.mark.slow
def test_started_sweep_runs_to_completion_in_the_service_store(client):
    body = {"gamma_f": [4.2], "realizations": 1, "lattice": 4, "duration": 0.1, "workers": 1,
            "name": "api-sweep"}
    reply = client.post("/api/sweeps", json=body, headers=AUTH)
    assert reply.status_code == 202, reply.text
    started = reply.json()
    assert started["name"] == "api-sweep" and len(started["run_ids"]) == 1 and started["running"]
    run_id = started["run_ids"][0]
    assert client.get(f"/api/runs/{run_id}").json()["status"] in ("queued", "running", "completed")
    assert client.post("/api/sweeps", json=body, headers=AUTH).status_code in (409, 202)
    deadline = time.monotonic() + 150
    state = None
    while time.monotonic() < deadline:
        state = client.get("/api/sweeps/api-sweep").json()
        if not state["running"]:
            break
        time.sleep(0.5)
    log = open(started["log"]).read()
    assert state is not None and not state["running"], log[-2000:]
    assert state["counts"] == {"completed": 1}, log[-2000:]
    run = client.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "completed" and run["lattice"] == 4 and run["kind"] == "twin"
    series = client.get(f"/api/runs/{run_id}/series/phi_s").json()
    assert len(series["t"]) == 4  # frames at 0, 1/30, 2/30, 3/30 s
    assert run["tau_m"]["censored"] is True
    listed = client.get("/api/sweeps").json()["items"]
    assert [s["name"] for s in listed] == ["api-sweep"] and listed[0]["spec"]["lattice"] == 4
    assert listed[0]["gamma_f"] == [4.2] and listed[0]["counts"] == {"completed": 1}
