"""The OpenAPI declares the error replies the service sends (issue 49 item 6): 422 as {detail: string,
errors: [{field, message}]}, 400 on every operation (Host, Content-Length), 413 on those that take a
body, 401 and 403 on those that need the token. Each declared error status is provoked on every
operation that declares it, and the reply is checked against the schema the document gives for it."""

import re

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.guards import MAX_BODY_BYTES
from server.settings import Settings

jsonschema_rs = pytest.importorskip("jsonschema_rs")

TOKEN = "contract-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("contract"), token=TOKEN)
    with TestClient(create_app(settings)) as c:
        c.app.state.sweep_launcher = lambda cmd, env, log_path: None
        yield c


@pytest.fixture(scope="module")
def schema(client):
    return client.get("/openapi.json").json()


def _operations(schema):
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            yield path, method, op


def _check(schema, path, method, reply):
    """The reply (JSON) is what the document declares for its status on this operation."""
    status = str(reply.status_code)
    declared = schema["paths"][path][method]["responses"]
    assert status in declared, f"{method.upper()} {path} answered {status}, not declared: {sorted(declared)}"
    body_schema = declared[status]["content"]["application/json"]["schema"]
    validator = jsonschema_rs.validator_for({**body_schema, "components": schema["components"]})
    body = reply.json()
    errors = [e.message for e in validator.iter_errors(body)]
    assert not errors, f"{method.upper()} {path} {status}: {body} does not match {body_schema}: {errors}"


def _filled(path, values=None):
    """The path with its parameters filled: integers 1 (or ``values``), names 'x'."""
    values = values or {}
    return re.sub(r"\{(\w+)\}", lambda m: str(values.get(m.group(1), "x" if "name" in m.group(1) else 1)),
                  path)


def test_the_document_declares_the_error_shapes(schema):
    text = str(schema)
    assert "HTTPValidationError" not in text  # FastAPI's list of {loc, msg, type} is not what is sent
    reply_422 = schema["components"]["schemas"]["ValidationReply"]
    assert reply_422["properties"]["detail"]["type"] == "string"
    assert reply_422["properties"]["errors"]["type"] == "array"
    assert set(reply_422["required"]) == {"detail", "errors"}
    n_secured = 0
    for path, method, op in _operations(schema):
        responses = op["responses"]
        where = f"{method.upper()} {path}"
        assert "400" in responses, where
        assert ("413" in responses) == (method == "post"), where
        if op.get("security"):
            n_secured += 1
            assert {"401", "403"} <= set(responses), where
        for status, response in responses.items():
            if int(status) >= 400:
                assert "application/json" in response.get("content", {}), f"{where} {status}"
        if "422" in responses:
            assert responses["422"]["content"]["application/json"]["schema"]["$ref"].endswith(
                "/ValidationReply"), where
    assert n_secured >= 10


def test_a_host_refusal_is_what_every_operation_declares(client, schema):
    for path, method, _ in _operations(schema):
        reply = client.request(method, _filled(path), headers={"Host": "rebound.example"})
        assert reply.status_code == 400, (path, reply.text)
        _check(schema, path, method, reply)


def test_a_bad_content_length_is_what_every_operation_declares(client, schema):
    for path, method, _ in _operations(schema):
        reply = client.request(method, _filled(path), headers={"Content-Length": "lots"})
        assert reply.status_code == 400, (path, reply.text)
        _check(schema, path, method, reply)


def test_token_refusals_are_what_every_control_operation_declares(client, schema):
    for path, method, op in _operations(schema):
        if not op.get("security"):
            continue
        for headers, status in (({}, 401), ({"Authorization": "Bearer not-it"}, 403)):
            reply = client.request(method, _filled(path), json={}, headers=headers)
            assert reply.status_code == status, (path, reply.text)
            _check(schema, path, method, reply)


def test_a_body_over_the_limit_is_what_every_post_declares(client, schema):
    big = b"{" + b" " * MAX_BODY_BYTES + b"}"
    for path, method, _ in _operations(schema):
        if method != "post":
            continue
        reply = client.request(method, _filled(path), content=big,
                               headers={**AUTH, "Content-Type": "application/json"})
        assert reply.status_code == 413, (path, reply.text)
        _check(schema, path, method, reply)


