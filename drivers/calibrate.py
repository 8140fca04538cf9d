"""Finding the generator setting that gives a target Γ, closed loop on the measured Γ.

    cal = Calibrator(bench, monitor)
    point = cal.tune_amplitude(2, f_hz=78.0, target=3.36, tolerance=0.02)    # CalibrationPoint
    point = cal.tune_frequency(1, vpp=1.0, target=2.0, f_lo=90, f_hi=200)

Each step sets the generator (the selected one: the caller connects it), waits ``settle_s`` for the
shaker's transient (13 ms decay on the default bench) and averages Γ over ``measure_s``. Amplitude
steps scale the setting by target/measured — the shaker is linear in amplitude at a fixed frequency —
but never by more than ``max_step`` at once, never above the amplitude ceiling, and never to a
setting whose predicted Γ exceeds Γ_max. Frequency steps bisect a bracket in which Γ is monotonic.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.errors import InstrumentError, SetpointError
from drivers.monitor import GammaMonitor

NO_DRIVE_FRACTION = 0.02
"""At the amplitude ceiling, a Γ below this fraction of the target (a setting 50× beyond the ceiling)
means the drive does not reach the shaker — relay, output, amplifier — not a weak amplifier."""


@dataclass(frozen=True)
class CalibrationPoint:
    """A measured setting: f (Hz), amplitude (Vpp), Γ ± sigma."""

    f_hz: float
    vpp: float
    gamma: float
    sigma: float


class Calibrator:
    def __init__(
        self,
        bench,
        monitor: GammaMonitor,
        gamma_max: float | None = None,
        settle_s: float = 0.1,
        measure_s: float = 0.3,
        max_steps: int = 10,
        max_step: float = 4.0,
        check: Callable[[], None] | None = None,
    ):
        self.bench, self.monitor = bench, monitor
        self.gamma_max = bench.config.gamma_max if gamma_max is None else gamma_max
        self.settle_s, self.measure_s = settle_s, measure_s
        self.max_steps, self.max_step = max_steps, max_step
        self.check = check or (lambda: None)
        self.points: list[CalibrationPoint] = []

    def wait(self, until: float) -> None:
        """Poll the stream (and the abort check) until the samples reach bench time ``until``."""
        while self.monitor.last_t < until:
            self.check()
            self.monitor.poll()

    def measure(self, slot: int, f_hz: float, vpp: float) -> CalibrationPoint:
        gen = self.bench.generator(slot)
        gen.set_sine(f_hz, vpp)
        t_set = self.bench.clock.now()
        self.monitor.set_frequency(f_hz, t_set)
        if not gen.setpoint[2]:
            gen.output(True)
        t0 = t_set + self.settle_s
        self.wait(t0 + self.measure_s)
        ws = [
            w.estimate
            for w in self.monitor.windows
            if w.t_start >= t0 and w.t_end <= t0 + self.measure_s + 1e-9
        ]
        good = [e for e in ws if e.gamma is not None]
        if not good:
            flags = sorted({f for e in ws for f in e.flags})
            raise InstrumentError(
                "accelerometer",
                f"no trustworthy Γ at generator {slot} {f_hz:g} Hz, {vpp:.4g} Vpp"
                f" (window flags: {flags or 'no complete window'})",
            )
        g = np.array([e.gamma for e in good])
        s = np.array([e.sigma for e in good])
        mean = float(np.mean(g))
        # the spread between windows covers drifts the per-window σ does not
        sigma = float(
            max(np.sqrt(np.sum(s**2)) / len(g), np.std(g, ddof=1) / math.sqrt(len(g)) if len(g) > 1 else 0)
        )
        p = CalibrationPoint(float(f_hz), float(vpp), mean, sigma)
        self.points.append(p)
        return p

    def tune_amplitude(
        self, slot: int, f_hz: float, target: float, tolerance: float, vpp_start: float | None = None
    ) -> CalibrationPoint:
        """The amplitude (Vpp) at f_hz giving Γ = target ± tolerance."""
        lim = self.bench.generator(slot).limits
        if not 0 < target <= self.gamma_max:
            raise SetpointError(
                f"generator {slot}", f"target Γ={target}: allowed 0 < Γ <= Γ_max={self.gamma_max}"
            )
        v = vpp_start if vpp_start is not None else max(lim.vpp_min, 0.05 * lim.vpp_ceiling)
        p = None
        for _ in range(self.max_steps):
            p = self.measure(slot, f_hz, v)
            if abs(p.gamma - target) <= tolerance:
                return p
            if p.gamma <= 3 * p.sigma:
                v_next = v * self.max_step  # nothing measurable yet: grow carefully
            else:
                v_next = v * target / p.gamma
                v_next = min(v_next, v * self.max_step, v * self.gamma_max / p.gamma)
            if v_next > lim.vpp_ceiling:
                if v >= lim.vpp_ceiling and self._no_vibration(p, target):
                    raise InstrumentError(
                        "accelerometer",
                        f"no vibration measured with generator {slot} at {f_hz:g} Hz even at the ceiling "
                        f"{lim.vpp_ceiling:g} Vpp (Γ={p.gamma:.4f} ± {p.sigma:.4f}): is the relay switching, "
                        "the generator's output on and the amplifier powered?",
                    )
                if v >= lim.vpp_ceiling:
                    raise SetpointError(
                        f"generator {slot}",
                        f"Γ={target} at {f_hz:g} Hz needs about "
                        f"{v * target / max(p.gamma, 1e-9):.3g} Vpp, above the ceiling "
                        f"{lim.vpp_ceiling:g} Vpp (reached Γ={p.gamma:.3f})",
                    )
                v_next = lim.vpp_ceiling
            v = max(v_next, lim.vpp_min)
        raise InstrumentError(
            f"generator {slot}",
            f"Γ did not reach {target} ± {tolerance} in {self.max_steps} "
            f"steps (last Γ={p.gamma:.4f} at {p.vpp:.4g} Vpp)",
        )

    @staticmethod
    def _no_vibration(p: CalibrationPoint, target: float) -> bool:
        """Nothing measurable at the ceiling: Γ within 3 σ of zero, or below NO_DRIVE_FRACTION of the
        target. The second test is needed because Γ of pure noise is an amplitude, biased above zero:
        averaged over windows its σ shrinks and noise alone passed 3 σ a few times in a hundred."""
        return p.gamma <= 3 * p.sigma or p.gamma < NO_DRIVE_FRACTION * target

    def tune_frequency(
        self,
        slot: int,
        vpp: float,
        target: float,
        f_lo: float,
        f_hi: float,
        tolerance: float = 0.02,
        probe_fraction: float = 0.25,
    ) -> CalibrationPoint:
        """The frequency in [f_lo, f_hi] (Γ monotonic there) giving Γ = target at amplitude ``vpp``.

        Γ(f) is not known before it is measured, so the search runs at ``probe_fraction`` × vpp
        (Γ scales with amplitude) and only the final setting, predicted to give the target, is
        applied at full amplitude; a bracket whose predicted Γ exceeds Γ_max is refused."""
        name = f"generator {slot}"
        if not 0 < target <= self.gamma_max:
            raise SetpointError(name, f"target Γ={target}: allowed 0 < Γ <= Γ_max={self.gamma_max}")
        if not 0 < probe_fraction <= 1:
            raise SetpointError(name, f"probe_fraction={probe_fraction}: allowed 0 < x <= 1")
        v_probe, t_probe = vpp * probe_fraction, target * probe_fraction
        lo, hi = self.measure(slot, f_lo, v_probe), self.measure(slot, f_hi, v_probe)
        for p in (lo, hi):
            if p.gamma / probe_fraction > self.gamma_max:
                raise SetpointError(
                    name,
                    f"at {vpp:g} Vpp, {p.f_hz:g} Hz would give Γ ≈ {p.gamma / probe_fraction:.3f}, "
                    f"above Γ_max={self.gamma_max}: narrow the bracket",
                )
        if (lo.gamma - t_probe) * (hi.gamma - t_probe) > 0:
            raise SetpointError(
                name,
                f"Γ={target} is not between Γ({f_lo:g} Hz) ≈ {lo.gamma / probe_fraction:.3f} "
                f"and Γ({f_hi:g} Hz) ≈ {hi.gamma / probe_fraction:.3f} at {vpp:g} Vpp",
            )
        for _ in range(self.max_steps * 3):
            # secant on Γ(f), kept inside the bracket
            f = lo.f_hz + (t_probe - lo.gamma) * (hi.f_hz - lo.f_hz) / (hi.gamma - lo.gamma)
            f = min(max(f, min(lo.f_hz, hi.f_hz) + 1e-3), max(lo.f_hz, hi.f_hz) - 1e-3)
            p = self.measure(slot, f, v_probe)
            if (
                abs(p.gamma - t_probe) <= 0.5 * tolerance * probe_fraction
            ):  # margin for the noise x 1/fraction
                return self.measure(slot, f, vpp)
            if (p.gamma - t_probe) * (lo.gamma - t_probe) > 0:
                lo = p
            else:
                hi = p
        raise InstrumentError(name, f"no frequency in [{f_lo:g}, {f_hi:g}] Hz gave Γ={target}")
