"""Injected faults: each ends in a clear error naming the instrument, the bench safe, the log kept."""

import time

import numpy as np
import pytest

from drivers.bench import BenchConfig, open_bench
from drivers.errors import SetpointError
from drivers.protocol import QuenchProtocol
from drivers.quench import GammaNotReached, InstrumentFault, QuenchError, QuenchProcedure

SPEED = 20.0


def run_faulty(
    faults=None,
    generators="manual",
    speed=SPEED,
    duration_s=8.0,
    hook=None,
    slow=None,
    progress_hook=None,
    **cfg,
):
    bench = open_bench("sim", BenchConfig(generators=generators, speed=speed, faults=faults or {}, **cfg))
    samples, events = [], []

    def on_samples(batch):
        samples.extend(batch)
        if slow and batch[-1].t_s > slow[0]:
            time.sleep(slow[1])  # a host that stops reading for a while

    def on_event(kind, t_s, detail):
        events.append((kind, t_s, detail))
        if hook:
            hook(bench, kind)

    proc = QuenchProcedure(
        bench,
        QuenchProtocol.quench(1.68, 3.36, prep_s=1.0, duration_s=duration_s),
        on_samples=on_samples,
        on_event=on_event,
        on_progress=(lambda t, e, m: progress_hook(bench, m)) if progress_hook else None,
    )
    try:
        with pytest.raises(QuenchError) as info:
            proc.run()
        safe = bench.sim.is_safe()
        coil = bench.sim.coil
        gens_on = [g.on for g in bench.sim.generators.values()]
    finally:
        bench.close()
    return info.value, samples, events, safe, coil, gens_on


def after_quench(**opts):
    """A hook setting accelerometer port options 1 s (bench time) after the quench, e.g. drop_after:
    the fault lands mid-run however long the calibration took."""

    def hook(bench, kind):
        if kind == "relay_switched":
            port = bench.accelerometer.port
            at = bench.clock.now() - port._t_open + 1.0
            port.opts.update({k: (at if v == "AT" else v) for k, v in opts.items()})

    return hook


def assert_log_kept(samples, events, min_samples=5):
    """Samples up to the fault were delivered, with no hole in the log."""
    assert len(samples) >= min_samples
    t = np.array([s.t_s for s in samples])
    assert np.all(np.diff(t) > 0) and np.max(np.diff(t)) < 0.2
    assert events[-1][0] == "safe" and events[-1][2]["status"] == "failed"


def test_accelerometer_unplugged_mid_run():
    err, samples, events, safe, coil, gens = run_faulty(hook=after_quench(drop_after="AT"))
    assert isinstance(err, InstrumentFault) and err.instrument == "accelerometer"
    assert "accelerometer: reading the stream on simadxl://" in str(err) and "device disconnected" in str(err)
    assert safe and not coil and not any(gens)
    assert_log_kept(samples, events)
    assert samples[-1].t_s > 0  # the fault came after the quench; everything up to it is kept


def test_bridge_stalls_read_time_out():
    err, samples, events, safe, *_ = run_faulty(hook=after_quench(stall_after="AT", stall_s=100.0))
    assert err.instrument == "accelerometer"
    assert "no stream data for 0.5 s (read time-out" in str(err)
    assert safe
    assert_log_kept(samples, events)


def test_corrupt_frames_fail_the_run_beyond_the_limit():
    err, samples, events, safe, *_ = run_faulty(hook=after_quench(corrupt_every=20, corrupt_after="AT"))
    assert err.instrument == "accelerometer"
    assert "stream frames corrupt (CRC or sync), more than 1.0%" in str(err)
    assert safe
    assert_log_kept(samples, events)
    assert samples[-1].t_s > 0


def test_rare_corrupt_frames_are_flagged_as_gaps_and_the_run_completes():
    bench = open_bench("sim", BenchConfig(speed=SPEED, faults={"accelerometer": "corrupt_every=1500"}))
    samples = []
    try:
        result = QuenchProcedure(
            bench, QuenchProtocol.quench(1.68, 3.36, prep_s=1.0, duration_s=3.0), on_samples=samples.extend
        ).run()
        assert result.status == "completed" and bench.sim.is_safe()
        assert bench.accelerometer.frames_corrupt > 0
        gaps = [s for s in samples if "gap" in s.flags]
        assert 0 < len(gaps) <= bench.accelerometer.frames_corrupt
        # one missing sample still leaves a good fit (unless the window is a short one at a switch)
        assert all(s.gamma is not None or "too_few_samples" in s.flags for s in gaps)
        assert sum(s.gamma is not None for s in gaps) >= 0.8 * len(gaps)
    finally:
        bench.close()


def test_fifo_overflow_when_the_host_reads_too_slowly():
    err, samples, events, safe, *_ = run_faulty(
        {"accelerometer": "buffer=20000"}, speed=20.0, slow=(0.5, 0.06)
    )
    assert err.instrument == "accelerometer"
    assert "sensor FIFO overflowed" in str(err) and "samples lost" in str(err)
    assert safe
    assert_log_kept(samples, events)


def test_scpi_error_names_the_generator():
    err, samples, events, safe, coil, gens = run_faulty(
        {"generator 1": "fault=SOUR1:FREQ"}, generators="scpi"
    )
    assert err.instrument == "generator 1"
    assert "generator 1: refused 'SOUR1:FREQ 125 / SOUR1:VOLT" in str(
        err
    ) and '-200,"Execution error"' in str(err)
    assert safe and not any(gens)
    assert_log_kept(samples, events)  # generator 2's calibration windows came before


def test_relay_that_does_not_answer_the_status_query():
    err, samples, events, safe, coil, gens = run_faulty({"relay": "dead=1"}, relay_readback=True)
    assert err.instrument == "relay"
    assert "relay: no answer to the status query (a0 01 02 a3) within 0.5 s" in str(err)
    assert safe


