"""Faults the service was probed for (issue 49): query bounds that overflow the database, bodies read
before they are refused, input echoed at length, a fit broken by a run that never reached its quench,
operator marks outside the run, the bench after a crash, the OpenAPI contract against the replies,
and the smaller ones (sweep names, the bench's state, malformed JSON, the database password in the
log, Host headers)."""

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.routes.common import ID_MAX
from server.settings import Settings

TOKEN = "faults-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def _row(**over):
    row = dict(kind="twin", role="twin", status="completed", gamma0=1.68, gamma_f=3.5, f0_hz=125.0,
               f_hz=60.0, prep_s=0.0, duration=5.0, lattice=4, model="spherocube", preset="standard",
               seed=0, protocol={"segments": []})
    row.update(over)
    return row


@pytest.fixture
def client(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, token=TOKEN, flush_interval_s=0.05))) as c:
        yield c


# -- integers bounded as the ids are -----------------------------------------------------------------

def _integer_parameters(schema: dict):
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            for p in op.get("parameters", []):
                s = p.get("schema", {})
                options = s.get("anyOf", [s])
                if any(o.get("type") == "integer" for o in options):
                    yield method, path, p, next(o for o in options if o.get("type") == "integer")


def test_every_integer_parameter_has_a_ceiling_the_database_holds(client):
    schema = client.get("/openapi.json").json()
    found = list(_integer_parameters(schema))
    assert any(p["name"] == "offset" for _, _, p, _ in found)
    for method, path, p, s in found:
        assert "maximum" in s and s["maximum"] <= ID_MAX, f"{method} {path} {p['name']}: {s}"


@pytest.mark.parametrize("offset", [2**63, 2**31])
def test_offset_beyond_the_ids_is_a_422_not_a_500(client, offset):
    reply = client.get(f"/api/runs?offset={offset}")
    assert reply.status_code == 422, reply.text
    assert reply.json()["errors"][0]["field"] == "offset"


def test_offset_at_the_ceiling_is_served(client):
    reply = client.get(f"/api/runs?offset={ID_MAX}")
    assert reply.status_code == 200, reply.text
    assert reply.json()["items"] == []


# -- sweep names are folder names under <data dir>/sweeps, never the folder itself or above it -------

@pytest.mark.parametrize("name", [".", "..", ".hidden"])
def test_sweep_names_of_dots_are_refused_everywhere(client, tmp_path, name):
    launched = []
    client.app.state.sweep_launcher = lambda cmd, env, log_path: launched.append(log_path)
    reply = client.post("/api/sweeps", json={"gamma_f": "3.5", "name": name}, headers=AUTH)
    assert reply.status_code == 422, reply.text
    assert reply.json()["errors"][0]["field"] == "name"
    assert not launched and not (tmp_path / "sweep.log").exists()
    quoted = name.replace(".", "%2E")
    assert client.get(f"/api/sweeps/{quoted}").status_code == 422
    assert client.post(f"/api/sweeps/{quoted}/resume", headers=AUTH).status_code == 422
    assert client.get(f"/api/fits/melting-time?sweep={quoted}").status_code == 422


@pytest.mark.parametrize("name", [".", "..", "..x", "é"])
def test_a_sweep_spec_refuses_names_that_are_not_plain_folder_names(name):
    from server.sweep import SweepError, SweepSpec

    with pytest.raises(SweepError, match="not beginning with '.'"):
        SweepSpec(gamma_f=(3.5,), realizations=1, lattice=4, duration_s=1.0, name=name)


def test_a_sweep_name_with_inner_dots_is_still_allowed(client):
    client.app.state.sweep_launcher = lambda cmd, env, log_path: None
    reply = client.post("/api/sweeps", json={"gamma_f": "3.5", "name": "v1.2-run_3", "lattice": 4,
                                             "duration": 1.0, "realizations": 1}, headers=AUTH)
    assert reply.status_code == 202, reply.text


# -- request bodies: a ceiling before anything is parsed, and refused input never echoed at length ---

def test_a_body_over_the_limit_is_a_413_before_the_token_is_looked_at(client):
    from server.guards import MAX_BODY_BYTES

    big = b"{" + b" " * MAX_BODY_BYTES + b"}"
    for headers in ({}, AUTH):  # without a token it is not a 401: nothing of the request was used
        reply = client.post("/api/runs", content=big, headers={**headers, "Content-Type": "application/json"})
        assert reply.status_code == 413, reply.text
        assert f"larger than {MAX_BODY_BYTES} bytes" in reply.json()["detail"]
    assert client.get("/api/runs").json()["total"] == 0


def test_a_chunked_body_is_cut_off_at_the_limit(client):
    from server.guards import MAX_BODY_BYTES

    sent = []

    def chunks():  # no Content-Length: the service counts what arrives
        yield b'{"kind": "twin", "gamma_f": 3.5, "text": "'
        for _ in range(4 * MAX_BODY_BYTES // 65536):
            sent.append(1)
            yield b"x" * 65536
        yield b'"}'

    reply = client.post("/api/runs", content=chunks(), headers={**AUTH, "Content-Type": "application/json"})
    assert reply.status_code == 413, reply.text
    assert "larger than" in reply.json()["detail"]
    assert client.get("/api/runs").json()["total"] == 0


def test_a_body_just_under_the_limit_is_read_and_validated(client):
    from server.guards import MAX_BODY_BYTES

    body = b'{"kind": "twin", "gamma_f": 3.5, "preset": "' + b"p" * (MAX_BODY_BYTES - 100) + b'"}'
    reply = client.post("/api/runs", content=body, headers={**AUTH, "Content-Type": "application/json"})
    assert reply.status_code == 422, reply.text
    assert reply.json()["errors"][0]["field"] == "preset"


@pytest.mark.parametrize(("path", "body", "field"), [
    ("/api/runs", {"kind": "twin", "gamma_f": "9" * 900_000 + "x"}, "gamma_f"),
    ("/api/runs", {"kind": "twin", "gamma_f": 3.5, "preset": "p" * 900_000}, "preset"),
    ("/api/runs", {"kind": "x" * 900_000, "gamma_f": 3.5}, "kind"),
    ("/api/sweeps", {"gamma_f": "3" * 900_000 + ":x"}, None),
])
def test_refused_input_is_not_echoed_at_length(client, path, body, field):
    reply = client.post(path, json=body, headers=AUTH)
    assert reply.status_code == 422, reply.text[:300]
    assert len(reply.content) < 2000, f"{len(reply.content)} bytes: {reply.text[:300]}"
    if field is not None:
        assert reply.json()["errors"][0]["field"] == field
    assert "characters" in reply.json()["detail"]  # it says how long the value was


def test_malformed_json_says_what_and_where(client):
    reply = client.post("/api/runs", content=b'{"kind": "twin", ', headers={**AUTH, "Content-Type": "application/json"})
    assert reply.status_code == 422
    detail = reply.json()["detail"]
    assert detail.startswith("body: is not valid JSON: "), detail
    assert "at character 17" in detail and "JSON decode error" not in detail
    assert reply.json()["errors"] == [{"field": "body", "message": detail.removeprefix("body: ")}]
