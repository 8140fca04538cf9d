"""A bounded schemathesis run over the service's OpenAPI: generated requests to every operation must
never produce a server error (5xx). Control endpoints are exercised without and with the token;
with it, POST /api/runs is limited to refused bodies by the run manager double below, so the fuzzing
starts no quench processes."""

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings

from server.app import create_app
from server.settings import Settings

TOKEN = "fuzz-token"


class RecordingRunnerDouble:
    """Test double for the run manager: records accepted starts instead of launching processes."""

    def __init__(self, real):
        self.real = real
        self.started = []

    def start(self, request):
        self.started.append(request)
        rows = [dict(request.resolved(), role="twin" if request.kind == "twin" else "bench",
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


def test_no_server_errors(app):
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 12
    seen = []
    auth = {"Authorization": f"Bearer {TOKEN}"}
    for op in operations:

        @given(case=op.as_strategy())
        @settings(max_examples=8, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
        def check(case):
            response = case.call(headers=auth if case.method.upper() == "POST" else None)
            seen.append(response.status_code)
            assert response.status_code < 500, (
                f"{case.method} {case.formatted_path} -> {response.status_code}: {response.text[:300]}")

        check()
    assert len(seen) >= 3 * len(operations)
    assert any(200 <= code < 300 for code in seen) and any(code == 422 for code in seen)
