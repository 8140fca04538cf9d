"""Accuracy presets of the twin: how stiff the contacts, how long the time step, which shape model.

    from twin.presets import PRESETS, apply_preset
    applied = apply_preset("draft", Scene(lattice=(16, 16)))
    sim = Simulation(applied.scene, protocol, **applied.simulation_kwargs)

Three knobs set the cost of a run (docs/speed_accuracy.md shows what each buys):

- ``k_scale``: the contact stiffness k_n as a multiple of the scene's materials. The dashpots follow:
  twin.scene.Materials derives γ_n from the restitution and k_n, so the restitution is kept. A softer
  contact allows a longer stable step (dt_bound ∝ 1/√k_n) at the price of longer, deeper contacts.
- ``dt_fraction``: the step as a fraction of the engine's stability bound for those materials
  (twin.stability); ``None`` is the engine's recommended step (0.8 of the bound, rounded down).
- ``model``: the shape model, or ``None`` to keep the scene's.

Each preset carries the errors measured for it on the single-cube reference scenes
(twin.accuracy_scenes: drop, incline, vibrated plate) against the converged reference run
(``REFERENCE``), and its cost; ``stated_errors`` are those measurements × 1.25 rounded up to
1, 1.5, 2, 3 or 5 × 10ⁿ (floors: 10⁻³ for the dimensionless ones, 10⁻⁶ m/s for the creep, 10⁻⁴ for
the sliding acceleration, which all presets get exactly), which tests/test_presets_errors.py
re-measures. The hop-height errors (``hop_mean``, ``hop_ks``) are sampling-limited: the cube's
hopping at Γ = 3.5 is chaotic, every change of dt or of the integrator gives another orbit, and ~60
hops from two starts do not resolve the presets (a change of the integrator's details alone moves the
reference preset's hop error between 0.05 and 0.57), so their stated errors bound the scatter, not a
bias, and take the largest measured on several versions of the integrator. The figures
come from ``.venv/bin/python benchmarks/speed_accuracy.py presets`` (benchmarks/results/presets.json).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from twin.scene import Materials, Scene
from twin.shapes import check_model
from twin.stability import step_bound


@dataclass(frozen=True)
class Settings:
    """The numerical and modelling knobs of one run (see the module docstring)."""

    k_scale: float = 1.0
    dt_fraction: float | None = None
    model: str | None = None
    force_dt: bool = False
    """Run a dt beyond the stability bound anyway (stability studies only)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.k_scale, (int, float)) and 1e-3 <= self.k_scale <= 1e3):
            raise ValueError(f"k_scale={self.k_scale!r}: allowed 0.001..1000 (multiple of k_n)")
        if self.dt_fraction is not None and not (isinstance(self.dt_fraction, (int, float))
                                                 and 0 < self.dt_fraction <= 100):
            raise ValueError(f"dt_fraction={self.dt_fraction!r}: allowed None (recommended step) or "
                             "0 < dt/dt_bound ≤ 100")
        if self.model is not None:
            check_model(self.model)

    def materials(self, base: Materials) -> Materials:
        """``base`` with k_n scaled; the dashpots are re-derived from the restitutions by Materials."""
        return replace(base, k_n=base.k_n * self.k_scale) if self.k_scale != 1.0 else base

    def scene(self, base: Scene) -> Scene:
        """``base`` with these materials and shape model."""
        return replace(base, materials=self.materials(base.materials), model=self.model or base.model)

    def dt_for(self, materials: Materials) -> float:
        """Time step for already-scaled materials, s."""
        b = step_bound(materials)
        return b.dt_recommended if self.dt_fraction is None else self.dt_fraction * b.dt_bound

    def to_dict(self) -> dict:
        return {"k_scale": self.k_scale, "dt_fraction": self.dt_fraction, "model": self.model}


@dataclass(frozen=True)
class Preset:
    """A named accuracy level: its settings, what it is for, and what it was measured to cost."""

    name: str
    settings: Settings
    purpose: str
    stated_errors: dict[str, float] = field(default_factory=dict)
    """Observable → error bound on the reference scenes (measured, rounded up; units as in
    twin.accuracy_scenes.OBSERVABLES)."""
    speedup: float = 1.0
    """Simulated time per wall second relative to ``standard``: the ratio of the time steps, since one
    step costs the same for every preset (benchmarks/results/presets_cost.json: equal cube-steps/s
    within the shared machine's noise)."""

    def to_dict(self) -> dict:
        return {"name": self.name, "settings": self.settings.to_dict(), "purpose": self.purpose,
                "stated_errors": dict(self.stated_errors), "speedup": self.speedup}