def test_relay_without_readback_that_never_switches_is_caught_by_the_accelerometer():
    err, samples, events, safe, coil, gens = run_faulty({"relay": "dead=1"})
    assert err.instrument == "accelerometer", str(err)
    assert "no vibration measured with generator 2" in str(err) and "relay" in str(err)
    assert safe and not any(gens)


def test_gamma_not_reaching_the_target_after_the_quench():
    def relay_dies_once_prepared(bench, message):
        if message.startswith("prepared"):  # from now on the module swallows its commands
            bench.relay.port.opts["dead"] = True

    err, samples, events, safe, coil, gens = run_faulty(progress_hook=relay_dies_once_prepared)
    assert isinstance(err, GammaNotReached)
    assert "did not reach Γ_f = 3.36 ± 0.05 within 1.0 s of the quench" in str(err)
    # the Γ at 78 Hz is near 0: the diagnosis finds generator 1 still shaking the plate
    assert "the plate shakes at 125.0 Hz with Γ = 1.6" in str(err) and "did the relay switch" in str(err)
    assert safe and not any(gens)
    assert_log_kept(samples, events)
    assert any(k == "relay_switched" for k, _, _ in events)


def test_relay_losing_power_after_the_quench_is_noticed():
    def unplug_relay_after_reached(bench, kind):
        if kind == "gamma_reached":  # the module loses USB power: its coil drops, its port is gone
            bench.relay.port.opts["drop_after"] = 0.0
            bench.sim.relay_command(False)

    err, samples, events, safe, coil, gens = run_faulty(hook=unplug_relay_after_reached)
    assert isinstance(err, GammaNotReached)
    assert (
        "Γ left Γ_f = 3.36" in str(err)
        and "the plate shakes at 125.0 Hz with Γ = 1.6" in str(err)
        and "relay released" in str(err)
    )
    # the relay could not be told to release (its port is gone): the bench says so
    assert "could not be made fully safe: relay: writing a0 01 00 a1" in str(err)
    assert safe  # ... yet the unpowered coil is released and the outputs are off
    assert_log_kept(samples, events)


def test_generator_unplugged_mid_run_is_reported_by_the_shutdown():
    bench = open_bench("sim", BenchConfig(generators="scpi", speed=SPEED))

    def unplug_generator_2(kind, t_s, detail):
        if kind == "relay_switched":
            bench.generators[2].inst.port.opts["drop_after"] = 0.0

    try:
        proc = QuenchProcedure(
            bench, QuenchProtocol.quench(1.68, 3.36, prep_s=0.5, duration_s=2.0), on_event=unplug_generator_2
        )
        result = proc.run()  # generator 2 is not written to after the quench: its loss shows at shutdown
        assert result.status == "completed"
        assert [p for p in result.safe_problems if p.startswith("generator 2: sending 'OUTP1 0'")]
        assert "device disconnected" in result.safe_problems[0]
        sim = bench.sim
        # its output is still on (nobody could switch it off), but the released relay disconnects it
        assert sim.generators[2].on and not sim.generators[1].on and not sim.coil
        assert not sim.speaker_driven()
    finally:
        bench.close()


def test_manual_generator_dialled_off_its_frequency_is_caught_by_the_accelerometer():
    bench = open_bench("sim", BenchConfig(speed=SPEED))
    sim = bench.sim
    # the operator confirms 125 Hz but dials 3 % low
    bench.generators[1]._operator = lambda f, v, on: sim.set_generator(1, f_hz=f * 0.97, vpp=v, on=on)
    samples = []
    try:
        proc = QuenchProcedure(
            bench,
            QuenchProtocol.quench(1.68, 3.36, prep_s=0.5, duration_s=1.0),
            on_samples=samples.extend,
            prepare_timeout_s=3.0,
        )
        with pytest.raises(
            GammaNotReached,
            match=r"did not settle at 1.68 ± 0.05.*at 121.[23] Hz \(off the setting\);"
            r".*window flags: .*f_mismatch",
        ):
            proc.run()
        assert sim.is_safe()
        assert any("f_mismatch" in s.flags for s in samples)
    finally:
        bench.close()


def test_noise_that_passes_three_sigma_at_the_ceiling_is_still_no_vibration(monkeypatch):
    """Γ of pure noise is an amplitude, biased above zero: once in a few dozen runs (seen in CI) it
    came out at 3.1 σ with the relay dead, and the calibration blamed a weak generator ("needs about
    835 Vpp") instead of the drive path. A Γ at the ceiling far below the target is no vibration."""
    from drivers.calibrate import CalibrationPoint, Calibrator
    from drivers.errors import InstrumentError

    bench = open_bench("sim", BenchConfig(generators="scpi", speed=SPEED))
    try:
        cal = Calibrator(bench, monitor=None)
        monkeypatch.setattr(cal, "measure", lambda slot, f, vpp: CalibrationPoint(f, vpp, 0.0030, 0.00097))
        with pytest.raises(InstrumentError, match="no vibration measured with generator 2") as info:
            cal.tune_amplitude(2, 78.0, 0.5, 0.02)
        assert info.value.instrument == "accelerometer"
        # a generator that is merely too weak (a third of the target at the ceiling) is told so
        monkeypatch.setattr(cal, "measure",
                            lambda slot, f, vpp: CalibrationPoint(f, vpp, 0.17 * vpp / 5, 0.001))
        with pytest.raises(SetpointError, match="above the ceiling") as info:
            cal.tune_amplitude(2, 78.0, 0.5, 0.02)
        assert info.value.instrument == "generator 2"
    finally:
        bench.close()
