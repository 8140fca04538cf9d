"""The quench against the simulated bench, through the real drivers and pyserial (simulated clock)."""

import threading

import numpy as np
import pytest

from drivers.bench import BenchConfig, open_bench
from drivers.calibrate import Calibrator
from drivers.errors import SetpointError
from drivers.monitor import GammaMonitor
from drivers.protocol import QuenchProtocol
from drivers.quench import InvalidSetpoint, QuenchError, QuenchProcedure

SPEED = 20.0


def run_quench(gamma_f, generators="manual", prep_s=1.0, duration_s=3.0, dialect="keysight", **kw):
    bench = open_bench("sim", BenchConfig(generators=generators, scpi_dialect=dialect, speed=SPEED))
    samples, events = [], []
    proc = QuenchProcedure(
        bench,
        QuenchProtocol.quench(1.68, gamma_f, prep_s=prep_s, duration_s=duration_s),
        on_samples=samples.extend,
        on_event=lambda k, t, d: events.append((k, t, d)),
        **kw,
    )
    try:
        result = proc.run()
        safe = bench.sim.is_safe()
    finally:
        bench.close()
    return result, samples, events, safe


def check_gamma_log(samples, events, gamma_f, duration_s, tol=0.05):
    t_prep = next(t for k, t, _ in events if k == "prepared")
    t = np.array([s.t_s for s in samples])
    g = np.array([np.nan if s.gamma is None else s.gamma for s in samples])
    # once prepared, a window cut short by the switch (under 2 periods) says it has too few samples:
    # at most one, right before t = 0
    stub = np.array(["too_few_samples" in s.flags for s in samples]) & (t > t_prep)
    assert stub.sum() <= 1 and all(-2 / 125.0 <= x < 0 for x in t[stub])
    before = (t > t_prep) & (t < 0) & ~stub
    after = t > 1.0
    assert before.sum() >= 8 and after.sum() >= 0.9 * (duration_s - 1.0) / 0.11
    assert np.all(np.abs(g[before] - 1.68) <= tol), g[before]
    assert np.all(np.abs(g[after] - gamma_f) <= tol), g[after]
    return t, g


@pytest.mark.parametrize("gamma_f", [2.6, 3.36, 4.4])
def test_quench_reaches_targets(gamma_f):
    result, samples, events, safe = run_quench(gamma_f)
    assert result.status == "completed" and result.n_samples == len(samples)
    check_gamma_log(samples, events, gamma_f, 3.0)
    kinds = [k for k, _, _ in events]
    assert kinds.index("prepared") < kinds.index("relay_switched") < kinds.index("gamma_reached")
    assert dict((k, t) for k, t, _ in events)["relay_switched"] == 0.0
    assert safe
    t = [s.t_s for s in samples]
    assert t == sorted(t) and t[0] < -1.0 and t[-1] > 2.8


@pytest.mark.parametrize(
    "generators,dialect",
    [("scpi", "keysight"), ("scpi", "rigol"), ("scpi2ch", "keysight"), ("direct", "rigol")],
)
def test_quench_with_scpi_generators(generators, dialect):
    result, samples, events, safe = run_quench(3.36, generators=generators, duration_s=2.0, dialect=dialect)
    assert result.status == "completed" and safe
    check_gamma_log(samples, events, 3.36, 2.0)
    assert result.identities["generator 2"]["setpoint"]["output"] is False


def test_default_bench_gives_the_studys_gammas_at_one_volt():
    bench = open_bench("sim", BenchConfig(generators="scpi", speed=SPEED))
    try:
        mon = GammaMonitor(bench.accelerometer)
        cal = Calibrator(bench, mon)
        bench.accelerometer.start_stream()
        bench.select(1)
        g1 = cal.measure(1, 125.0, 1.0)
        bench.select(2)
        g2 = cal.measure(2, 78.0, 1.0)
    finally:
        bench.close()
    assert g1.gamma == pytest.approx(1.68, abs=0.01)
    assert g2.gamma == pytest.approx(3.36, abs=0.01)