REFERENCE = Settings(k_scale=1.0, dt_fraction=0.1)
"""The converged run every error is measured against: the default materials at 1/10 of the bound."""

PRESETS: dict[str, Preset] = {
    "draft": Preset(
        "draft", Settings(k_scale=0.25, dt_fraction=0.8),
        "quick looks and long sweeps: contacts 4× softer, so twice the step; restitution, take-off and "
        "sliding stay close, contact times and overlaps double",
        stated_errors={"restitution": 0.01, "contact_time": 1.5, "peak_overlap": 1.5, "creep": 1e-6,
                       "slide_accel": 1e-4, "takeoff_phase": 0.02, "hop_mean": 1.0, "hop_ks": 0.5},
        speedup=2.0),
    "standard": Preset(
        "standard", Settings(),
        "the engine's defaults (default k_n, 0.8 of the stability bound): production runs",
        stated_errors={"restitution": 0.005, "contact_time": 0.02, "peak_overlap": 0.015, "creep": 1e-6,
                       "slide_accel": 1e-4, "takeoff_phase": 0.03, "hop_mean": 0.5, "hop_ks": 0.3},
        speedup=1.0),
    "reference": Preset(
        "reference", Settings(k_scale=1.0, dt_fraction=0.2),
        "checks of the others and contact-resolved observables: the default materials at 1/5 of the "
        "bound",
        stated_errors={"restitution": 0.001, "contact_time": 0.002, "peak_overlap": 0.002, "creep": 1e-6,
                       "slide_accel": 1e-4, "takeoff_phase": 0.0015, "hop_mean": 1.0, "hop_ks": 0.5},
        speedup=0.25),
}
"""Name → Preset, cheapest first."""


@dataclass(frozen=True)
class Applied:
    """A preset applied to a scene: the scene to run and the Simulation keyword arguments."""

    preset: str
    scene: Scene
    dt: float

    @property
    def simulation_kwargs(self) -> dict:
        return {"dt": self.dt}

    def describe(self) -> str:
        m = self.scene.materials
        return (f"preset {self.preset}: k_n = {m.k_n:.4g} N/m, dt = {self.dt:.3g} s, "
                f"model {self.scene.model}")


def get(name: str) -> Preset:
    """The preset called ``name``; a clear error naming the allowed ones."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"preset={name!r}: allowed {', '.join(PRESETS)}") from None


def apply_preset(name: str, scene: Scene) -> Applied:
    """``scene`` set up for preset ``name``: scaled materials, shape model and the step to run."""
    if not isinstance(scene, Scene):
        raise TypeError(f"scene: need a twin.scene.Scene, got {type(scene).__name__}")
    s = get(name).settings
    out = s.scene(scene)
    return Applied(name, out, s.dt_for(out.materials))


@dataclass(frozen=True)
class RunPreset:
    """A whole twin run by name (the new-quench page's choices, ``shakelab twin --preset NAME``): the
    quench, the lattice and the accuracy preset, beside what it was measured to do. The new-quench
    page carries the same values (web/quench.html, tests/test_web_newcomer.py holds them equal)."""

    name: str
    gamma_f: float
    lattice: int
    duration: float
    """Simulated time after the quench, s."""
    preset: str
    purpose: str
    measured: str
    """What the run did on the development machine (τ_m, wall time), and the command that shows it."""

    def fields(self) -> dict:
        """The run's fields under the REST and command-line names (a twin started at Γ_f, 60 Hz)."""
        return {"gamma_f": self.gamma_f, "lattice": self.lattice, "duration": self.duration,
                "prep_s": 0.0, "f_hz": 60.0}


RUN_PRESETS: dict[str, RunPreset] = {
    "demo": RunPreset(
        "demo", gamma_f=6.0, lattice=6, duration=30.0, preset="draft",
        purpose="a first look: a small layer that melts within a minute or two of wall time, so that "
                "τ_m, the JMAK fit and the melting-time page have something to show",
        measured="seeds 0-3 melt at τ_m = 11.0, 4.0, 12.6 and 11.5 s, confirmed 18-24 s of wall time "
                 "after the start on the shared 2-core development machine (real-time factor 0.4-0.7; the "
                 "whole 30 s run about a minute); 4 × 4 and 5 × 5 at Γ_f 4.2-5 and 8 × 8 at 4.5 did not "
                 "melt in 15-20 s (each run through server.twin_worker.run_twin, one thread, stopped once "
                 "τ_m was confirmed)"),
}
"""Name → RunPreset."""


__all__ = ["PRESETS", "REFERENCE", "RUN_PRESETS", "Applied", "Preset", "RunPreset", "Settings",
           "apply_preset", "get"]
