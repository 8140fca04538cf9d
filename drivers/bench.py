"""The bench as one object: two generators, the relay that selects one, the accelerometer.

    bench = open_bench("sim")                         # or open_bench("real", BenchConfig(...))
    bench.identities()                                # JSON-able: instruments, ports, connection state
    bench.select(2)                                   # generator 2 drives the speaker (relay energised)
    bench.safe()                                      # outputs off, relay released; never raises
    bench.close()

Configurations (``BenchConfig.generators``):

    ``manual``   two operator-set generators (the study's Pasco units) and the USB relay
    ``scpi``     two SCPI generators and the relay
    ``scpi2ch``  one two-channel SCPI generator, channel n as generator n, and the relay
    ``direct``   one SCPI generator channel drives the speaker, no relay: selecting generator n
                 re-programs that channel to generator n's setpoint (the quench is a setpoint change)

With ``open_bench("sim")`` every port is a simulated one on a fresh :class:`SimBench` running on a
:class:`SimClock` of ``config.speed``; ``config.faults`` adds URL query options per instrument
("relay", "accelerometer", "generator 1", "generator 2"), e.g. ``{"accelerometer": "drop_after=3"}``.
Manual generators on the simulated bench are turned by a simulated operator.

The camera above the box (``BenchConfig.camera``: an index, a device path, a stream URL, or "none";
None means the simulated camera on the simulated bench and no camera on the real one) is
``bench.camera`` (a :class:`drivers.camera.Camera`, or None), read by whoever records and analyses the
run; it is never needed for the quench, and a camera that fails mid-run leaves the bench running.
On the simulated bench it renders the 30 × 30 crystal at rest, or replays a twin run's frame file
(``camera_replay``); ``faults["camera"]`` = "drop_after=S&back_after=S" unplugs it for a while.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.adxl345 import Adxl345
from drivers.errors import InstrumentError, SetpointError
from drivers.funcgen import GeneratorLimits, ManualGenerator, ScpiInstrument
from drivers.relay import UsbRelay
from drivers.sim import bench as simbench
from drivers.sim.clock import SimClock, WallClock
from drivers.sim.shaker import ShakerParams

GENERATOR_KINDS = ("manual", "scpi", "scpi2ch", "direct")
_COUNTER = itertools.count(1)


@dataclass
class BenchConfig:
    """How the bench is wired and where its instruments are. Ports: device paths or pyserial URLs;
    on the simulated bench they are generated. Amplitudes in Vpp, frequencies in Hz, Γ dimensionless."""

    generators: str = "manual"
    scpi_dialect: str = "keysight"
    relay_url: str | None = None
    relay_readback: bool = False
    generator_urls: tuple[str | None, str | None] = (None, None)
    accelerometer_url: str | None = None
    odr_hz: float = 3200.0
    range_g: int = 8
    limits: GeneratorLimits = field(default_factory=GeneratorLimits)
    gamma_max: float = 6.0
    timeout_s: float = 0.5
    camera: str | int | None = None
    camera_width: int | None = None
    camera_height: int | None = None
    camera_fps: float = 30.0
    camera_exposure: float | None = None
    camera_height_m: float = 0.5
    """The camera's optical centre above the box's floor, m (for the video analysis's parallax)."""
    camera_light_azimuth_deg: float | None = None
    """Where the light over the box comes from, deg in box coordinates (from +x towards +y), for the
    video analysis's shadow test of cubes above the layer; None: no shadow test. The simulated bench
    uses its camera's own light whatever this says."""
    video_rate_hz: float = 1.0
    """Frames per second of real time the run manager records and analyses during a bench run (0: none;
    server/video_feed.py)."""
    # simulated bench only
    camera_replay: str | None = None
    speed: float = 1.0
    faults: dict[str, str] = field(default_factory=dict)
    shaker: ShakerParams | None = None
    notify: Callable[[str], None] | None = None

    def __post_init__(self) -> None:
        if self.generators not in GENERATOR_KINDS:
            raise SetpointError("bench", f"generators={self.generators!r}: allowed {GENERATOR_KINDS}")
        if self.scpi_dialect not in ("keysight", "rigol"):
            raise SetpointError("bench", f"scpi_dialect={self.scpi_dialect!r}: allowed keysight, rigol")
        if not 0 < self.gamma_max <= 10:
            raise SetpointError("bench", f"gamma_max={self.gamma_max}: allowed 0 < Γ_max <= 10")
        unknown = set(self.faults) - {"relay", "accelerometer", "generator 1", "generator 2", "camera"}
        if unknown:
            raise SetpointError(
                "bench",
                f"faults for unknown instruments {sorted(unknown)}: allowed relay, "
                "accelerometer, generator 1, generator 2, camera",
            )
        if self.camera is not None and self.camera != "none":
            from drivers.camera import parse_source

            parse_source(self.camera)
        if not 0 < self.camera_fps <= 1000:
            raise SetpointError("bench", f"camera_fps={self.camera_fps}: allowed 0 < fps <= 1000")
        if not 0 <= self.video_rate_hz <= 1000:
            raise SetpointError("bench", f"video_rate_hz={self.video_rate_hz}: allowed 0..1000 (0: no video)")
        if not 0.05 <= self.camera_height_m <= 10:
            raise SetpointError("bench", f"camera_height_m={self.camera_height_m}: allowed 0.05..10 m")
        az = self.camera_light_azimuth_deg
        if az is not None and not (isinstance(az, (int, float)) and -360 <= az <= 360):
            raise SetpointError("bench", f"camera_light_azimuth_deg={az!r}: allowed -360..360 deg, or none")


class _SetpointSelector:
    """'direct' wiring: one channel plays generator 1 or 2 by taking their setpoints."""

    def __init__(self, channel):
        self.channel = channel
        self.selected = 1


class VirtualGenerator:
    """Generator n of a 'direct' bench: its setpoint lives here and reaches the one channel when
    selected."""

    def __init__(self, name: str, selector: _SetpointSelector, slot: int):
        self.name, self.selector, self.slot = name, selector, slot
        self.limits = selector.channel.limits
        self.setpoint = (None, None, False)

    def identity(self) -> dict:
        d = self.selector.channel.identity()
        f, v, on = self.setpoint
        d.update(
            {
                "interface": d["interface"] + ", setpoint-switched",
                "selected": self.selector.selected == self.slot,
                "setpoint": {"f_hz": f, "vpp": v, "output": on},
            }
        )
        return d

    def set_sine(self, f_hz: float, vpp: float) -> None:
        self.limits.check(self.name, f_hz, vpp)
        self.setpoint = (float(f_hz), float(vpp), self.setpoint[2])
        if self.selector.selected == self.slot:
            self.selector.channel.set_sine(f_hz, vpp)

    def output(self, on: bool) -> None:
        self.setpoint = (self.setpoint[0], self.setpoint[1], bool(on))
        if self.selector.selected == self.slot:
            self.selector.channel.output(on)

    def apply(self) -> None:
        f, v, on = self.setpoint
        ch = self.selector.channel
        if f is not None:
            ch.set_sine(f, v)
        if on != ch.setpoint[2]:
            ch.output(on)

    def safe(self) -> None:
        self.setpoint = (self.setpoint[0], self.setpoint[1], False)
        self.selector.channel.safe()

    def close(self) -> None:
        pass


class Bench:
    def __init__(
        self,
        config: BenchConfig,
        clock: WallClock,
        generators,
        relay,
        accelerometer,
        sim: simbench.SimBench | None = None,
        selector: _SetpointSelector | None = None,
        closers=(),
        camera=None,
    ):
        self.config, self.clock = config, clock
        self.generators = {1: generators[0], 2: generators[1]}
        self.relay, self.accelerometer, self.sim = relay, accelerometer, sim
        self.camera = camera
        self._selector = selector
        self._closers = list(closers)
        self._lock = threading.RLock()
        self.selected = 1
        self.closed = False

    @property
    def kind(self) -> str:
        return "sim" if self.sim is not None else "real"

    def generator(self, slot: int):
        if slot not in (1, 2):
            raise SetpointError("bench", f"generator {slot}: the bench has generators 1 and 2")
        return self.generators[slot]

    def select(self, slot: int) -> float:
        """Connect generator ``slot`` to the speaker; returns the bench time the command was sent."""
        self.generator(slot)
        with self._lock:
            t = self.clock.now()
            if self.relay is not None:
                self.relay.set(slot == 2)
            else:
                self._selector.selected = slot
                self.generators[slot].apply()
            self.selected = slot
            return t

    def set_confirm(self, confirm: Callable[[str], bool] | None) -> None:
        """The operator's confirmation for manual generators (None on the simulated bench: the
        simulated operator confirms)."""
        for g in self.generators.values():
            if isinstance(g, ManualGenerator):
                g._confirm = confirm if confirm is not None else (g._confirm if self.sim is None else _yes)

    def identities(self) -> dict:
        out = {"bench": self.kind, "generators": self.config.generators, "closed": self.closed}
        for key, inst in (
            ("generator 1", self.generators[1]),
            ("generator 2", self.generators[2]),
            ("relay", self.relay),
            ("accelerometer", self.accelerometer),
            ("camera", self.camera),
        ):
            if inst is None:
                out[key] = None
                continue
            try:
                out[key] = inst.identity()
            except Exception as exc:  # identities must describe a broken bench too
                out[key] = {"connected": False, "error": str(exc)}
        if self.sim is not None:
            out["sim"] = {"name": self.sim.name, "speed": self.clock.speed, "safe": self.sim.is_safe()}
        return out

    def safe(self) -> list[str]:
        """Outputs off, relay released. Never raises; returns what could not be done (empty: safe)."""
        problems = []
        with self._lock:
            for slot, g in self.generators.items():
                try:
                    g.safe()
                except Exception as exc:
                    problems.append(
                        str(exc) if str(exc).startswith("generator") else f"generator {slot}: {exc}"
                    )
            if self.relay is not None:
                try:
                    self.relay.release()
                    self.selected = 1
                except Exception as exc:
                    problems.append(str(exc))
        return problems

    def close(self) -> None:
        if self.closed:
            return
        self.safe()
        for c in [self.accelerometer, self.relay, self.camera, *self._closers]:
            if c is not None:
                try:
                    c.close()
                except Exception:
                    pass
        if self.sim is not None:
            simbench.unregister(self.sim.name)
        self.closed = True

    def __enter__(self) -> Bench:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _yes(message: str) -> bool:
    return True


def open_bench(kind: str = "sim", config: BenchConfig | None = None) -> Bench:
    """Open every instrument of the bench and bring the accelerometer up (raises InstrumentError)."""
    if kind not in ("sim", "real"):
        raise SetpointError("bench", f"bench={kind!r}: allowed 'sim' or 'real'")
    cfg = config or BenchConfig()
    sim = None
    if kind == "sim":
        clock = SimClock(cfg.speed)
        sim = simbench.SimBench(
            f"bench-{next(_COUNTER)}",
            clock=clock,
            shaker_params=cfg.shaker,
            wiring="direct" if cfg.generators == "direct" else "relay",
        )
        simbench.register(sim)

        def url(scheme: str, key: str, extra: str = "") -> str:
            q = "&".join(x for x in (extra, cfg.faults.get(key, "")) if x)
            return f"{scheme}://{sim.name}" + (f"?{q}" if q else "")

        relay_url = url("simrelay", "relay", "readback=1" if cfg.relay_readback else "")
        accel_url = url("simadxl", "accelerometer")
        d = f"dialect={cfg.scpi_dialect}"
        if cfg.generators == "scpi":
            gen_urls = (
                url("simscpi", "generator 1", f"{d}&slot=1"),
                url("simscpi", "generator 2", f"{d}&slot=2"),
            )
        elif cfg.generators in ("scpi2ch", "direct"):
            both = {**cfg.faults}
            q = "&".join(x for x in (f"{d}&slot=1&channels=2", both.get("generator 1", "")) if x)
            gen_urls = (f"simscpi://{sim.name}?{q}", None)
        else:
            gen_urls = (None, None)
    else:
        clock = WallClock()
        relay_url, accel_url, gen_urls = cfg.relay_url, cfg.accelerometer_url, cfg.generator_urls
        missing = [n for n, u in (("accelerometer_url", accel_url),) if not u]
        if cfg.generators != "direct" and not relay_url:
            missing.append("relay_url")
        if cfg.generators in ("scpi", "scpi2ch", "direct") and not gen_urls[0]:
            missing.append("generator_urls[0]")
        if cfg.generators == "scpi" and not gen_urls[1]:
            missing.append("generator_urls[1]")
        if missing:
            if sim is not None:
                simbench.unregister(sim.name)
            raise SetpointError("bench", f"the real bench needs {', '.join(missing)} in BenchConfig")

    opened = []
    try:
        selector = None
        closers = []
        if cfg.generators == "manual":
            ops = [None, None]
            if sim is not None:
                ops = [lambda f, v, on, s=s: sim.set_generator(s, f_hz=f, vpp=v, on=on) for s in (1, 2)]
            gens = [
                ManualGenerator(
                    f"generator {s}",
                    _yes if sim is not None else None,
                    notify=cfg.notify,
                    operator=ops[s - 1],
                    limits=cfg.limits,
                    model=("Pasco PI-9587C", "Pasco PI-8127")[s - 1],
                )
                for s in (1, 2)
            ]
        elif cfg.generators == "scpi":
            insts = [
                ScpiInstrument(
                    gen_urls[i], cfg.scpi_dialect, name=f"generator {i + 1}", timeout_s=cfg.timeout_s
                )
                for i in (0, 1)
            ]
            opened += insts
            gens = [insts[i].channel(1, name=f"generator {i + 1}", limits=cfg.limits) for i in (0, 1)]
            closers += insts
        else:
            inst = ScpiInstrument(gen_urls[0], cfg.scpi_dialect, name="generator", timeout_s=cfg.timeout_s)
            opened.append(inst)
            closers.append(inst)
            if cfg.generators == "scpi2ch":
                gens = [inst.channel(n, name=f"generator {n}", limits=cfg.limits) for n in (1, 2)]
            else:
                selector = _SetpointSelector(inst.channel(1, name="generator", limits=cfg.limits))
                gens = [VirtualGenerator(f"generator {n}", selector, n) for n in (1, 2)]
        relay = None
        if cfg.generators != "direct":
            relay = UsbRelay(relay_url, readback=cfg.relay_readback, timeout_s=cfg.timeout_s)
            opened.append(relay)
        accel = Adxl345(accel_url, clock=clock, timeout_s=cfg.timeout_s)
        opened.append(accel)
        accel.bring_up(cfg.odr_hz, cfg.range_g)
        camera = _open_camera(cfg, clock, sim is not None)
        opened.append(camera)
        bench = Bench(cfg, clock, gens, relay, accel, sim=sim, selector=selector, closers=closers,
                      camera=camera)
        bench.safe()
        return bench
    except InstrumentError:
        for o in opened:
            try:
                if o is not None:
                    o.close()
            except Exception:
                pass
        if sim is not None:
            simbench.unregister(sim.name)
        raise


def _open_camera(cfg: BenchConfig, clock, simulated: bool):
    """The bench's camera (see the module docstring), or None."""
    source = cfg.camera
    if source == "none" or (source is None and not simulated):
        return None
    from drivers.camera import Camera

    if source is None or source == "sim":
        if not simulated:
            raise SetpointError("bench", "camera='sim' needs the simulated bench")
        from drivers import sim_camera

        fault = dict(kv.split("=", 1) for kv in cfg.faults.get("camera", "").split("&") if "=" in kv)
        bad = set(fault) - {"drop_after", "back_after"}
        if bad:
            raise SetpointError("bench", f"camera faults {sorted(bad)}: allowed drop_after, back_after")
        if cfg.camera_replay:
            from twin.frames import read_frames

            poses = sim_camera.FramePoses(read_frames(cfg.camera_replay))
        else:
            poses = sim_camera.StaticPoses()
        view = sim_camera.CameraView(box=poses.box, side=poses.side, width=cfg.camera_width or 1280,
                                     height=cfg.camera_height or 1024, height_m=cfg.camera_height_m)
        cap = sim_camera.SimCapture(view, poses, clock, fps=cfg.camera_fps,
                                    drop_after=float(fault["drop_after"]) if "drop_after" in fault else None,
                                    back_after=float(fault["back_after"]) if "back_after" in fault else None)
        return Camera("sim", clock, fps=cfg.camera_fps, capture=cap)
    return Camera(source, clock, width=cfg.camera_width, height=cfg.camera_height, fps=cfg.camera_fps,
                  exposure=cfg.camera_exposure)