def _refusals(path, op):
    """Requests the validation of this operation refuses: a parameter beyond its bounds, outside its
    choices or its pattern; for a body, JSON that does not parse and a body of the wrong type."""
    for p in op.get("parameters", []):
        s = p.get("schema", {})
        options = s.get("anyOf", [s])
        bad = None
        for o in options:
            if o.get("type") == "integer" and "maximum" in o:
                bad = o["maximum"] + 1
            elif "enum" in o:
                bad = "no-such-choice"
            elif o.get("type") == "string" and "pattern" in o:
                bad = "!"
        if bad is None:
            continue
        if p["in"] == "path":
            yield {"url": _filled(path, {p["name"]: bad})}
        elif p["in"] == "query":
            yield {"url": _filled(path), "params": {p["name"]: bad}}
    if "requestBody" in op:
        yield {"url": _filled(path), "content": b'{"broken": ',
               "headers": {"Content-Type": "application/json"}}
        yield {"url": _filled(path), "json": [1, 2]}


def test_validation_refusals_are_what_every_operation_declares(client, schema):
    for path, method, op in _operations(schema):
        if "422" not in op["responses"]:
            continue
        tried = 0
        for request in _refusals(path, op):
            url = request.pop("url")
            headers = {**AUTH, **request.pop("headers", {})}
            reply = client.request(method, url, headers=headers, **request)
            if reply.status_code == 422:
                tried += 1
                _check(schema, path, method, reply)
                assert reply.json()["errors"], (path, reply.json())
        assert tried, f"{method.upper()} {path}: no refused request found"


def test_refusals_the_routes_raise_are_what_they_declare(client, schema):
    store = client.app.state.store
    (run,) = store.create_runs([dict(kind="bench", role="bench", status="completed", gamma0=1.68,
                                     gamma_f=3.5, f0_hz=125.0, f_hz=78.0, prep_s=1.0, duration=10.0,
                                     lattice=4, model="spherocube", preset="standard", seed=0,
                                     protocol={"segments": []})])
    cases = [
        ("/api/fits/melting-time", "get", {}, 422),  # no run can be fitted: errors is empty
        ("/api/fits/melting-time", "get", {"params": {"sweep": "nope"}}, 422),
        ("/api/runs/{run_id}/events", "post", {"json": {"kind": "melted", "t_s": -5}}, 422),
        ("/api/runs/{run_id}/stream", "get", {"params": {"cursor": "1.2"}}, 422),
        ("/api/runs/{run_id}", "get", {"url": "/api/runs/999"}, 404),
        ("/api/runs/{run_id}/events/{seq}/withdraw", "post",
         {"url": f"/api/runs/{run.id}/events/99/withdraw"}, 404),
        ("/api/runs/{run_id}/confirm", "post", {}, 409),
        ("/api/sweeps/{name}", "get", {"url": "/api/sweeps/none-such"}, 404),
    ]
    for path, method, request, status in cases:
        url = request.pop("url", _filled(path, {"run_id": run.id}))
        reply = client.request(method, url, headers=AUTH, **request)
        assert reply.status_code == status, (path, reply.text)
        _check(schema, path, method, reply)
    runner = client.app.state.runner
    runner._bench_run = run.id  # as while a bench run is active
    try:
        reply = client.post("/api/runs", json={"kind": "bench", "gamma_f": 3.4}, headers=AUTH)
    finally:
        runner._bench_run = None
    assert reply.status_code == 409 and reply.json()["run_id"] == run.id
    _check(schema, "/api/runs", "post", reply)


@pytest.mark.parametrize(("detail", "errors"), [
    ("t_s: must lie within 0 … 10 s; allowed: marks of the run", [
        {"field": "t_s", "message": "must lie within 0 … 10 s; allowed: marks of the run"}]),
    ("gamma_f='4:3:0.1': stop must not be below start",
     [{"field": "gamma_f", "message": "gamma_f='4:3:0.1': stop must not be below start"}]),
    ("sweep: no sweep named 'x'; known: a, b",
     [{"field": "sweep", "message": "no sweep named 'x'; known: a, b"}]),
    ("no finished runs match the selection; run quenches first", []),
])
def test_a_refusal_a_route_raises_is_spread_over_its_fields(detail, errors):
    from server.errors import field_errors

    assert field_errors(detail) == errors
