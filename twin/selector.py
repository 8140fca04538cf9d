"""Model no more than a scene needs: from the observables a request needs and their tolerances, the
cheapest preset and lattice that meet them, and why.

    from twin.selector import SceneRequest, choose
    pick = choose(SceneRequest(needs={"restitution": 0.01, "takeoff_phase": 0.02}))
    pick.preset, pick.lattice, pick.plate_only, pick.reason

Needs are tolerances on the errors of twin.accuracy_scenes.OBSERVABLES (each in that table's measure:
absolute, relative or KS distance), plus:

- plate observables (``gamma``, ``plate_accel``): answered by the plate-only scene (twin.plate_only), no
  particle engine at all, whatever the tolerance;
- layer observables (``phi_s``, ``tau_m``, ``n_c``, ``g_r``, ``rattle``): they get at least
  ``standard`` — the default model — and the reason says so. Their per-preset errors are measured
  on 10 × 10 layers over seeds (benchmarks/layer_accuracy.py), not among the presets' stated errors
  (scenes 1–3): at Γ_f = 8 ``draft`` melts 37 % too early (τ_m outside the sampling error) and
  ``standard`` is within the sampling error of ``reference`` (docs/speed_accuracy.md, scene 5). The
  lattice is the smallest one of the finite-size table (``FINITE_SIZE``) whose τ_m and Φ_s agree with
  the 30 × 30 lattice's within the tolerance; without such data the requested lattice is kept.

Presets are tried cheapest first (twin.presets.PRESETS order); the reason names the binding need.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from twin.accuracy_scenes import OBSERVABLES
from twin.presets import PRESETS

PLATE_OBSERVABLES = ("gamma", "plate_accel")
LAYER_OBSERVABLES = ("phi_s", "tau_m", "n_c", "g_r", "rattle")

FINITE_SIZE: dict[int, dict[str, float]] = {
    10: {"phi_s_rel_err": 0.0049, "tau_m_rel_err": 0.43},
    16: {"phi_s_rel_err": 0.0026, "tau_m_rel_err": 0.20},
    20: {"phi_s_rel_err": 0.0039, "tau_m_rel_err": 0.22},
    30: {"phi_s_rel_err": 0.0, "tau_m_rel_err": 0.0},
}
"""Lattice side N → relative difference of an observable from the 30 × 30 lattice (the bench's).
Measured by benchmarks/finite_size.py, standard preset:

- Φ_s (0.2 s running mean) 1 s after a quench to Γ = 4.25, 2 seeds per lattice: 0.9915, 0.9938,
  0.9925, 0.9964 for N = 10, 16, 20, 30; the seeds of one lattice differ by up to 0.003, so these
  differences are at the seed scatter.
- τ_m (MeltingDetector, hold 0.5 s) after a quench to Γ_f = 8, where the default materials melt
  (they do not at 4.25), 3 seeds per lattice: 2.10 ± 0.12, 2.93 ± 0.38, 2.87 ± 0.47,
  3.69 ± 0.02 s for N = 10, 16, 20, 30 (mean ± standard error). Smaller layers melt sooner; the 16
  and 20 entries carry a sampling error of about ±0.12 of their own."""


class SelectionError(ValueError):
    """No preset meets the request; the message names the need and the best error available."""


@dataclass(frozen=True)
class SceneRequest:
    """What a scene must deliver: observable → tolerance (units of OBSERVABLES' error measure), and the
    lattice side it would otherwise run (the bench's 30)."""

    needs: dict[str, float] = field(default_factory=dict)
    lattice: int = 30

    def __post_init__(self) -> None:
        known = set(OBSERVABLES) | set(PLATE_OBSERVABLES) | set(LAYER_OBSERVABLES)
        if not self.needs:
            raise ValueError("needs: state at least one observable and its tolerance; known: "
                             + ", ".join(sorted(known)))
        for name, tol in self.needs.items():
            if name not in known:
                raise ValueError(f"needs: unknown observable {name!r}; known: {', '.join(sorted(known))}")
            if not (isinstance(tol, (int, float)) and tol > 0):
                raise ValueError(f"needs[{name!r}]={tol!r}: the tolerance must be a positive number")
        if not (isinstance(self.lattice, int) and 1 <= self.lattice <= 60):
            raise ValueError(f"lattice={self.lattice!r}: allowed 1..60")


@dataclass(frozen=True)
class Choice:
    """The selector's answer, recorded with the run."""

    preset: str | None
    """None for the plate-only scene."""
    lattice: int
    """0 for the plate-only scene."""
    plate_only: bool
    reason: str

    def to_dict(self) -> dict:
        return {"preset": self.preset, "lattice": self.lattice, "plate_only": self.plate_only,
                "reason": self.reason}


def _lattice_for(request: SceneRequest) -> tuple[int, str]:
    tols = {k: v for k, v in request.needs.items() if k in ("tau_m", "phi_s")}
    if not tols:
        return request.lattice, f"lattice {request.lattice} as requested (no finite-size need stated)"
    if request.lattice not in FINITE_SIZE:
        return request.lattice, (f"lattice {request.lattice} as requested: no finite-size measurement "
                                 f"shows a smaller lattice answers {', '.join(tols)}")
    for n in sorted(FINITE_SIZE):
        if n >= request.lattice:
            break
        row = FINITE_SIZE[n]
        if all(row.get(f"{k}_rel_err", float("inf")) <= tol for k, tol in tols.items()):
            found = ", ".join(f"{k} within {row[f'{k}_rel_err']:.2g} ≤ {tol:g}" for k, tol in tols.items())
            return n, f"lattice {n}: the finite-size study finds {found}"
    return request.lattice, f"lattice {request.lattice}: no smaller measured lattice meets the tolerances"


def choose(request: SceneRequest) -> Choice:
    """The cheapest preset and lattice meeting ``request``, with the reason."""
    needs = request.needs
    if all(k in PLATE_OBSERVABLES for k in needs):
        return Choice(None, 0, True, "only plate observables (" + ", ".join(needs) + ") are needed: the "
                      "plate-only scene, no particle engine")
    cube_needs = {k: v for k, v in needs.items() if k in OBSERVABLES}
    layer_needs = [k for k in needs if k in LAYER_OBSERVABLES]
    lattice, lat_reason = _lattice_for(request)
    order = list(PRESETS)
    if layer_needs:
        # no preset cheaper than the default one has measured layer errors: none of them is safe
        candidates = order[order.index("standard"):]
        why_layer = (f"{', '.join(layer_needs)}: errors measured for no cheaper preset, so at least "
                     "standard (the default model)")
    else:
        candidates = order
        why_layer = ""
    for name in candidates:
        stated = PRESETS[name].stated_errors
        if all(stated.get(k, float("inf")) <= tol for k, tol in cube_needs.items()):
            met = ", ".join(f"{k} ≤ {tol:g} (stated {stated[k]:g})" for k, tol in cube_needs.items())
            parts = [f"preset {name}" + (f" is the cheapest meeting {met}" if met else "")]
            cheaper = [c for c in order[: order.index(name)] if c in candidates]
            for c in cheaper:
                fails = [k for k, tol in cube_needs.items()
                         if PRESETS[c].stated_errors.get(k, float("inf")) > tol]
                if fails:
                    parts.append(f"{c} misses {fails[0]} ({PRESETS[c].stated_errors[fails[0]]:g})")
            if why_layer:
                parts.append(why_layer)
            parts.append(lat_reason)
            return Choice(name, lattice, False, "; ".join(p for p in parts if p))
    best = {k: min(p.stated_errors.get(k, float("inf")) for p in PRESETS.values()) for k in cube_needs}
    missing = {k: best[k] for k, tol in cube_needs.items() if best[k] > tol}
    raise SelectionError("no preset meets " + ", ".join(
        f"{k} ≤ {needs[k]:g} (best stated: {v:g})" for k, v in missing.items()))


__all__ = ["FINITE_SIZE", "Choice", "SceneRequest", "SelectionError", "choose"]
