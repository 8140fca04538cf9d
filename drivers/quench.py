"""The Γ₀ → Γ_f quench on the bench: prepare, quench, log, and always leave the bench safe.

    bench = open_bench("sim")
    proc = QuenchProcedure(bench, QuenchProtocol.quench(1.68, 3.36), on_samples=store)
    result = proc.run()       # QuenchResult; a fault raises a QuenchError subclass
    proc.abort()              # from any thread: run() returns status "aborted"

Steps (``run``):

1. Check the protocol against the bench before sending anything (two segments: preparation at
   Γ₀/f₀, quench to Γ_f/f; Γ ≤ Γ_max; f inside the generator limits and below the aliasing limit).
2. Calibrate generator 2 without disturbing the layer: connect it at f, tune it closed loop to a
   low probe Γ (``probe_gamma``, below the Γ = 1 at which cubes leave the floor) and scale its
   amplitude linearly to Γ_f; then release the relay and set generator 2 to that amplitude.
3. Prepare: generator 1 at f₀ tuned closed loop to Γ₀; wait until ``steady_windows`` successive
   windows lie within ``gamma_tolerance`` of Γ₀ (event "prepared"), then shake for the
   preparation segment's duration.
4. Quench at t = 0: the relay switch command is the time origin (event "relay_switched"); log Γ(t)
   for the quench segment's duration. Γ must come within tolerance of Γ_f within
   ``reach_timeout_s`` (event "gamma_reached"), otherwise :class:`GammaNotReached`.
5. Always: outputs off, relay released (:meth:`Bench.safe`), stream stopped.

Samples are windows of whole periods (``window_s``) with t_s (s from the quench) at their centre.
Preparation samples are held back until the quench fixes t = 0 and are then delivered at once with
their exact (negative) t_s; after the quench they are delivered as they come. If the run fails
before the quench, the held samples are delivered with t_s relative to the moment of the failure.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.bench import Bench
from drivers.calibrate import Calibrator
from drivers.errors import InstrumentError, SetpointError
from drivers.monitor import GammaMonitor, WindowGamma
from drivers.protocol import QuenchProtocol


class QuenchError(Exception):
    """The run failed; the message names the instrument and what happened."""

    instrument = "bench"


def _named(instrument: str, message: str) -> str:
    return message if message.startswith(f"{instrument}:") else f"{instrument}: {message}"


class InstrumentFault(QuenchError):
    """An instrument failed or refused during the run."""

    def __init__(self, instrument: str, message: str):
        super().__init__(_named(instrument, message))
        self.instrument = instrument


class GammaNotReached(QuenchError):
    """Γ did not settle at Γ₀ or did not reach Γ_f in time."""

    instrument = "accelerometer"


class InvalidSetpoint(QuenchError, ValueError):
    """A protocol or setting refused before it was sent."""

    def __init__(self, instrument: str, message: str):
        super().__init__(_named(instrument, message))
        self.instrument = instrument


class _Aborted(Exception):
    pass


@dataclass(frozen=True)
class GammaSample:
    """Γ over one window: t_s (s from the quench, window centre), gamma (None if untrustworthy),
    sigma, flags."""

    t_s: float
    gamma: float | None
    sigma: float | None
    flags: tuple[str, ...] = ()


@dataclass
class QuenchResult:
    status: str
    n_samples: int
    identities: dict
    protocol: QuenchProtocol
    events: list = field(default_factory=list)
    safe_problems: list = field(default_factory=list)
    """What the shutdown could not do (e.g. a generator whose line died with its output on); empty
    when the bench was left safe."""


class QuenchProcedure:
    def __init__(
        self,
        bench: Bench,
        protocol: QuenchProtocol,
        on_samples: Callable[[list[GammaSample]], None] | None = None,
        on_event: Callable[[str, float, dict], None] | None = None,
        on_progress: Callable[[float, float, str], None] | None = None,
        confirm: Callable[[str], bool] | None = None,
        gamma_tolerance: float = 0.05,
        window_s: float = 0.1,
        steady_windows: int = 5,
        prepare_timeout_s: float = 30.0,
        reach_timeout_s: float = 1.0,
        probe_gamma: float = 0.5,
        max_corrupt_fraction: float = 0.01,
    ):
        self.bench, self.protocol = bench, protocol
        self.on_samples = on_samples or (lambda s: None)
        self.on_event = on_event or (lambda k, t, d: None)
        self.on_progress = on_progress or (lambda t, e, m: None)
        self.confirm = confirm
        if not 0 < gamma_tolerance < 1:
            raise InvalidSetpoint("bench", f"gamma_tolerance={gamma_tolerance}: allowed 0 < tol < 1")
        self.tol, self.window_s, self.steady_windows = gamma_tolerance, window_s, steady_windows
        self.prepare_timeout_s, self.reach_timeout_s = prepare_timeout_s, reach_timeout_s
        self.probe_gamma, self.max_corrupt_fraction = probe_gamma, max_corrupt_fraction
        self._abort = threading.Event()
        self._t_quench: float | None = None
        self._t_planned: float | None = None
        self._held: list[WindowGamma] = []
        self._held_events: list[tuple[str, float, dict]] = []
        self.n_samples = 0
        self.events: list[tuple[str, float, dict]] = []
        self._last_progress = -math.inf

    # -- control ----------------------------------------------------------------------------------
    def abort(self) -> None:
        """Stop the run as soon as possible (thread-safe); run() returns status 'aborted'."""
        self._abort.set()

    def _check(self) -> None:
        if self._abort.is_set():
            raise _Aborted()
        acc = self.bench.accelerometer
        total = acc.frames_ok + acc.frames_corrupt
        if total > 3200 * 0.1 and acc.frames_corrupt > self.max_corrupt_fraction * total:
            raise InstrumentError(
                "accelerometer",
                f"{acc.frames_corrupt} of {total} stream frames corrupt "
                f"(CRC or sync), more than {self.max_corrupt_fraction:.1%}",
            )
        if acc.overflows:
            raise InstrumentError(
                "accelerometer",
                f"sensor FIFO overflowed: {acc.samples_lost_overflow} "
                "samples lost (the host read too slowly)",
            )

    # -- validation -------------------------------------------------------------------------------
    def validate(self) -> None:
        """Refuse a protocol this bench cannot run, before anything is sent."""
        p, cfg = self.protocol, self.bench.config
        if len(p.segments) != 2 or p.quench_index != 1:
            raise InvalidSetpoint(
                "bench",
                "the bench runs a preparation segment then one quench segment "
                f"(got {len(p.segments)} segments, quench_index={p.quench_index})",
            )
        lim = cfg.limits
        nyq = 0.8 * cfg.odr_hz / 2
        for slot, seg in zip((1, 2), p.segments, strict=True):
            name = f"generator {slot}"
            if seg.gamma > cfg.gamma_max:
                raise InvalidSetpoint(name, f"Γ={seg.gamma} refused: above Γ_max={cfg.gamma_max}")
            if seg.gamma <= 0:
                raise InvalidSetpoint(name, f"Γ={seg.gamma} refused: must be > 0")
            if not lim.f_min_hz <= seg.f_hz <= min(lim.f_max_hz, nyq):
                raise InvalidSetpoint(
                    name,
                    f"f={seg.f_hz} Hz refused: allowed {lim.f_min_hz:g}.."
                    f"{min(lim.f_max_hz, nyq):g} Hz (generator limits and 0.4 × the "
                    f"accelerometer's {cfg.odr_hz:g} Hz data rate)",
                )
        if not p.segments[1].duration_s > 0:
            raise InvalidSetpoint("bench", "the quench segment needs a duration > 0 s")

    # -- logging ----------------------------------------------------------------------------------
    def _event(self, kind: str, t_abs: float, detail: dict) -> None:
        if self._t_quench is None:
            self._held_events.append((kind, t_abs, detail))
        else:
            self._emit_event(kind, t_abs - self._t_quench, detail)

    def _emit_event(self, kind: str, t_s: float, detail: dict) -> None:
        self.events.append((kind, t_s, detail))
        self.on_event(kind, t_s, detail)

    def _window(self, w: WindowGamma) -> None:
        if self._t_quench is None:
            self._held.append(w)
        else:
            self._deliver([w], self._t_quench)

    def _deliver(self, ws: list[WindowGamma], t_ref: float) -> None:
        if not ws:
            return
        samples = [
            GammaSample(w.t_mid - t_ref, w.estimate.gamma, w.estimate.sigma, w.estimate.flags) for w in ws
        ]
        self.n_samples += len(samples)
        self.on_samples(samples)

    def _release_held(self, t_ref: float) -> None:
        held, self._held = self._held, []
        self._deliver(held, t_ref)
        events, self._held_events = self._held_events, []
        for kind, t_abs, detail in events:
            self._emit_event(kind, t_abs - t_ref, detail)

    def _progress(self, t_abs: float, message: str, force: bool = False) -> None:
        if force or t_abs - self._last_progress >= 0.25:
            self._last_progress = t_abs
            # before the quench, t_s counts down to the planned quench once prepared; until then it
            # stays at the protocol's start (−prep_s)
            if self._t_quench is not None:
                t_s = t_abs - self._t_quench
            elif self._t_planned is not None:
                t_s = min(t_abs - self._t_planned, 0.0)
            else:
                t_s = self.protocol.t_start
            self.on_progress(t_s, self.protocol.t_end, message)

    def _last_gamma_text(self) -> str:
        for w in reversed(self.monitor.windows):
            e = w.estimate
            if e.gamma is not None:
                off = " (off the setting)" if "f_mismatch" in e.flags else ""
                return f"Γ = {e.gamma:.3f} ± {e.sigma:.3f} at {e.f_hz:.1f} Hz{off}"
        return "Γ = –"

    # -- the run ----------------------------------------------------------------------------------
    def run(self) -> QuenchResult:
        try:
            self.validate()
        except SetpointError as exc:
            raise InvalidSetpoint(exc.instrument, str(exc)) from None
        bench = self.bench
        acc = bench.accelerometer
        bench.set_confirm(self.confirm)
        self.monitor = GammaMonitor(acc, self.window_s, on_window=self._window)
        status = "completed"
        failure = None
        try:
            acc.start_stream()
            self._prepare()
            self._quench()
        except _Aborted:
            status = "aborted"
        except SetpointError as exc:
            failure = InvalidSetpoint(exc.instrument, str(exc))
        except InstrumentError as exc:
            failure = InstrumentFault(exc.instrument, str(exc))
        except QuenchError as exc:
            failure = exc
        except BaseException as exc:  # Ctrl-C, SIGTERM turned into an exception, a bug: still safe
            bench.safe()
            acc.stop_stream()
            try:  # hand over what was held; a failing callback must not mask the original exception
                self._release_held(self._t_quench if self._t_quench is not None else bench.clock.now())
            except Exception:
                pass
            raise exc
        problems = bench.safe()
        acc.stop_stream()
        t_end = bench.clock.now()
        t_ref = self._t_quench if self._t_quench is not None else t_end
        self._release_held(t_ref)
        self._emit_event(
            "safe", t_end - t_ref, {"problems": problems, "status": "failed" if failure else status}
        )
        if failure is not None:
            if problems:
                failure.args = (
                    f"{failure.args[0]}; the bench could not be made fully safe: {'; '.join(problems)}",
                )
            raise failure
        self._progress(t_end, f"{status}: {self.n_samples} samples", force=True)
        return QuenchResult(status, self.n_samples, bench.identities(), self.protocol, self.events, problems)

    def _prepare(self) -> None:
        bench, clock = self.bench, self.bench.clock
        prep, quench = self.protocol.segments
        cal = Calibrator(bench, self.monitor, check=self._check)
        # generator 2: probe at a low Γ, scale to Γ_f (the layer stays on the floor meanwhile)
        self._progress(clock.now(), f"calibrating generator 2 at {quench.f_hz:g} Hz", force=True)
        bench.select(2)
        target = min(self.probe_gamma, quench.gamma)
        probe = cal.tune_amplitude(
            2,
            quench.f_hz,
            target,
            tolerance=0.02 * target,
            vpp_start=0.02 * bench.generator(2).limits.vpp_ceiling,
        )
        # the probe's Γ is scaled up by Γ_f/probe: measure it longer so its error stays small
        probe = Calibrator(bench, self.monitor, measure_s=1.0, check=self._check).measure(
            2, quench.f_hz, probe.vpp
        )
        vpp2 = probe.vpp * quench.gamma / probe.gamma
        lim = bench.generator(2).limits
        if vpp2 > lim.vpp_ceiling:
            raise InvalidSetpoint(
                "generator 2",
                f"Γ_f={quench.gamma} at {quench.f_hz:g} Hz needs {vpp2:.3f} Vpp "
                f"(measured {probe.gamma:.3f} at {probe.vpp:.3g} Vpp), above the "
                f"amplitude ceiling {lim.vpp_ceiling:g} Vpp",
            )
        t_rel = bench.select(1)
        self.monitor.set_frequency(prep.f_hz, t_rel)
        bench.generator(2).set_sine(quench.f_hz, vpp2)
        self._event(
            "calibrated",
            clock.now(),
            {
                "generator": 2,
                "f_hz": quench.f_hz,
                "vpp": vpp2,
                "probe_gamma": probe.gamma,
                "probe_vpp": probe.vpp,
            },
        )
        # generator 1 at Γ₀, closed loop
        self._progress(
            clock.now(), f"tuning generator 1 to Γ₀ = {prep.gamma:g} at {prep.f_hz:g} Hz", force=True
        )
        p1 = cal.tune_amplitude(1, prep.f_hz, prep.gamma, tolerance=0.1 * self.tol, vpp_start=probe.vpp * 0.5)
        self._event(
            "tuned", clock.now(), {"generator": 1, "f_hz": prep.f_hz, "vpp": p1.vpp, "gamma": p1.gamma}
        )
        # steady within tolerance
        deadline = clock.now() + self.prepare_timeout_s
        start = len(self.monitor.windows)
        while True:
            self._check()
            self.monitor.poll()
            recent = [w.estimate for w in self.monitor.windows[start:]][-self.steady_windows :]
            if len(recent) == self.steady_windows and all(
                e.gamma is not None and abs(e.gamma - prep.gamma) <= self.tol and "f_mismatch" not in e.flags
                for e in recent
            ):
                break
            if clock.now() > deadline:
                # the last Γ may read inside the band while other windows fail (lost samples): say so
                n_in = sum(e.gamma is not None and abs(e.gamma - prep.gamma) <= self.tol for e in recent)
                flags = sorted({f for e in recent for f in e.flags})
                raise GammaNotReached(
                    f"accelerometer: Γ did not settle at {prep.gamma} ± {self.tol} within "
                    f"{self.prepare_timeout_s} s with generator 1 ({self._last_gamma_text()}; "
                    f"{n_in} of the last {len(recent)} windows inside, {self.steady_windows} in a row "
                    f"needed; window flags: {', '.join(flags) or 'none'})"
                )
            self._progress(clock.now(), f"preparing: {self._last_gamma_text()}")
        t_prepared = clock.now()
        self._t_planned = t_prepared + prep.duration_s
        self._event("prepared", t_prepared, {"gamma0": prep.gamma, "f0_hz": prep.f_hz})
        while clock.now() < t_prepared + prep.duration_s:
            self._check()
            self.monitor.poll()
            left = t_prepared + prep.duration_s - clock.now()
            self._progress(clock.now(), f"prepared, quench in {left:.1f} s: {self._last_gamma_text()}")

    def _quench(self) -> None:
        bench, clock = self.bench, self.bench.clock
        quench = self.protocol.segments[1]
        t_q = bench.select(2)
        self._t_quench = t_q
        self.monitor.set_frequency(quench.f_hz, t_q)
        self._release_held(t_q)
        self._emit_event(
            "relay_switched", 0.0, {"from": 1, "to": 2, "f_hz": quench.f_hz, "gamma_f": quench.gamma}
        )
        reached = False
        off_target = 0  # successive windows far from Γ_f after it was reached
        t_end = t_q + quench.duration_s
        while self.monitor.last_t < t_end:
            self._check()
            new = self.monitor.poll()
            self._check()  # a damaged stream explains odd windows: report it first
            if reached:
                for w in new:
                    g = w.estimate.gamma
                    off_target = off_target + 1 if g is None or abs(g - quench.gamma) > 2 * self.tol else 0
                    if off_target >= self.steady_windows:
                        raise GammaNotReached(
                            f"accelerometer: Γ left Γ_f = {quench.gamma} at t = {w.t_mid - t_q:.2f} s "
                            f"({self._last_gamma_text()}, set {quench.f_hz:g} Hz; "
                            f"{self.monitor.diagnose()}): "
                            "relay released, generator 2 changed or the shaker failed"
                        )
            else:
                for w in new:
                    if (
                        w.t_start >= t_q
                        and w.estimate.gamma is not None
                        and abs(w.estimate.gamma - quench.gamma) <= self.tol
                        and "f_mismatch" not in w.estimate.flags
                    ):
                        reached = True
                        self._emit_event(
                            "gamma_reached",
                            w.t_mid - t_q,
                            {"gamma": w.estimate.gamma, "sigma": w.estimate.sigma},
                        )
                        break
                if not reached and self.monitor.last_t - t_q > self.reach_timeout_s:
                    raise GammaNotReached(
                        f"accelerometer: Γ did not reach Γ_f = {quench.gamma} ± {self.tol} within "
                        f"{self.reach_timeout_s} s of the quench "
                        f"({self._last_gamma_text()}, set {quench.f_hz:g} Hz; "
                        f"{self.monitor.diagnose()}): did the relay switch, is generator 2 on its setting?"
                    )
            self._progress(clock.now(), self._last_gamma_text())