def test_plate_motion_continuous_through_a_relay_switch():
    bench = open_bench("sim", BenchConfig(generators="scpi", speed=SPEED))
    try:
        sim = bench.sim
        for slot, f in ((1, 125.0), (2, 78.0)):
            bench.generator(slot).set_sine(f, 1.0)
            bench.generator(slot).output(True)
        bench.clock.sleep(0.3)
        t_sw = bench.select(2)
        t = np.linspace(t_sw - 0.005, t_sw + 0.05, 200001)
        z, v, a = sim.shaker.state(t)
        dt = t[1] - t[0]
        # no jumps: steps bounded by the largest velocity/acceleration times the step
        assert np.max(np.abs(np.diff(z))) <= np.max(np.abs(v)) * dt * 1.01
        assert np.max(np.abs(np.diff(v))) <= np.max(np.abs(a)) * dt * 1.01
    finally:
        bench.close()


def test_abort_from_another_thread_ends_safe_with_data_kept():
    bench = open_bench("sim", BenchConfig(speed=10.0))
    samples = []
    proc = QuenchProcedure(
        bench, QuenchProtocol.quench(1.68, 3.36, prep_s=1.0, duration_s=60.0), on_samples=samples.extend
    )

    def abort_after_quench(kind, t_s, detail):
        if kind == "gamma_reached":
            threading.Timer(0.05, proc.abort).start()

    proc.on_event = abort_after_quench
    try:
        result = proc.run()
        assert result.status == "aborted"
        assert bench.sim.is_safe()
        assert samples and samples[0].t_s < 0 and 0 < samples[-1].t_s < 30
    finally:
        bench.close()


def test_invalid_setpoints_refused_before_anything_is_sent():
    bench = open_bench("sim", BenchConfig(generators="scpi", speed=SPEED))
    try:
        ports = [bench.generators[s].inst.port for s in (1, 2)]
        for p in ports:
            p.wire_log.clear()
        for proto, match in (
            (QuenchProtocol.quench(1.68, 6.5), "Γ=6.5 refused: above Γ_max=6"),
            (QuenchProtocol.quench(1.68, 3.0, f_hz=1400.0), "f=1400.0 Hz refused"),
            (QuenchProtocol.quench(0.0, 3.0), "Γ=0.0 refused"),
        ):
            with pytest.raises(InvalidSetpoint, match=match):
                QuenchProcedure(bench, proto).run()
        assert all(len(p.wire_log) == 0 for p in ports)
        assert bench.accelerometer.streaming is False
    finally:
        bench.close()


def test_amplitude_above_ceiling_refused_with_what_it_would_need():
    bench = open_bench("sim", BenchConfig(speed=SPEED))
    bench.generators[2].limits = type(bench.generators[2].limits)(vpp_ceiling=0.9)
    try:
        with pytest.raises(
            InvalidSetpoint, match=r"generator 2: Γ_f=3.36 at 78 Hz needs (0.99|1.00)\d Vpp.*ceiling 0.9 Vpp"
        ):
            QuenchProcedure(bench, QuenchProtocol.quench(1.68, 3.36, prep_s=0.5, duration_s=1.0)).run()
        assert bench.sim.is_safe()
    finally:
        bench.close()


