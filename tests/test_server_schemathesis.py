"""A bounded schemathesis run over the service's OpenAPI, with the checks that found GET /api/runs'
offset overflow: generated requests to every operation (valid and invalid, a fixed seed) never
produce a server error (5xx), and every reply's status and body are those the document declares for
that operation (not_a_server_error, status_code_conformance, response_schema_conformance). Control
endpoints are called with the token; POST /api/runs then reaches the run manager double below, and
sweeps and calibrations are planned but not launched, so the fuzzing starts no process."""

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.generation.hypothesis.builder import HypothesisTestConfig, HypothesisTestMode, create_test
from schemathesis.specs.openapi.checks import response_schema_conformance, status_code_conformance

from server.app import create_app
from server.settings import Settings

TOKEN = "fuzz-token"


class RecordingRunnerDouble:
    """Test double for the run manager: records accepted starts instead of launching processes."""

    def __init__(self, real):
        self.real = real
        self.started = []

    def start(self, request, materials=None):
        self.started.append(request)
        values = request.resolved()
        values.pop("material_set")
        values["materials"] = materials or None
        rows = [dict(values, role="twin" if request.kind == "twin" else "bench",
                     status="completed", protocol={"segments": []})]
        return self.real.store.create_runs(rows)[0]

    def __getattr__(self, name):
        return getattr(self.real, name)

    def abort(self, run_id):
        return None


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("fuzz"), token=TOKEN, bench="sim"))
    app.state.runner = RecordingRunnerDouble(app.state.runner)
    app.state.sweep_launcher = lambda cmd, env, log_path: None  # POST /api/sweeps plans, starts nothing
    store = app.state.store
    store.create_runs([dict(kind="twin", role="twin", status="completed", gamma0=1.68, gamma_f=3.5,
                            f0_hz=125.0, f_hz=60.0, prep_s=0.0, duration=5.0, lattice=4, model="spherocube",
                            preset="standard", seed=0, protocol={"segments": []})])
    store.append_samples(1, "gamma", [0.0, 0.1], [3.3, 3.4])
    store.flush()
    return app


CHECKS = [not_a_server_error, status_code_conformance, response_schema_conformance]
EXAMPLES = 4
"""Generated requests per operation, beside the coverage phase's boundary cases: the whole run stays
well under a minute."""


def test_generated_requests_get_declared_replies_and_no_server_error(app):
    """Schemathesis' coverage phase (each parameter at its declared bounds and just beyond, valid and
    invalid: a bound larger than SQLite's integer gives a 500 there) and its fuzzing phase (valid and
    invalid requests, a fixed seed)."""
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 12
    seen = {}
    auth = {"Authorization": f"Bearer {TOKEN}"}
    config = HypothesisTestConfig(
        project=schema.config, modes=[HypothesisTestMode.COVERAGE, HypothesisTestMode.FUZZING], seed=49,
        settings=settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                          suppress_health_check=list(HealthCheck)))
    for op in operations:

        def check(case):
            headers = auth if case.method.upper() != "GET" else None
            response = case.call(headers=headers)
            seen.setdefault(case.operation.label, []).append(response.status_code)
            case.validate_response(response, checks=CHECKS, headers=headers)

        create_test(operation=op, test_func=check, config=config)()
    codes = [c for cs in seen.values() for c in cs]
    assert len(seen) == len(operations) and len(codes) >= 5 * len(operations)
    assert any(200 <= c < 300 for c in codes) and any(c == 422 for c in codes)
    # the coverage phase asked for offsets beyond the largest one the database holds
    assert 422 in seen["GET /api/runs"]


def test_the_offset_that_overflowed_sqlite_is_refused_as_declared(app):
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    op = schema["/api/runs"]["GET"]
    case = op.Case(query={"offset": 9223372036854775808})
    response = case.call()
    assert response.status_code == 422
    case.validate_response(response, checks=CHECKS)


@pytest.mark.parametrize("path", ["0" * 1000, "clip\x00.avi"])
def test_a_video_path_the_file_system_cannot_look_up_is_refused_as_declared(app, path):
    """What the run above found: a file name longer than the file system's limit (or with a NUL byte)
    made the lookup raise, a 500; it is a 422 naming the path in brief."""
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    case = schema["/api/runs/{run_id}/video"]["POST"].Case(path_parameters={"run_id": 1}, body={"path": path})
    auth = {"Authorization": f"Bearer {TOKEN}"}
    response = case.call(headers=auth)
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    assert "not a file name this file system can look up" in detail and len(detail) < 300
    case.validate_response(response, checks=CHECKS, headers=auth)
