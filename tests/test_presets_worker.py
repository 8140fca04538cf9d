"""A twin run applies its preset and, given needs, the selector's choice, and records both; told to
stop when melted, it ends at the confirmation of τ_m."""

import threading

import pytest

from drivers.protocol import QuenchProtocol
from server.twin_worker import run_twin


class _Out(list):
    def put(self, msg):
        self.append(msg)


def _spec(tmp_path, **extra):
    proto = QuenchProtocol.quench(1.68, 3.5, f0_hz=125.0, f_hz=60.0, prep_s=0.05, duration_s=0.05)
    return {"run_id": 1, "protocol": proto.to_dict(), "lattice": 2, "model": "spherocube",
            "preset": "standard", "seed": 0, "frame_interval_s": 0.01,
            "frames_path": str(tmp_path / "run.frames"), "checkpoint_path": None, **extra}


def _events(out, kind):
    return [m[3] for m in out if m[0] == "event" and m[2] == kind]


def test_the_preset_is_applied_and_recorded(tmp_path):
    out = _Out()
    run_twin(_spec(tmp_path, preset="draft"), out, threading.Event())
    assert out[-1][:2] == ("done", "completed")
    (ev,) = _events(out, "preset")
    assert ev["preset"] == "draft" and ev["k_n"] == pytest.approx(0.25 * 2.4e4)
    assert ev["dt_s"] > 1.9e-5


def test_needs_pick_the_preset_or_the_plate_only_scene(tmp_path):
    out = _Out()
    run_twin(_spec(tmp_path, needs={"contact_time": 0.1}), out, threading.Event())
    (sel,) = _events(out, "model_selected")
    assert sel["preset"] == "standard" and "draft misses contact_time" in sel["reason"]
    assert _events(out, "preset")[0]["preset"] == "standard"
    out = _Out()
    run_twin(_spec(tmp_path, needs={"gamma": 0.01}), out, threading.Event())
    assert _events(out, "model_selected")[0]["plate_only"]
    assert not any(m[0] == "frame" for m in out)  # no particle engine ran
    (gamma,) = [m for m in out if m[0] == "samples" and m[1] == "gamma"]
    assert max(gamma[3]) == pytest.approx(3.5, rel=0.02)
    assert out[-1] == ("done", "completed", None, None)


def test_unmeetable_needs_fail_the_run_with_the_reason(tmp_path):
    out = _Out()
    run_twin(_spec(tmp_path, needs={"contact_time": 1e-6}), out, threading.Event())
    assert out[-1][:2] == ("done", "failed") and "best stated" in out[-1][2]


def test_a_run_told_to_stop_when_melted_ends_at_the_confirmation(tmp_path):
    """4 × 4 cubes with the soft tangential spring at Γ_f = 8 melt within 0.3 s; τ_m is confirmed 2 s
    later (Φ_s ≤ 0.2 held), and the run of 10 s ends there, completed, its τ_m not censored."""
    proto = QuenchProtocol.quench(1.68, 8.0, f0_hz=125.0, f_hz=60.0, prep_s=0.0, duration_s=10.0)
    out = _Out()
    run_twin(_spec(tmp_path, protocol=proto.to_dict(), lattice=4, frame_interval_s=1 / 29, threads=1,
                   materials={"kt_over_kn": 0.003}, stop_when_melted=True), out, threading.Event())
    (melted,) = _events(out, "melted")
    last_frame_t = [m[2] for m in out if m[0] == "frame"][-1]
    assert out[-1][:2] == ("done", "completed") and out[-1][3]["censored"] is False
    assert melted["confirmed_at_s"] <= last_frame_t < melted["confirmed_at_s"] + 0.5


def test_a_run_told_to_go_on_after_melting_ends_that_much_after_the_confirmation(tmp_path):
    """As above, with after_melted_s = 0.5: the run goes on 0.5 s past the confirmation, to see the
    liquid settle, and ends there, completed."""
    proto = QuenchProtocol.quench(1.68, 8.0, f0_hz=125.0, f_hz=60.0, prep_s=0.0, duration_s=10.0)
    out = _Out()
    run_twin(_spec(tmp_path, protocol=proto.to_dict(), lattice=4, frame_interval_s=1 / 29, threads=1,
                   materials={"kt_over_kn": 0.003}, stop_when_melted=True, after_melted_s=0.5), out,
             threading.Event())
    (melted,) = _events(out, "melted")
    last_frame_t = [m[2] for m in out if m[0] == "frame"][-1]
    assert out[-1][:2] == ("done", "completed") and out[-1][3]["censored"] is False
    # the confirmation comes at the first frame 2 s (the hold) after τ_m: the run goes on to τ_m + 2.5 s
    assert melted["tau_m_s"] + 2.0 + 0.5 <= last_frame_t + 1e-9
    assert last_frame_t < melted["confirmed_at_s"] + 0.5 + 0.1


def test_a_run_told_to_stop_after_k_escapes_ends_at_the_kth(tmp_path):
    """The same melting 4 × 4 layer, told to stop at its 2nd escape: it ends, completed, at the frame
    that saw it (two cubes may leave in one frame), long before its 10 s."""
    proto = QuenchProtocol.quench(1.68, 8.0, f0_hz=125.0, f_hz=60.0, prep_s=0.0, duration_s=10.0)
    out = _Out()
    run_twin(_spec(tmp_path, protocol=proto.to_dict(), lattice=4, frame_interval_s=1 / 29, threads=1,
                   materials={"kt_over_kn": 0.003}, stop_after_escapes=2), out, threading.Event())
    out = list(out)
    second = next(i for i, m in enumerate(out) if m[0] == "event" and m[2] == "cube_escaped"
                  and m[3]["n_c"] >= 2)
    assert out[-1][:2] == ("done", "completed")
    assert [m[0] for m in out[second:]].count("frame") == 1  # the frame that saw it is the last
    assert [m[2] for m in out if m[0] == "frame"][-1] < 5.0