def test_calibrator_never_exceeds_gamma_max():
    bench = open_bench("sim", BenchConfig(generators="scpi", speed=SPEED))
    try:
        mon = GammaMonitor(bench.accelerometer)
        cal = Calibrator(bench, mon, gamma_max=3.0)
        bench.accelerometer.start_stream()
        bench.select(2)
        with pytest.raises(SetpointError, match="allowed 0 < Γ <= Γ_max=3.0"):
            cal.tune_amplitude(2, 78.0, 3.5, 0.02)
        p = cal.tune_amplitude(2, 78.0, 2.9, 0.02, vpp_start=0.05)
        assert p.gamma == pytest.approx(2.9, abs=0.02)
        assert max(q.gamma for q in cal.points) <= 3.0
        bench.select(1)
        cal.points.clear()
        f = cal.tune_frequency(1, 1.0, 2.0, f_lo=95.0, f_hi=125.0)
        assert f.gamma == pytest.approx(2.0, abs=0.02) and 95.0 < f.f_hz < 125.0 and f.vpp == 1.0
        assert max(q.gamma for q in cal.points) <= 3.0
        cal.points.clear()
        # at 1 Vpp, 90 Hz would give Γ ≈ 3.08 > Γ_max: found at a quarter of the amplitude, refused
        with pytest.raises(SetpointError, match=r"at 1 Vpp, 90 Hz would give Γ ≈ 3.0"):
            cal.tune_frequency(1, 1.0, 2.0, f_lo=90.0, f_hi=125.0)
        assert max(q.gamma for q in cal.points) < 1.0
    finally:
        bench.close()


def test_keyboard_interrupt_leaves_the_bench_safe_and_propagates():
    bench = open_bench("sim", BenchConfig(speed=SPEED))
    got = []

    def ctrl_c(samples):
        got.extend(samples)
        if samples[-1].t_s > 0.5:
            raise KeyboardInterrupt

    try:
        proc = QuenchProcedure(
            bench, QuenchProtocol.quench(1.68, 3.36, prep_s=0.5, duration_s=30.0), on_samples=ctrl_c
        )
        with pytest.raises(KeyboardInterrupt):
            proc.run()
        assert bench.sim.is_safe() and not bench.accelerometer.streaming
        assert got[0].t_s < 0 < got[-1].t_s
    finally:
        bench.close()


def test_operator_refusing_a_manual_setting_fails_the_run_safely():
    bench = open_bench("sim", BenchConfig(speed=SPEED))
    asked = []

    def refuse_generator_1(message):
        asked.append(message)
        return "generator 1" not in message

    try:
        proc = QuenchProcedure(
            bench, QuenchProtocol.quench(1.68, 3.36, prep_s=0.5, duration_s=1.0), confirm=refuse_generator_1
        )
        with pytest.raises(
            QuenchError,
            match=r"generator 1: operator did not confirm: Set generator 1 "
            r"\(Pasco PI-9587C\) to a sine of 125.000 Hz",
        ):
            proc.run()
        assert asked[0].startswith("Set generator 2 (Pasco PI-8127) to a sine of 78.000 Hz")
        assert bench.sim.is_safe()
    finally:
        bench.close()


def test_real_bench_without_ports_is_refused_clearly():
    with pytest.raises(
        SetpointError, match="the real bench needs accelerometer_url, relay_url in BenchConfig"
    ):
        open_bench("real")
    with pytest.raises(SetpointError, match="bench='lab': allowed 'sim' or 'real'"):
        open_bench("lab")
    with pytest.raises(SetpointError, match="generators='pasco'"):
        BenchConfig(generators="pasco")


def test_simulated_plate_motion_matches_the_shared_protocol_in_steady_state():
    from drivers.protocol import QuenchProtocol as QP
    from drivers.sim.shaker import Shaker

    shaker = Shaker()
    shaker.set_drive(0.0, 0.5, 125.0, 0.0)  # 1.0 Vpp at 125 Hz
    commanded = QP.quench(1.68, 3.36, prep_s=10.0, duration_s=1.0).plate()
    t = np.linspace(2.0, 2.1, 20001)  # transient long gone
    z_sim = shaker.state(t)[0]
    z_cmd = commanded.state(t - 10.0)[0]  # the protocol's preparation segment
    assert np.ptp(z_sim) / 2 == pytest.approx(np.ptp(z_cmd) / 2, rel=1e-3)
    assert np.ptp(z_sim) / 2 == pytest.approx(26.7e-6, rel=0.01)  # hardware.md: A ≈ 26.7 µm at Γ₀
    z, v, a = shaker.state(2.0)
    assert isinstance(z, float) and (z, v, a) == tuple(float(x[0]) for x in shaker.state(np.array([2.0])))
