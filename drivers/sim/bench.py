"""The simulated bench: generators → relay → shaker → plate, shared by all simulated instruments.

One :class:`SimBench` holds the state every simulated instrument reads or writes: the two generator
outputs, the relay's coil and contact timeline (operate time, bounce), the :class:`Shaker` that
turns the connected drive into plate motion, and the clock. Simulated ports find their bench by
name: the host part of their URL (``simrelay://bench-1``) is a name registered with
:func:`register`.

Relay wiring (hardware.md): COM → amplifier input; NC (coil released) = generator 1, NO (coil
energised) = generator 2. In ``direct`` wiring there is no relay and generator slot 1 drives the
amplifier (a two-channel generator whose channel 1 is re-programmed at the quench).
"""

from __future__ import annotations

import bisect
import math
import threading
from dataclasses import dataclass, field

import numpy as np

from drivers.sim.clock import SimClock, WallClock
from drivers.sim.shaker import Shaker, ShakerParams

_BENCHES: dict[str, SimBench] = {}
_REGISTRY_LOCK = threading.Lock()


def register(bench: SimBench) -> None:
    with _REGISTRY_LOCK:
        _BENCHES[bench.name] = bench


def unregister(name: str) -> None:
    with _REGISTRY_LOCK:
        _BENCHES.pop(name, None)


def lookup(name: str) -> SimBench:
    with _REGISTRY_LOCK:
        bench = _BENCHES.get(name)
        known = sorted(_BENCHES)
    if bench is None:
        raise LookupError(f"no simulated bench named {name!r} (registered: {known or 'none'})")
    return bench


@dataclass
class SimGeneratorOutput:
    """One generator's output: sine at ``f_hz`` (Hz), ``vpp`` (V peak-to-peak), on or off; its phase
    runs continuously through frequency changes (a DDS generator)."""

    f_hz: float = 1000.0
    vpp: float = 0.1
    on: bool = False
    t_ref: float = 0.0
    phase_ref: float = 0.0

    def phase(self, t: float) -> float:
        return math.fmod(self.phase_ref + 2.0 * math.pi * self.f_hz * (t - self.t_ref), 2.0 * math.pi)


@dataclass(frozen=True)
class RelayParams:
    """Songle SRD-style relay: operate (make) time, contact bounce duration, break time (s)."""

    operate_s: float = 8e-3
    break_s: float = 3e-3
    bounce_s: float = 2e-3
    seed: int = 0


@dataclass(frozen=True)
class SensorParams:
    """ADXL345 physics: noise densities (g/√Hz, datasheet typical), cross-axis coupling of the plate's
    vertical acceleration into x and y, and the random seed of the noise."""

    noise_xy_g_rthz: float = 290e-6
    noise_z_g_rthz: float = 430e-6
    cross_axis: tuple[float, float] = (0.01, 0.006)
    seed: int = 1


@dataclass
class SimBench:
    name: str
    clock: WallClock = field(default_factory=SimClock)
    shaker_params: ShakerParams | None = None
    relay_params: RelayParams = field(default_factory=RelayParams)
    sensor_params: SensorParams = field(default_factory=SensorParams)
    wiring: str = "relay"  # "relay" or "direct"

    def __post_init__(self) -> None:
        if self.wiring not in ("relay", "direct"):
            raise ValueError(f"wiring={self.wiring!r}: must be 'relay' or 'direct'")
        self.lock = threading.RLock()
        self.shaker = Shaker(self.shaker_params)
        self.generators = {1: SimGeneratorOutput(), 2: SimGeneratorOutput()}
        self.coil = False
        self._contact_t: list[float] = [-math.inf]
        self._contact: list[str | None] = ["NC"]
        self._rng_relay = np.random.default_rng(self.relay_params.seed)
        self.rng_sensor = np.random.default_rng(self.sensor_params.seed)
        self.relay_log: list[tuple[float, bool]] = []

    # -- generators -------------------------------------------------------------------------------
    def set_generator(
        self, slot: int, f_hz: float | None = None, vpp: float | None = None, on: bool | None = None
    ) -> None:
        """Change generator ``slot`` now (simulated time)."""
        with self.lock:
            t = self.clock.now()
            g = self.generators[slot]
            if f_hz is not None and f_hz != g.f_hz:
                g.phase_ref, g.t_ref, g.f_hz = g.phase(t), t, float(f_hz)
            if vpp is not None:
                g.vpp = float(vpp)
            if on is not None:
                g.on = bool(on)
            self._rebuild(t)

    # -- relay ------------------------------------------------------------------------------------
    def relay_command(self, energise: bool) -> None:
        """The coil is driven (True) or released (False) now; contacts follow after the operate time."""
        with self.lock:
            t = self.clock.now()
            self.relay_log.append((t, bool(energise)))
            if bool(energise) == self.coil:
                return
            self.coil = bool(energise)
            target = "NO" if energise else "NC"
            i = bisect.bisect_right(self._contact_t, t)
            del self._contact_t[i:]
            del self._contact[i:]
            rp = self.relay_params
            events = [(t + rp.break_s, None), (t + rp.operate_s, target)]
            # bounce: the moving contact reopens a few times for 0.1–0.5 ms within bounce_s
            tb = t + rp.operate_s
            while rp.bounce_s > 0:
                tb += self._rng_relay.uniform(0.2e-3, 0.6e-3)
                if tb >= t + rp.operate_s + rp.bounce_s:
                    break
                events.append((tb, None))
                tb += self._rng_relay.uniform(0.1e-3, 0.5e-3)
                events.append((tb, target))
            for te, c in events:
                self._contact_t.append(te)
                self._contact.append(c)
            self._rebuild(t)

    def contact_at(self, t: float) -> str | None:
        """Which relay contact COM touches at time t: 'NC', 'NO' or None (open, between contacts)."""
        with self.lock:
            i = bisect.bisect_right(self._contact_t, t) - 1
            return self._contact[i]

    def connected_slot(self, t: float | None = None) -> int | None:
        """The generator slot driving the speaker at time t (default now), None while contacts open."""
        t = self.clock.now() if t is None else t
        if self.wiring == "direct":
            return 1
        c = self.contact_at(t)
        return None if c is None else (1 if c == "NC" else 2)

    def is_safe(self) -> bool:
        """Outputs off and relay released: nothing drives the speaker."""
        with self.lock:
            return not self.coil and not any(g.on for g in self.generators.values())

    def speaker_driven(self) -> bool:
        """Whether a generator with its output on is connected to the speaker now."""
        with self.lock:
            slot = self.connected_slot()
            return slot is not None and self.generators[slot].on

    # -- plate ------------------------------------------------------------------------------------
    def _drive_at(self, t: float) -> tuple[float, float, float]:
        slot = self.connected_slot(t)
        if slot is None:
            return 0.0, 1.0, 0.0
        g = self.generators[slot]
        if not g.on:
            return 0.0, g.f_hz, 0.0
        return 0.5 * g.vpp, g.f_hz, g.phase(t)

    def _rebuild(self, t: float) -> None:
        # the drive changed at t: re-solve the plate from t, through the relay events still to come
        times = [t] + [te for te in self._contact_t if te > t]
        for te in times:
            self.shaker.set_drive(te, *self._drive_at(te))

    def plate_acceleration(self, t: np.ndarray) -> np.ndarray:
        """Vertical plate acceleration (m/s²) at simulated times t (s)."""
        with self.lock:
            return self.shaker.state(t)[2]
