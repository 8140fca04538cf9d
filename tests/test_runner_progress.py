"""A twin run's progress as the run manager stores it: the compiling message while the worker compiles,
then an ETA from the simulated progress since the first report (the compilation before it is not in
it, though the engine's own real-time factor counts from the start)."""

from __future__ import annotations

import pytest

import server.runner as runner
from twin.numba_cache import COMPILING_MESSAGE


class Store:
    def __init__(self):
        self.progress = []

    def update_run_batched(self, run_id, **values):
        self.progress.append(values["progress"])


@pytest.fixture
def manager(tmp_path):
    from server.settings import Settings

    m = runner.RunManager(Store(), Settings(data_dir=tmp_path, token="t"))
    return m, runner._Active(1, "twin")


def test_compiling_then_an_eta_from_simulated_progress(manager, monkeypatch):
    m, act = manager
    clock = iter([100.0, 110.0, 120.0])
    monkeypatch.setattr(runner.time, "monotonic", lambda: next(clock))
    m._twin_message(act, {}, ("compiling", COMPILING_MESSAGE))
    assert m.store.progress[-1]["compiling"] is True and m.store.progress[-1]["message"] == COMPILING_MESSAGE
    # the first report comes after 120 s of compiling: the engine says 0.1 s simulated / 120 s
    m._twin_message(act, {}, ("progress", 0.1, 30.1, 0.1 / 120))
    first = m.store.progress[-1]
    assert first["eta_s"] is None and "compiling" not in first  # no rate measured yet, and not 36 000 s
    m._twin_message(act, {}, ("progress", 1.1, 30.1, 1.1 / 130))  # 1 s simulated in 10 s since
    assert m.store.progress[-1]["rtf"] == pytest.approx(0.1)
    assert m.store.progress[-1]["eta_s"] == pytest.approx(290.0)
    m._twin_message(act, {}, ("progress", 3.1, 30.1, 3.1 / 140))  # 3 s in 20 s
    assert m.store.progress[-1]["eta_s"] == pytest.approx(27.0 / 0.15)


def test_a_sweeps_task_publishes_the_compiling_message_and_the_same_eta(monkeypatch):
    import server.sweep as sweep

    sent = []
    out = sweep._Collector({"run_id": 7, "sweep": "s"}, sent.append)
    clock = iter([100.0, 110.0])
    monkeypatch.setattr(sweep.time, "monotonic", lambda: next(clock))
    out.put(("compiling", COMPILING_MESSAGE))
    assert sent[-1] == {"run_id": 7, "sweep": "s", "t_s": None, "message": COMPILING_MESSAGE,
                        "compiling": True}
    out.put(("progress", 0.1, 30.1, 0.1 / 120))
    assert out.progress["eta_s"] is None
    out.put(("progress", 1.1, 30.1, 1.1 / 130))
    assert out.progress["rtf"] == pytest.approx(0.1) and out.progress["eta_s"] == pytest.approx(290.0)
