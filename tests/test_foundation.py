"""The foundation: settings validation, the health endpoint on a real SQLite file, the CLI."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.cli import build_parser
from server.settings import Settings, SettingsError, load_settings

ROOT = Path(__file__).resolve().parents[1]


def test_health_against_real_sqlite_file(tmp_path, monkeypatch):
    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(tmp_path))
    settings = load_settings()
    settings.check_writable()
    client = TestClient(create_app(settings))
    reply = client.get("/api/health")
    assert reply.status_code == 200
    body = reply.json()
    assert body["database"] is True
    assert body["bench"] == "sim"
    assert body["version"]
    assert (tmp_path / "shakelab.db").exists()


def test_health_reports_unreachable_database(tmp_path):
    missing = tmp_path / "no-such-folder" / "shakelab.db"
    client = TestClient(create_app(Settings(data_dir=tmp_path, database_url=f"sqlite:///{missing}")))
    body = client.get("/api/health").json()
    assert body["database"] is False
    assert body["status"] == "degraded"


def test_index_page_is_served(tmp_path):
    client = TestClient(create_app(Settings(data_dir=tmp_path)))
    reply = client.get("/")
    assert reply.status_code == 200
    assert "shakelab" in reply.text


@pytest.mark.parametrize(
    ("var", "value", "needle"),
    [
        ("SHAKELAB_PORT", "abc", "SHAKELAB_PORT=abc"),
        ("SHAKELAB_PORT", "70000", "SHAKELAB_PORT=70000"),
        ("SHAKELAB_BENCH", "laser", "SHAKELAB_BENCH=laser"),
        ("SHAKELAB_HOST", " ", "SHAKELAB_HOST"),
    ],
)
def test_bad_setting_names_the_variable(monkeypatch, var, value, needle):
    monkeypatch.setenv(var, value)
    with pytest.raises(SettingsError) as info:
        load_settings()
    message = str(info.value)
    assert needle in message
    assert "\n" not in message


def test_unwritable_database_path_is_refused(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    settings = Settings(data_dir=tmp_path, database_url=f"sqlite:///{blocker}/sub/shakelab.db")
    with pytest.raises(SettingsError, match="SHAKELAB_DATABASE_URL"):
        settings.check_writable()


def test_serve_with_bad_port_prints_one_line(tmp_path):
    env = dict(os.environ, SHAKELAB_PORT="abc", SHAKELAB_DATA_DIR=str(tmp_path))
    proc = subprocess.run([sys.executable, "-m", "server.cli", "serve"], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert "SHAKELAB_PORT=abc" in lines[0]
    assert "Traceback" not in proc.stderr


def test_cli_help_lists_serve():
    proc = subprocess.run([sys.executable, "-m", "server.cli", "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    assert "serve" in proc.stdout
    assert "serve" in build_parser().format_help()
